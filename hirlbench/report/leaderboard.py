"""Leaderboards from run records alone: tables (md, csv, json, html), terminal tables, figures.

Session records are grouped by (teacher, teacher version, decision, task, task version, backend,
dataset): one row per group, never pooled across versions, backends or datasets. Each group is
compared with the ``human`` record of its task and dataset (every participant; runs cross-fit). Tables are
split into sections, one per (task, task version, backend, dataset), ranked by realism score
(descending) within a section, with the human reference as the last, unranked row. Metrics come
from the registry (``kind`` downstream and realism), so the core names the columns it lays out but
computes none of them itself. Columns, ranking and figures: docs/metrics-and-leaderboard.md.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
from collections import Counter, abc, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from hirlbench.plugin.registry import resolve
from hirlbench.run.records import RecordStore, atomic_write_bytes, atomic_write_text, json_number
from hirlbench.report.stats import bootstrap_ci, bootstrap_ci_two_sample, fisher_success, mann_whitney

HUMAN = "human"
PREDICTIVE_PROTOCOL = "grouped"
#: a run's predictive record: cross-fitted grouped (models fitted on all rows) or decision points
PREDICTIVE_PROTOCOLS = ("grouped", "decision")
FIG5_GRID = 50
MAX_FIGURE_TEACHERS = 5  # plus the human reference: at most six series per panel


# --------------------------------------------------------------------------- grouping


@dataclass
class Group:
    """The session records of one leaderboard row and the human sessions they are compared with."""

    teacher: str
    teacher_version: int | None
    family: str
    decision: str
    learner: str | None  #: None: records written before learners were plugins (the learner was advise v1)
    learner_version: int | None
    task: str
    task_version: int | None
    backend: str
    dataset: str
    dataset_sha256: str
    sessions: list[dict] = field(default_factory=list)
    human: list[dict] = field(default_factory=list)
    predictive: dict | None = None
    row: dict | None = None  # filled by the row builder: this group's leaderboard row
    human_row: dict | None = None  # and its section's human reference row

    @property
    def section(self) -> str:
        version = f" v{self.task_version}" if self.task_version is not None else ""
        return f"{self.task}{version} · {self.backend} · {self.dataset}"

    @property
    def series(self) -> tuple:
        """What identifies this teacher (teaching this learner) across tasks in the figures."""
        return (self.teacher, self.teacher_version, self.decision, self.backend, self.learner)


def load_records(folder: str | Path) -> list[dict]:
    """Every record of a run folder (``records.jsonl`` plus unmerged parts), sorted by key."""
    return RecordStore(folder).read()


def stream_records(folder: str | Path) -> Iterator[dict]:
    """The records of a run folder one at a time, in key order (:meth:`RecordStore.iter_records`)."""
    return RecordStore(folder).iter_records()


def _dataset_of(record: dict) -> dict:
    return (record.get("run") or {}).get("dataset") or record.get("dataset") or {}


def _by_key(records: Iterable[dict]) -> list[dict]:
    return sorted(records, key=lambda r: str(r.get("key", "")))


#: what the metrics read of a session record (docs/metrics-and-leaderboard.md): the leaderboard keeps only these
SESSION_FIELDS = ("metrics", "trace")


@dataclass
class RunRecords:
    """What the leaderboard keeps of a run's records, gathered in one pass by :func:`gather_records`:
    the groups (each session reduced to :data:`SESSION_FIELDS`), the failed rows and the
    predictive records. Provenance, geometry and the rest of every session record are dropped
    as the records go by, so 100,000 sessions are held as their metrics and traces only."""

    groups: list[Group]
    failed: list[dict]
    predictive: list[dict]
    n_records: int


def gather_records(records: Iterable[dict]) -> RunRecords:
    """Read ``records`` once. A sequence (a list) is sorted by key first (stable); any other iterable
    (:func:`stream_records`) must come in key order, as the leaderboard's numbers depend on it."""
    if isinstance(records, abc.Sequence):
        records = _by_key(records)
    groups: dict[tuple, Group] = {}
    humans: list[dict] = []
    predictive: list[dict] = []
    failed: dict[tuple, dict] = {}
    last, n = "", 0
    for rec in records:
        key = str(rec.get("key", ""))
        if key < last:
            raise ValueError(f"records must come in key order: {key!r} came after {last!r}")
        last, n = key, n + 1
        kind = rec.get("kind")
        if kind == "session":
            _add_session(groups, rec)
        elif kind == "human":
            humans.append(rec)
        elif kind == "predictive":
            predictive.append(rec)
        elif kind == "error":
            _add_failure(failed, rec)
    return RunRecords(_attach(list(groups.values()), humans, predictive), list(failed.values()), predictive, n)


