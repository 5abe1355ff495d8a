"""The study file of `hirlbench teach --study study.toml` (`hirlbench teach init` writes a template).

One TOML file holds what a lab decides about a study: the consent and instruction texts, the
tasks and their counterbalancing (a balanced Latin square over participants), the practice
block, the pace, time limit and budgets, the break between tasks, the end-of-study code and
link, the learner, and how participants get their IDs (issued by the server, or from a list).
:func:`load_study_file` checks every field and names the file, the field and the value of the
first mistake.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TEMPLATE = '''# hirlbench teach study file: `hirlbench teach --study study.toml` serves it.
# Every field is optional except [tasks] names; the values below are the defaults.

[study]
title = "Teach the robot arm"
out = "study-data"            # the study folder: sessions.csv (schema v1) and sessions.jsonl
learner = "advise"            # the learning robot: `hirlbench list learners`
credit = "past"               # "past": a key press judges the move just made (after the person's
                              # measured reaction delay); "next": the announced next move
pace_s = 1.0                  # seconds between the robot's moves (`hirlbench teach pilot` helps choose)
time_limit_s = 120            # per task, in seconds of the session clock (one move = one second)
demo_budget = 150             # demonstration moves per task
feedback_budget = 75          # judgements per task
practice_moves = 10           # the practice block before the first task (0: none)
practice_gap_s = [2.2, 3.6]   # practice moves come at unforeseeable gaps, uniform in this range (s)
break_s = 0                   # the shortest break between two tasks, in seconds
seed = 1                      # root seed of the sessions (recorded)
participant_ids = "server"    # "server": the server issues P001, P002, ...; "list": only [participants] ids
end_code = ""                 # shown on the last page (e.g. a Prolific completion code)
end_link = ""                 # a link shown on the last page (e.g. a questionnaire)

[tasks]
names = ["reach", "reach_obstacle", "sequential"]
counterbalance = "latin"      # "latin": a balanced Latin square over participants; "fixed": this order

[consent]
text = """
In this study you help a robot arm learn to reach targets. It takes about 15 minutes.
We record your participant ID, the robot's moves, your judgements and demonstrations, and your
reaction times; nothing else (no name, camera or microphone).
Institution: <your institution>. Contact: <name, e-mail>. Data are kept <for how long, where>.
Taking part is voluntary; you may stop at any time by closing the page. To withdraw your data
afterwards, write to the contact above with your participant ID.
"""

[instructions]
text = """
Press G (good) or B (bad) when you see the robot make a move you like or dislike. Press T to
take over and move the arm yourself with Q W E A S D, and H to hand back.
"""

[participants]
ids = []                      # with participant_ids = "list": the IDs you hand out
'''

CREDIT_MODES = ("past", "next")


class StudyFileError(Exception):
    """A study file that cannot be used (one sentence naming the file, the field and the value)."""


#: practice moves come at uniform gaps in this range (s): unforeseeable, so a press measures a reaction
DEFAULT_PRACTICE_GAP_S = (2.2, 3.6)


#: what a practice gap range must be (the study file's ``practice_gap_s``, ``--practice-gap``)
PRACTICE_GAP_RULE = "two numbers of seconds low, high with 0.2 <= low <= high <= 60"


def practice_gap_ok(gap: Any) -> bool:
    """Whether ``gap`` is a valid practice gap range ``[low, high]`` (:data:`PRACTICE_GAP_RULE`)."""
    return (isinstance(gap, (list, tuple)) and len(gap) == 2
            and all(isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g) for g in gap)
            and 0.2 <= gap[0] <= gap[1] <= 60)


@dataclass(frozen=True)
class StudyFile:
    """A checked study file."""

    path: Path
    title: str = "Teach the robot arm"
    out: Path = Path("study-data")
    learner: str | None = None
    credit: str = "past"
    pace_s: float = 1.0
    time_limit_s: float | None = None
    demo_budget: int = 150
    feedback_budget: int = 75
    practice_moves: int = 10
    practice_gap_s: tuple[float, float] = DEFAULT_PRACTICE_GAP_S
    break_s: float = 0.0
    seed: int | None = None
    participant_ids: str = "server"
    ids: tuple[str, ...] = ()
    end_code: str = ""
    end_link: str = ""
    tasks: tuple[str, ...] = ()
    counterbalance: str = "latin"
    consent_text: str = ""
    instructions_text: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def balanced_latin_square(n: int) -> list[list[int]]:
    """Rows of task orders: each task at each position equally often, each task before each other
    task equally often (Williams design: n rows for even n, 2n for odd n)."""
    if n <= 1:
        return [list(range(n))]
    first = [0]
    lo, hi = 1, n - 1
    for i in range(1, n):
        if i % 2:
            first.append(lo)
            lo += 1
        else:
            first.append(hi)
            hi -= 1
    rows = [[(x + r) % n for x in first] for r in range(n)]
    if n % 2:
        rows += [list(reversed(row)) for row in rows]
    return rows


def task_order(spec_tasks: tuple[str, ...], counterbalance: str, number: int) -> tuple[str, ...]:
    """The task order of the ``number``-th participant (from 0)."""
    if counterbalance != "latin" or len(spec_tasks) < 2:
        return tuple(spec_tasks)
    rows = balanced_latin_square(len(spec_tasks))
    return tuple(spec_tasks[i] for i in rows[number % len(rows)])


def _get(table: dict, name: str, kind, where: str, default: Any) -> Any:
    if name not in table:
        return default
    v = table[name]
    ok = isinstance(v, kind) and not (kind is not bool and isinstance(v, bool))
    if not ok:
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise StudyFileError(f"{where}.{name} must be a {names}, got {v!r}")
    return v


def load_study_file(path: str | Path) -> StudyFile:
    """Read and check ``path``; raises :class:`StudyFileError` naming the file, field and value."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StudyFileError(f"study file {str(p)!r} does not exist (`hirlbench teach init {p}` writes a template)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyFileError(f"cannot read study file {str(p)!r}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyFileError(f"study file {str(p)!r} is not valid TOML: {exc}") from None
    known = {"study", "tasks", "consent", "instructions", "participants"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise StudyFileError(f"{p}: unknown table {unknown[0]!r}; expected: {', '.join(sorted(known))}")
    for name in known:
        if name in data and not isinstance(data[name], dict):
            raise StudyFileError(f"{p}: {name!r} must be a table")
    s = data.get("study", {})
    study_fields = {"title", "out", "learner", "credit", "pace_s", "time_limit_s", "demo_budget", "feedback_budget",
                    "practice_moves", "practice_gap_s", "break_s", "seed", "participant_ids", "end_code", "end_link"}
    for table, fields in (("study", study_fields), ("tasks", {"names", "counterbalance"}), ("consent", {"text"}),
                          ("instructions", {"text"}), ("participants", {"ids"})):
        bad = sorted(set(data.get(table, {})) - fields)
        if bad:
            raise StudyFileError(f"{p}: unknown field {table}.{bad[0]}; expected one of {', '.join(sorted(fields))}")
    w = f"{p}: study"
    num = (int, float)
    pace = float(_get(s, "pace_s", num, w, 1.0))
    if not (math.isfinite(pace) and 0 < pace <= 60):
        raise StudyFileError(f"{w}.pace_s must be a number of seconds in (0, 60], got {pace!r}")
    limit = _get(s, "time_limit_s", num, w, None)
    if limit is not None and not (math.isfinite(limit) and 0 < limit <= 86400):
        raise StudyFileError(f"{w}.time_limit_s must be a number of seconds in (0, 86400], got {limit!r}")
    brk = float(_get(s, "break_s", num, w, 0.0))
    if not (math.isfinite(brk) and 0 <= brk <= 3600):
        raise StudyFileError(f"{w}.break_s must be a number of seconds in [0, 3600], got {brk!r}")
    gap = s.get("practice_gap_s", list(DEFAULT_PRACTICE_GAP_S))
    if not practice_gap_ok(gap):
        raise StudyFileError(f"{w}.practice_gap_s must be {PRACTICE_GAP_RULE}, got {gap!r}")
    ints = {}
    for name, lo, hi, default in (("demo_budget", 0, 10**6, 150), ("feedback_budget", 0, 10**6, 75),
                                  ("practice_moves", 0, 100, 10)):
        v = _get(s, name, int, w, default)
        if not lo <= v <= hi:
            raise StudyFileError(f"{w}.{name} must be an integer in [{lo}, {hi}], got {v!r}")
        ints[name] = v
    seed = _get(s, "seed", int, w, None)
    if seed is not None and not 0 <= seed < 2**63:
        raise StudyFileError(f"{w}.seed must be an integer in [0, 2**63), got {seed!r}")
    credit = _get(s, "credit", str, w, "past")
    if credit not in CREDIT_MODES:
        raise StudyFileError(f"{w}.credit must be one of {', '.join(CREDIT_MODES)}, got {credit!r}")
    mode = _get(s, "participant_ids", str, w, "server")
    if mode not in ("server", "list"):
        raise StudyFileError(f"{w}.participant_ids must be \"server\" or \"list\", got {mode!r}")
    ids = data.get("participants", {}).get("ids", [])
    if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
        raise StudyFileError(f"{p}: participants.ids must be a list of strings")
    if mode == "list" and not ids:
        raise StudyFileError(f"{p}: participant_ids = \"list\" needs participants.ids")
    if len(set(ids)) != len(ids):
        raise StudyFileError(f"{p}: participants.ids lists an ID twice")
    t = data.get("tasks", {})
    names = t.get("names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise StudyFileError(f"{p}: tasks.names must be a non-empty list of task names, got {names!r}")
    if len(set(names)) != len(names):
        raise StudyFileError(f"{p}: tasks.names lists a task twice: {names!r}")
    cb = _get(t, "counterbalance", str, f"{p}: tasks", "latin")
    if cb not in ("latin", "fixed"):
        raise StudyFileError(f"{p}: tasks.counterbalance must be \"latin\" or \"fixed\", got {cb!r}")
    texts = {}
    for table in ("consent", "instructions"):
        v = _get(data.get(table, {}), "text", str, f"{p}: {table}", "")
        if len(v) > 20_000:
            raise StudyFileError(f"{p}: {table}.text is longer than 20,000 characters")
        texts[table] = v.strip()
    link = _get(s, "end_link", str, w, "")
    if link and not link.startswith(("https://", "http://")):
        raise StudyFileError(f"{w}.end_link must be an http(s) link, got {link!r}")
    out = Path(_get(s, "out", str, w, "study-data"))
    if not out.is_absolute():
        out = p.parent / out
    return StudyFile(
        path=p, title=_get(s, "title", str, w, "Teach the robot arm"), out=out, learner=_get(s, "learner", str, w, None),
        credit=credit, pace_s=pace, time_limit_s=None if limit is None else float(limit), break_s=brk, seed=seed,
        practice_gap_s=(float(gap[0]), float(gap[1])),
        participant_ids=mode, ids=tuple(ids), end_code=_get(s, "end_code", str, w, ""), end_link=link,
        tasks=tuple(names), counterbalance=cb, consent_text=texts["consent"], instructions_text=texts["instructions"],
        **ints,
    )