def _add_session(groups: dict[tuple, Group], rec: dict) -> None:
    """Put a session record's :data:`SESSION_FIELDS` in its group (the group's first record names it)."""
    teacher, task, ds = rec.get("teacher") or {}, rec.get("task") or {}, _dataset_of(rec)
    learner = rec.get("learner") or {}
    key = (
        teacher.get("name"), teacher.get("version"), teacher.get("decision") or "",
        task.get("name"), task.get("version"), rec.get("backend") or "", ds.get("sha256") or "",
        learner.get("name"), learner.get("version"),
    )
    group = groups.get(key)
    if group is None:
        group = groups[key] = Group(
            teacher=str(key[0] or UNKNOWN_TEACHER), teacher_version=key[1], family=str(teacher.get("family") or ""),
            decision=key[2], learner=key[7], learner_version=key[8], task=str(key[3] or "unknown task"),
            task_version=key[4], backend=key[5],
            dataset=str(ds.get("name") or (key[6][:12] if key[6] else "unknown dataset")),
            dataset_sha256=key[6],
        )
    group.sessions.append(_slim(rec))


def _slim(rec: dict) -> dict:
    """The :data:`SESSION_FIELDS` of a session record (the rest is provenance the numbers never read)."""
    return {k: rec[k] for k in SESSION_FIELDS if k in rec}


def _attach(groups: list[Group], humans: list[dict], predictive: list[dict]) -> list[Group]:
    """Tell apart datasets that share a name; give each group its human and predictive records."""
    shas_of_name = defaultdict(set)
    for g in groups:
        shas_of_name[g.dataset].add(g.dataset_sha256)
    for g in groups:
        if len(shas_of_name[g.dataset]) > 1:  # same name, different data: keep the sections apart
            g.dataset = f"{g.dataset}@{g.dataset_sha256[:8]}"
        g.human = _human_sessions(humans, g.task, g.dataset_sha256)
        if g.family == "learned":
            g.predictive = _predictive_record(predictive, g.teacher, g.teacher_version, g.dataset_sha256)
    return groups


def group_sessions(records: Iterable[dict]) -> list[Group]:
    """Group the session records into rows and attach each row's human and predictive records."""
    return gather_records(records).groups


def _human_sessions(humans: list[dict], task: str, sha: str) -> list[dict]:
    """The human sessions of ``task`` from the same dataset (any dataset if unrecorded)."""
    same_task = [h for h in humans if (h.get("task") or {}).get("name") == task]
    matching = [h for h in same_task if _dataset_of(h).get("sha256") == sha] if sha else same_task
    if not matching:
        return []
    sessions = list(matching[0].get("sessions") or [])
    return sorted(sessions, key=lambda s: (str(s.get("participant_id", "")), str(s.get("session_id", ""))))


def _predictive_record(predictive: list[dict], teacher: str, version: Any, sha: str) -> dict | None:
    found = [
        p for p in predictive
        if p.get("teacher") == teacher and p.get("teacher_version") == version
        and p.get("protocol") in PREDICTIVE_PROTOCOLS
    ]
    same_data = [p for p in found if sha and _dataset_of(p).get("sha256") == sha]
    chosen = same_data or found
    return chosen[-1] if chosen else None


# --------------------------------------------------------------------------- rows


def _num(x: Any) -> float | None:
    """A leaderboard number: 6 significant digits, None where undefined."""
    return json_number(x, significant=6)


def _registry(registry: Any = None) -> Any:
    if registry is None:
        from hirlbench.plugin.manager import get_registry

        registry = get_registry()
    return registry


def _metric_fns(registry: Any, kind: str) -> dict[str, Callable[..., float]]:
    return {spec.name: resolve(spec.fn) for spec in registry.metrics_of(kind)}


def downstream_columns(registry: Any) -> list[tuple[str, str]]:
    """(metric name, column name) of every registered downstream metric, in registration order."""
    return [(m.name, m.column_name) for m in registry.metrics_of("downstream")]


def _human_tests(registry: Any) -> list[tuple[str, str, str]]:
    """(p-value column, metric name, test) of every metric that declares a teacher-vs-human test."""
    return [(f"p_{m.name}", m.name, m.human_test) for m in registry.metrics_of("downstream") if m.human_test]


def _values(fn: Callable[[dict], float], sessions: Sequence[dict]) -> np.ndarray:
    return np.array([fn(s.get("metrics") or {}) for s in sessions], dtype=float)


def _downstream(sessions: Sequence[dict], fns: dict, columns: list, seed: int, n_resamples: int) -> dict:
    out: dict[str, Any] = {}
    for metric, column in columns:
        ci = bootstrap_ci(_values(fns[metric], sessions), seed=seed, n_resamples=n_resamples)
        out[column] = _num(ci["estimate"])
        out[f"{column}_ci_low"] = _num(ci["low"])
        out[f"{column}_ci_high"] = _num(ci["high"])
    return out


def _tests(sim: Sequence[dict], human: Sequence[dict], fns: dict, tests: list[tuple[str, str, str]]) -> dict:
    out: dict[str, Any] = {}
    for column, metric, test in tests:
        if metric not in fns or not sim or not human:
            out[column] = None
            continue
        x, y = _values(fns[metric], sim), _values(fns[metric], human)
        if test == "fisher":
            res = fisher_success(int(np.nansum(x)), len(x), int(np.nansum(y)), len(y))
        else:
            res = mann_whitney(x, y)
        out[column] = _num(res["p_value"])
    return out


def failed_rows(records: Iterable[dict]) -> list[dict]:
    """One row per (teacher, decision, task, plugin) whose sessions failed: ``status: failed`` and the reason."""
    return gather_records(records).failed


def _add_failure(out: dict[tuple, dict], rec: dict) -> None:
    """Count an ``error`` record in its failed row (the first record of the row, in key order, names it)."""
    teacher, task, err = rec.get("teacher") or {}, rec.get("task") or {}, rec.get("error") or {}
    key = (str(teacher.get("name")), str(teacher.get("decision") or ""), str(task.get("name")), str(err.get("plugin")))
    row = out.setdefault(key, {
        "status": "failed", "teacher": key[0], "teacher_version": teacher.get("version"),
        "decision": key[1] or None, "task": key[2], "backend": rec.get("backend"),
        "plugin": key[3], "reason": err.get("reason"), "n_failed_sessions": 0,
    })
    row["n_failed_sessions"] += 1


def render_failed_markdown(failed: Sequence[dict]) -> str:
    """A Markdown section listing the failed teachers ('' when none failed)."""
    if not failed:
        return ""
    lines = ["", "## Failed teachers", "", "| teacher | task | plugin | failed sessions | reason |", "|:---|:---|:---|---:|:---|"]
    for f in failed:
        version = f" v{f['teacher_version']}" if f.get("teacher_version") is not None else ""
        reason = str(f.get("reason") or "").replace("|", "\\|")
        lines.append(f"| `{f['teacher']}`{version} | {f['task']} | {f['plugin']} | {f['n_failed_sessions']} | {reason} |")
    return "\n".join(lines) + "\n"


def _identity(ref: Group, teacher: Group | None, n_sessions: int) -> dict:
    """The identifying columns of a row: ``teacher``'s, or the human reference's of ``ref``'s section."""
    learner = {} if ref.learner is None else {
        "learner": teacher.learner if teacher else None,
        "learner_version": teacher.learner_version if teacher else None,
    }
    return {
        "section": ref.section,
        "rank": None,
        "rank_range": None,
        "p_rank": None,
        "reference": None,
        "teacher": teacher.teacher if teacher else HUMAN,
        "teacher_version": teacher.teacher_version if teacher else None,
        "family": teacher.family if teacher else HUMAN,
        "decision": teacher.decision if teacher else None,
        **learner,
        "task": ref.task,
        "task_version": ref.task_version,
        "backend": ref.backend,
        "dataset": ref.dataset,
        "n_sessions": n_sessions,
        "n_human": len(ref.human),
    }


def leaderboard_rows(
    records: Iterable[dict],
    *,
    seed: int = 0,
    n_resamples: int = 2000,
    realism_resamples: int = 200,
    registry: Any = None,
) -> list[dict]:
    """The leaderboard's rows (JSON-ready dicts, None where undefined), sections in order, ranked."""
    return score_groups(group_sessions(records), seed=seed, n_resamples=n_resamples,
                        realism_resamples=realism_resamples, registry=registry)


def score_groups(
    groups: list[Group], *, seed: int = 0, n_resamples: int = 2000, realism_resamples: int = 200, registry: Any = None
) -> list[dict]:
    """The rows of ``groups`` (see :func:`leaderboard_rows`); also sets each group's ``row`` and ``human_row``."""
    registry = _registry(registry)
    down_fns = _metric_fns(registry, "downstream")
    real_fns = _metric_fns(registry, "realism")
    columns = downstream_columns(registry)
    tests = _human_tests(registry)
    score = registry.headline("realism")
    realism, predictive_columns = score.column_name, [(m.name, m.column_name) for m in registry.metrics_of("predictive")]
    components = sorted(n for n in real_fns if n != score.name)
    rank_order = _rank_order(registry)
    recorded = {"bootstrap_seed": seed, "bootstrap_resamples": n_resamples, "realism_resamples": realism_resamples,
                "realism_ci_method": "centred percentile"}

    def teacher_row(g: Group) -> dict:
        row = _identity(g, g, len(g.sessions))
        ci = {"estimate": None, "low": None, "high": None}
        if g.human:
            ci = bootstrap_ci_two_sample(
                g.sessions, g.human, real_fns[score.name], n_resamples=realism_resamples, seed=seed,
                centred=True, bounds=(0.0, 1.0),
            )
        row.update(_ci_columns(realism, ci))
        row.update(_downstream(g.sessions, down_fns, columns, seed, n_resamples))
        predictive = g.predictive or {}
        row.update({column: _num(predictive.get(name)) for name, column in predictive_columns})
        row.update(_tests(g.sessions, g.human, down_fns, tests))
        values = {name: _num(real_fns[name](g.sessions, g.human)) if g.human else None for name in components}
        row.update(values)
        row["realism_components"] = values
        row["reference"] = GENERATOR_REFERENCE if _is_generator(g, registry) else None
        return {**row, **recorded}

    def human_row(ref: Group, n_sim: int) -> dict:
        row = _identity(ref, None, len(ref.human))
        ceiling = {"estimate": None, "low": None, "high": None}
        if score.ceiling is not None:
            ceiling = resolve(score.ceiling)(ref.human, n_sim, n_splits=realism_resamples, seed=seed)
        row.update(_ci_columns(realism, ceiling))
        row.update(reference=CEILING_REFERENCE, ceiling_n_sim=n_sim, realism_components=None)
        row.update(_downstream(ref.human, down_fns, columns, seed, n_resamples))
        row.update({column: None for _, column in predictive_columns})
        row.update({name: None for name in (*(t[0] for t in tests), *components)})
        return {**row, **recorded}

    sections: dict[tuple, list[Group]] = defaultdict(list)
    for g in groups:
        sections[_section_order(g)].append(g)
    rows: list[dict] = []
    for key in sorted(sections):
        members = sections[key]
        for g in members:
            g.row = teacher_row(g)
        ranked_groups = sorted((g for g in members if not g.row["reference"]), key=lambda g: rank_order(g.row))
        for i, g in enumerate(ranked_groups, start=1):
            g.row["rank"] = i
        if ranked_groups and ranked_groups[0].human and realism_resamples and score.rank_confidence is not None:
            _rank_ranges(ranked_groups, resolve(score.rank_confidence), realism_resamples, seed)
        references = [g for g in members if g.row["reference"]]
        ordered = [g.row for g in ranked_groups] + [g.row for g in references]
        if members[0].human:
            reference = human_row(members[0], max(len(g.sessions) for g in members))
            ceiling = reference[realism]
            for row in ordered:
                row["realism_share_of_ceiling"] = (
                    round(row[realism] / ceiling, 4) if row.get(realism) is not None and ceiling else None
                )
            ordered.append(reference)
            for g in members:
                g.human_row = reference
        rows.extend(ordered)
    return rows


def _rank_ranges(ranked: list[Group], rank_confidence: Callable[..., list], n_resamples: int, seed: int) -> None:
    """Fill ``rank_range`` and ``p_rank`` of a section's ranked rows from the realism score's rank confidence.

    A lone ranked teacher is rank 1 in every resample, so its range is ``1`` and ``p_rank`` 1.0
    without resampling (what ``rank_confidence`` returns for one teacher, at none of the cost: at
    100,000 sessions that bootstrap was half of the leaderboard's time).
    """
    if len(ranked) == 1:
        conf = [{"rank_low": 1, "rank_high": 1, "p_rank": 1.0}]
    else:
        conf = rank_confidence([g.sessions for g in ranked], ranked[0].human, n_resamples=n_resamples, seed=seed)
    for g, c in zip(ranked, conf):
        low, high = c["rank_low"], c["rank_high"]
        g.row["rank_range"] = f"{low}" if low == high else f"{low}–{high}"
        g.row["p_rank"] = round(c["p_rank"], 3)


GENERATOR_REFERENCE = "generator (synthetic data only)"
CEILING_REFERENCE = "ceiling: people vs other people"


def _is_generator(g: Group, registry: Any) -> bool:
    """True when ``g``'s teacher is the registered generator of ``g``'s dataset, drawn per session."""
    for spec in registry.items("datasets"):
        if spec.name == g.dataset and getattr(spec, "generator", None) == g.teacher:
            return True
    return False


def _section_order(g: Group) -> tuple:
    return (g.task, g.task_version or 0, g.backend, g.dataset, g.dataset_sha256)


def _rank_order(registry: Any) -> Callable[[dict], tuple]:
    """The sort key of a section's rows: the ranking metrics in rank order (each in its direction,
    undefined last), then the teacher's identity."""
    ranking = registry.ranking("realism", "downstream")
    if not ranking or ranking[0].kind != "realism":
        raise ValueError("the leaderboard's rank-1 metric must be a realism metric (MetricSpec.rank)")
    keys = [(m.column_name, -1.0 if m.higher_is_better else 1.0) for m in ranking]

    def order(row: dict) -> tuple:
        key: list[Any] = []
        for column, sign in keys:
            value = row.get(column)
            key += [value is None, sign * (value or 0.0)]
        return (*key, row["teacher"], row["teacher_version"] or 0, row["decision"] or "", row.get("learner") or "")

    return order


def _ci_columns(column: str, ci: dict) -> dict:
    """``column`` and its ``_ci_low`` / ``_ci_high`` from an interval estimate."""
    return {column: _num(ci["estimate"]), f"{column}_ci_low": _num(ci["low"]), f"{column}_ci_high": _num(ci["high"])}


# --------------------------------------------------------------------------- formatting

# (header, column, how, digits): how is text | int | ci | num | p
IDENTITY_COLUMNS: tuple[tuple[str, str, str, int], ...] = (
    ("#", "rank_range", "text", 0),
    ("teacher", "teacher", "teacher", 0),
    ("family", "family", "text", 0),
    ("decision", "decision", "text", 0),
    ("n", "n_sessions", "int", 0),
)
RANK_COLUMNS: tuple[tuple[str, str, str, int], ...] = (
    ("of ceiling", "realism_share_of_ceiling", "num", 2),
    ("p rank", "p_rank", "num", 2),
)
DASH = "—"
LEARNER_COLUMN = ("learner", "learner", "text", 0)
#: the identifying columns the terminal table keeps
_TERMINAL_IDENTITY = ("rank_range", "teacher", "learner", "n_sessions")


def _metric_column(m: Any, how: str) -> tuple[str, str, str, int]:
    return (m.label, m.column_name, how, m.digits)


def display_columns(rows: Sequence[dict], registry: Any = None) -> tuple[tuple[str, str, str, int], ...]:
    """The tables' columns: identity, the realism score and its rank columns, then every metric with
    a ``label`` in registration order (downstream, predictive), then the teacher-vs-human p-values;
    the learner after the teacher when the records name learners."""
    registry = _registry(registry)
    score = registry.headline("realism")
    down = [_metric_column(m, "ci") for m in registry.metrics_of("downstream") if m.label]
    pred = [_metric_column(m, "num") for m in registry.metrics_of("predictive") if m.label]
    tests = [(m.test_label or f"p {m.label or m.name}", f"p_{m.name}", "p", 3)
             for m in registry.metrics_of("downstream") if m.human_test]
    identity = IDENTITY_COLUMNS
    if any("learner" in row for row in rows):
        identity = identity[:2] + (LEARNER_COLUMN,) + identity[2:]
    return (*identity, _metric_column(score, "ci"), *RANK_COLUMNS, *down, *pred, *tests)


def terminal_columns(rows: Sequence[dict], registry: Any = None) -> list[tuple[str, str, str, int]]:
    """The terminal table's columns: a few identifying ones and the metrics declared ``terminal``;
    intervals only for the ranking metrics, to fit a terminal."""
    registry = _registry(registry)
    shown = {m.column_name for m in registry.metrics_of("realism", "downstream", "predictive") if m.terminal}
    with_ci = {m.column_name for m in registry.ranking("realism", "downstream")}
    return [
        (header, column, "num" if how == "ci" and column not in with_ci else how, digits)
        for header, column, how, digits in display_columns(rows, registry)
        if column in shown or column in _TERMINAL_IDENTITY
    ]


UNKNOWN_TEACHER = "unknown teacher"


def _version(row: dict) -> str:
    """`` v2`` for a recorded teacher version, '' when the record has none."""
    version = row.get("teacher_version")
    return f" v{version}" if version is not None else ""


def format_cell(row: dict, column: str, how: str, digits: int) -> str:
    """One table cell as text: ``0.83 [0.70, 0.93]`` for intervals, ``<0.001`` for small p, — if undefined."""
    value = row.get(column)
    if how == "teacher":
        name = HUMAN if row.get("family") == HUMAN else f"{value}{_version(row)}"
        return f"{name} ({row['reference']})" if row.get("reference") else name
    if value is None or value == "":
        return DASH
    if how in ("text", "int"):
        return str(value)
    if how == "p":
        return "<0.001" if value < 0.001 else f"{value:.{digits}f}"
    text = f"{value:.{digits}f}"
    low, high = row.get(f"{column}_ci_low"), row.get(f"{column}_ci_high")
    if how == "ci" and low is not None and high is not None:
        text += f" [{low:.{digits}f}, {high:.{digits}f}]"
    return text


def _sections(rows: Sequence[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for row in rows:
        out.setdefault(row["section"], []).append(row)
    return out


def _caption(rows: Sequence[dict]) -> str:
    if not rows:
        return "No session records yet."
    first = rows[0]
    return (
        f"Intervals: 95 % percentile bootstrap (seed {first.get('bootstrap_seed')}, "
        f"{first.get('bootstrap_resamples')} resamples; realism: sessions resampled on both sides, "
        f"{first.get('realism_resamples')} resamples, interval centred on the estimate). Ranked by realism score within each table; "
        "# is the 95 % bootstrap range of the rank (p rank: how often the point rank holds). The human row is the "
        "reference; its realism is the ceiling: people against other people at a teacher's sample sizes. "
        "Of ceiling: realism / ceiling. A generator row (synthetic data only) is the data's own generating process, "
        "unranked. p: teacher vs human, Fisher's exact "
        "test (success) and two-sided Mann–Whitney U (time and attempts over Done sessions, "
        "interventions over all sessions)."
    )


def render_markdown(rows: Sequence[dict], registry: Any = None) -> str:
    """GitHub-readable Markdown: one table per section."""
    out = [
        "# hirlbench leaderboard",
        "",
        "Generated from run records by `hirlbench leaderboard`; do not edit by hand. "
        "Columns and ranking: docs/metrics-and-leaderboard.md.",
        "",
        _caption(rows),
    ]
    display = display_columns(rows, registry)
    for section, members in _sections(rows).items():
        out += ["", f"## {section}", ""]
        out.append("| " + " | ".join(h for h, *_ in display) + " |")
        out.append("|" + "|".join("---:" if how in ("int", "ci", "num", "p") else ":---" for _, _, how, _ in display) + "|")
        for row in members:
            cells = [format_cell(row, c, how, d) for _, c, how, d in display]
            if row.get("family") == HUMAN:
                cells[1] = "**human** (ceiling)"
            else:
                cells[1] = f"`{row['teacher']}`{_version(row)}"
                if row.get("reference"):
                    cells[1] += f" ({row['reference']})"
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def render_csv(rows: Sequence[dict]) -> str:
    """Every column of every row; empty where undefined."""
    if not rows:
        return ""
    buf = io.StringIO()
    columns = list(rows[0])
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if row.get(c) is None else row.get(c) for c in columns])
    return buf.getvalue()


def render_json(rows: Sequence[dict]) -> str:
    """The rows as a JSON list (null where undefined)."""
    return json.dumps(list(rows), indent=2, allow_nan=False, ensure_ascii=False) + "\n"


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2rem; color: #222; }
h1 { font-size: 1.5rem; } h2 { font-size: 1.15rem; margin-top: 2rem; }
p.note { max-width: 60rem; color: #555; font-size: 0.9rem; }
table { border-collapse: collapse; font-size: 0.85rem; }
th, td { padding: 0.3rem 0.55rem; border-bottom: 1px solid #ddd; white-space: nowrap; }
th { background: #f3f3f3; cursor: pointer; user-select: none; text-align: left; }
th[data-order="asc"]::after { content: " \\25B2"; } th[data-order="desc"]::after { content: " \\25BC"; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
tbody tr:hover { background: #f8f8ff; }
tfoot td { font-style: italic; background: #fafafa; border-top: 2px solid #bbb; }
"""

# Sorts a table's body by the clicked column (numbers numerically, blanks last); the human
# reference sits in <tfoot> and stays put.
_JS = """
document.querySelectorAll("table.lb").forEach(function (table) {
  var heads = table.querySelectorAll("thead th");
  heads.forEach(function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("data-order") !== "asc";
      heads.forEach(function (h) { h.removeAttribute("data-order"); });
      th.setAttribute("data-order", asc ? "asc" : "desc");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col].getAttribute("data-v"), y = b.cells[col].getAttribute("data-v");
        if (x === "" || y === "") { return (x === "") - (y === ""); }
        var nx = parseFloat(x), ny = parseFloat(y);
        var c = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _one_line(source: str) -> str:
    """``source`` (CSS, or JS whose statements all end in ``;`` or braces, no ``//`` comments) on one line.

    The page inlines its style and script; on one line, the published pages do not repeat this
    module's source (or each other) line for line, and they differ from each other only where
    their tables do.
    """
    return " ".join(line.strip() for line in source.strip().splitlines())


def _html_columns(rows: Sequence[dict], registry: Any = None) -> list[tuple[str, str, str, int]]:
    """The tables' columns, then every realism component (CSV and JSON have them too)."""
    registry = _registry(registry)
    score = registry.headline("realism").name
    extra = sorted(m.name for m in registry.metrics_of("realism") if m.name != score and m.name in (rows[0] if rows else {}))
    return list(display_columns(rows, registry)) + [(c.replace("_", " "), c, "num", 3) for c in extra]


def render_html(rows: Sequence[dict], appendix: str = "", registry: Any = None) -> str:
    """A single static page (inline CSS and JS, nothing fetched): one sortable table per section, then ``appendix``."""
    columns = _html_columns(rows, registry)
    esc = html.escape
    out = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>hirlbench leaderboard</title>",
        f"<style>{_one_line(_CSS)}</style></head><body>",
        "<h1>hirlbench leaderboard</h1>",
        f'<p class="note">{esc(_caption(rows))} Click a column header to sort.</p>',
    ]
    for section, members in _sections(rows).items():
        out.append(f"<h2>{esc(section)}</h2>")
        out.append('<table class="lb"><thead><tr>' + "".join(f"<th>{esc(h)}</th>" for h, *_ in columns) + "</tr></thead>")
        body, foot = [], []
        for row in members:
            cells = []
            for _, c, how, d in columns:
                value = row.get(c)
                sort_value = "" if value is None else str(value)
                cls = ' class="n"' if how in ("int", "ci", "num", "p") else ""
                cells.append(f'<td{cls} data-v="{esc(sort_value)}">{esc(format_cell(row, c, how, d))}</td>')
            (foot if row.get("family") == HUMAN else body).append("<tr>" + "".join(cells) + "</tr>")
        out.append("<tbody>" + "".join(body) + "</tbody>")
        if foot:
            out.append("<tfoot>" + "".join(foot) + "</tfoot>")
        out.append("</table>")
    if appendix:
        out.append(appendix.rstrip("\n"))
    out += [f"<script>{_one_line(_JS)}</script>", "</body></html>"]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- terminal

def print_tables(rows: Sequence[dict], console: Any, registry: Any = None) -> None:
    """Print the downstream table of every section as a rich table (intervals for the ranking metrics)."""
    from rich.table import Table

    display = terminal_columns(rows, registry)
    for section, members in _sections(rows).items():
        table = Table(title=f"{section}: teachers ranked by realism (human = reference, realism = ceiling)", title_justify="left")
        for header, _, how, _ in display:
            table.add_column(header, justify="right" if how in ("int", "ci", "num") else "left")
        for row in members:
            cells = [format_cell(row, column, how, digits) for _, column, how, digits in display]
            table.add_row(*cells, style="italic dim" if row.get("family") == HUMAN else None)
        console.print(table)


# --------------------------------------------------------------------------- figures


def _figure_scope(groups: list[Group]) -> list[Group]:
    """The groups the figures show: the most common dataset, each task's highest version."""
    if not groups:
        return []
    counts = Counter(g.dataset_sha256 for g in groups for _ in g.sessions)
    dataset = min(counts, key=lambda sha: (-counts[sha], sha))
    scoped = [g for g in groups if g.dataset_sha256 == dataset]
    latest = {}
    for g in scoped:
        latest[g.task] = max(latest.get(g.task, g.task_version or 0), g.task_version or 0)
    return [g for g in scoped if (g.task_version or 0) == latest[g.task]]


def select_series(
    groups: list[Group], teachers: Sequence[str] | None = None, max_teachers: int = MAX_FIGURE_TEACHERS,
    registry: Any = None,
) -> list[tuple]:
    """The teachers the figures plot beside the humans, as ``Group.series`` tuples.

    ``teachers`` given: every series (version, decision, backend) of those names, in that order.
    Otherwise the learned teachers (all teachers when none is learned), best mean realism over the
    tasks first, at most ``max_teachers`` of them.
    """
    realism = _registry(registry).headline("realism").column_name
    by_series: dict[tuple, list[Group]] = defaultdict(list)
    for g in groups:
        by_series[g.series].append(g)

    def order(series: tuple) -> tuple:
        values = [g.row[realism] for g in by_series[series] if g.row and g.row.get(realism) is not None]
        return (-sum(values) / len(values) if values else math.inf, str(series))

    if teachers:
        wanted = list(dict.fromkeys(teachers))
        return sorted((s for s in by_series if s[0] in wanted), key=lambda s: (wanted.index(s[0]), order(s)))
    pool = [s for s in by_series if by_series[s][0].family == "learned"] or list(by_series)
    return sorted(pool, key=order)[:max_teachers]


def _label(series: tuple, all_series: list[tuple]) -> str:
    name, version, decision, backend, learner = series
    label = f"{name} v{version}"
    if decision not in ("", "argmax", "scripted", None):
        label += f" ({decision})"
    if len({s[3] for s in all_series}) > 1:
        label += f" [{backend}]"
    if learner is not None:
        label += f" → {learner}"
    return label


def _savefig(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    atomic_write_bytes(path, buf.getvalue())


_HUMAN_COLOR = "#404040"


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def plot_fig4(groups: list[Group], series: list[tuple], path: str | Path, registry: Any = None) -> Path:
    """The paper's Fig. 4: one panel per metric that declares a ``figure`` (the built-ins: (a) success
    Done/Time, (b) time to completion (Done), (c) demonstrations, (d) feedback per session); each
    selected teacher beside the humans, per task, error bars = CI."""
    from matplotlib.figure import Figure

    path = Path(path)
    metrics = [m for m in _registry(registry).metrics_of("downstream") if m.figure]
    tasks = sorted({g.task for g in groups})
    teacher_rows = {(g.task, g.series): g.row for g in groups}
    humans: dict[str, dict | None] = {}
    for g in sorted(groups, key=_section_order):
        humans.setdefault(g.task, g.human_row)

    entries = [(HUMAN, "human", _HUMAN_COLOR)] + [
        (s, _label(s, series), c) for s, c in zip(series, _colors(len(series)))
    ]
    n_rows = max(1, math.ceil(len(metrics) / 2))
    fig = Figure(figsize=(max(8.0, 2.2 * len(tasks) + 4.0), 3.75 * n_rows), layout="constrained")
    axes = list(fig.subplots(n_rows, 2, squeeze=False).flat)
    panels = [
        (ax, m.column_name, f"({chr(ord('a') + i)}) {m.figure[0]}", m.figure[1], m.binary)
        for i, (ax, m) in enumerate(zip(axes, metrics))
    ]
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    width = 0.8 / len(entries)
    x = np.arange(len(tasks))
    for ax, column, title, ylabel, binary in panels:
        for k, (key, label, color) in enumerate(entries):
            pos = x - 0.4 + width * (k + 0.5)
            cells = [humans.get(t) if key == HUMAN else teacher_rows.get((t, key)) for t in tasks]
            est, lo, hi = (np.array([_get(c, column + suffix) for c in cells], dtype=float)
                           for suffix in ("", "_ci_low", "_ci_high"))
            yerr = np.vstack([np.clip(est - lo, 0, None), np.clip(hi - est, 0, None)])
            yerr = np.where(np.isnan(yerr), 0.0, yerr)
            ax.bar(pos, est, width, color=color, label=label, yerr=yerr, capsize=2, ecolor="black")
            if binary:  # a share of sessions: the rest (Time) stacked above
                ax.bar(pos, 1.0 - est, width, bottom=est, color=color, alpha=0.3, hatch="//", edgecolor="white")
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_ylabel(ylabel)
        ax.set_xticks(x, tasks)
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        if binary:
            ax.set_ylim(0, 1.05)
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=l) for _, l, c in entries]
    handles += [Patch(facecolor="grey", label="Done"), Patch(facecolor="grey", alpha=0.3, hatch="//", label="Time")]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6), fontsize=8, frameon=False)
    fig.suptitle("Simulated teachers vs human teachers (error bars: 95 % bootstrap CI)", fontsize=11)
    _savefig(fig, path)
    return path


def _get(row: dict | None, column: str) -> float:
    value = None if row is None else row.get(column)
    return math.nan if value is None else float(value)


def cumulative_interventions(sessions: Sequence[dict], grid: np.ndarray) -> np.ndarray:
    """(sessions, grid) array: interventions (demonstration starts + feedback) up to each progress value."""
    out = np.zeros((len(sessions), grid.size))
    for i, s in enumerate(sessions):
        trace = s.get("trace") or {}
        events = np.sort(np.asarray(list(trace.get("demo_progress") or []) + list(trace.get("feedback_progress") or []), dtype=float))
        out[i] = np.searchsorted(events, grid, side="right")
    return out


def plot_fig5(groups: list[Group], series: list[tuple], path: str | Path, grid_points: int = FIG5_GRID) -> Path:
    """The paper's Fig. 5: cumulative mean interventions over normalised progress, mean ± sd, per task."""
    from matplotlib.figure import Figure

    path = Path(path)
    tasks = sorted({g.task for g in groups})
    grid = np.linspace(0.0, 1.0, grid_points)
    fig = Figure(figsize=(max(5.0, 4.2 * max(len(tasks), 1)), 3.9), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(len(tasks), 1), squeeze=False)[0])
    colors = dict(zip(series, _colors(len(series))))
    for ax, task in zip(axes, tasks):
        members = [g for g in groups if g.task == task]
        lines = [("human", _HUMAN_COLOR, members[0].human)] if members and members[0].human else []
        by_series = {g.series: g for g in members}
        lines += [(_label(s, series), colors[s], by_series[s].sessions) for s in series if s in by_series]
        for label, color, sessions in lines:
            curves = cumulative_interventions(sessions, grid)
            mean, sd = curves.mean(axis=0), curves.std(axis=0)
            ax.plot(grid, mean, color=color, label=f"{label} (n={len(sessions)})", linewidth=1.6)
            ax.fill_between(grid, mean - sd, mean + sd, color=color, alpha=0.15, linewidth=0)
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("normalised session progress")
        ax.set_xlim(0, 1)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        if lines:
            ax.legend(fontsize=7, frameon=False, loc="upper left")
        else:
            ax.text(0.5, 0.5, "no sessions", ha="center", va="center", transform=ax.transAxes)
    axes[0].set_ylabel("cumulative interventions")
    fig.suptitle("Cumulative mean interventions over normalised progress (shaded: ± 1 sd)", fontsize=11)
    _savefig(fig, path)
    return path


# --------------------------------------------------------------------------- the whole thing


def build_leaderboard(
    records: Iterable[dict] | RunRecords,
    out_dir: str | Path,
    *,
    seed: int = 0,
    n_resamples: int = 2000,
    realism_resamples: int = 200,
    figure_teachers: Sequence[str] | None = None,
    registry: Any = None,
) -> dict[str, Any]:
    """Write leaderboard.md/.csv/.json/.html, fig4.png and fig5.png to ``out_dir`` from ``records``
    (any iterable, read once: :func:`gather_records`; or what it gathered).

    Returns the path of each file under ``md``, ``csv``, ``json``, ``html``, ``fig4``, ``fig5``,
    and the rows under ``rows`` (for :func:`print_tables`). Same records and seed, same bytes.
    """
    out = Path(out_dir)
    registry = _registry(registry)
    gathered = records if isinstance(records, RunRecords) else gather_records(records)
    groups = gathered.groups
    rows = score_groups(groups, seed=seed, n_resamples=n_resamples, realism_resamples=realism_resamples, registry=registry)
    paths: dict[str, Any] = {
        "md": out / "leaderboard.md",
        "csv": out / "leaderboard.csv",
        "json": out / "leaderboard.json",
        "html": out / "leaderboard.html",
        "fig4": out / "fig4.png",
        "fig5": out / "fig5.png",
    }
    from hirlbench.report import learner_matrix
    failed = gathered.failed
    view = learner_matrix.learner_view(groups, seed=seed)
    atomic_write_text(paths["md"], render_markdown(rows, registry) + render_failed_markdown(failed)
                      + learner_matrix.render_markdown(view))
    atomic_write_text(paths["csv"], render_csv(rows))
    atomic_write_text(paths["json"], render_json([*rows, *failed, *view]))
    atomic_write_text(paths["html"], render_html(rows, learner_matrix.render_html(view), registry))
    scope = _figure_scope(groups)
    series = select_series(scope, figure_teachers, registry=registry)
    plot_fig4(scope, series, paths["fig4"], registry)
    plot_fig5(scope, series, paths["fig5"])
    paths["rows"] = rows
    paths["learner_view"] = view
    return paths
