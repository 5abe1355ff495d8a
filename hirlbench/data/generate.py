"""Generate a synthetic teaching dataset: persona teachers teaching the real learner in the real tasks.

Reproducible from one seed: participant ``i`` gets ``SeedSequence(seed).spawn(n)[i]``, which seeds
its persona and (spawned again) its session on each task. The same seed gives a byte-identical
data file, whatever the number of workers.
"""

from __future__ import annotations

import json
import os
import shutil
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

DATA_FILE = "sessions.parquet"
STAGE_NAME = ".hirlbench-generate"  #: where `dataset generate` writes before it moves the files into --out


@dataclass(frozen=True)
class SessionJob:
    """One (participant, task) session of the generator."""

    participant: int
    participant_seed: int
    task: str
    session_seed: np.random.SeedSequence


def plan_jobs(participants: int, seed: int, tasks: Sequence[str]) -> list[SessionJob]:
    """The generator's sessions, in file order, with their seeds."""
    jobs = []
    for i, pss in enumerate(np.random.SeedSequence(seed).spawn(participants)):
        persona_seed = int(pss.generate_state(1, dtype=np.uint32)[0])
        for task, sss in zip(tasks, pss.spawn(len(tasks))):
            jobs.append(SessionJob(i + 1, persona_seed, task, sss))
    return jobs


#: optional columns a generator may add (docs/dataset-schema.md): its own decision probabilities
#: at each row, and the reaction delay of a feedback press
GENERATOR_COLUMNS: tuple[str, ...] = ("p_none", "p_demonstration", "p_feedback", "reaction_delay_s")


def run_job(job: SessionJob, teacher: str, backend: str) -> tuple[pd.DataFrame, dict]:
    """Run one generator session in this process; returns its rows and the persona.

    A teacher that keeps a ``trace`` (session step -> (p_none, p_demonstration, p_feedback,
    delay)) gets those as the optional :data:`GENERATOR_COLUMNS`; a demonstration's continuation
    rows are certain (p_demonstration 1).
    """
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import run_session

    reg = get_registry()
    env = reg.task(job.task).make(backend=backend)
    try:
        tutor = reg.teacher(teacher).build(participant_seed=job.participant_seed)
        pid = f"P{job.participant:02d}"
        result = run_session(
            env, tutor, seed=job.session_seed, task_name=job.task,
            session_id=f"{pid}-{job.task}", participant_id=pid,
        )
    finally:
        env.close()
    persona = tutor.persona.as_dict() if hasattr(tutor, "persona") else {}
    rows = result.rows
    trace = getattr(tutor, "trace", None)
    if trace is not None:
        rows = with_generator_columns(rows, trace)
    return rows, {"participant_id": pid, **persona}


#: mixed into the run seed to seed the fresh people of ``--reference fresh:N`` (ASCII "FRSH")
FRESH_SEED_TAG = 0x46525348


def fresh_seed(run_seed: int) -> int:
    """The generator seed of a run's fresh people: ``SeedSequence([run_seed, FRESH_SEED_TAG])``'s
    first 32-bit word (documented in docs/metrics-and-leaderboard.md, "--reference fresh:N")."""
    return int(np.random.SeedSequence([int(run_seed), FRESH_SEED_TAG]).generate_state(1, dtype=np.uint32)[0])


def fresh_people(teacher: str, participants: int, seed: int, tasks: Sequence[str], backend: str,
                 jobs: int = 1) -> pd.DataFrame:
    """``participants`` new people of the generator ``teacher``, as :func:`generate` makes them (the
    same :func:`plan_jobs` and :func:`run_job`, one row per move), held in memory: the rows of
    every (person, task) session in file order. Their ids are ``F01``, ``F02``, ... (sessions
    ``F01-reach``, ...), so they are never taken for the recorded people ``P01``, ...
    """
    from joblib import Parallel, delayed

    planned = plan_jobs(participants, seed, tasks)
    runner = Parallel(n_jobs=jobs, return_as="generator")  # ordered: the rows never depend on jobs
    frames = [rows for rows, _ in runner(delayed(run_job)(job, teacher, backend) for job in planned)]
    frame = pd.concat(frames, ignore_index=True)
    for col in ("participant_id", "session_id"):
        frame[col] = "F" + frame[col].astype(str).str[1:]
    return frame


def with_generator_columns(rows: pd.DataFrame, trace: dict) -> pd.DataFrame:
    """``rows`` of one session with the teacher's per-step probabilities as extra columns."""
    n = len(rows)
    probs = np.zeros((n, 3))
    probs[:, 1] = 1.0  # rows the teacher was not asked about: inside a demonstration
    delay = np.full(n, np.nan)
    for step, (p_none, p_demo, p_fb, d) in trace.items():
        i = step - 1  # one row per session step, in order
        if i < n:
            probs[i] = (p_none, p_demo, p_fb)
            if d is not None and rows["label"].iat[i] == "feedback":
                delay[i] = d
    out = rows.copy()
    for k, name in enumerate(GENERATOR_COLUMNS[:3]):
        out[name] = np.round(probs[:, k], 6)
    out["reaction_delay_s"] = np.round(delay, 3)
    return out


def expand_moves(frame: pd.DataFrame, rows_per_move: int) -> pd.DataFrame:
    """Log ``rows_per_move`` rows (frames) per move, as a GUI sampling K frames per move would.

    Frame j (0-based) of a move repeats the move's row with ``t_episode`` / ``t_session``
    advanced by ``j / K`` of a step and ``step`` numbering frames within the episode; every
    frame carries the move's label, feedback value and demonstration id (the decision holds for
    the whole move), the counts before the move, and ``episode_success`` only on the episode's
    last frame.
    """
    k = int(rows_per_move)
    if k == 1:
        return frame
    gap = frame.groupby("session_id", sort=False)["t_session"].diff().where(lambda g: g > 0)
    step_len = float(gap.median()) if gap.notna().any() else 1.0
    out = frame.loc[frame.index.repeat(k)].reset_index(drop=True)
    j = np.tile(np.arange(k), len(frame))
    out["step"] = (out["step"] - 1) * k + j + 1
    out["t_episode"] = out["t_episode"] + j * step_len / k
    out["t_session"] = out["t_session"] + j * step_len / k
    out["episode_success"] = out["episode_success"] & (j == k - 1)
    return out


def generate(
    out_dir: str | Path,
    participants: int = 30,
    seed: int = 0,
    tasks: Sequence[str] | None = None,
    backend: str = "pybullet",
    teacher: str | None = None,
    jobs: int = 1,
    on_session: Callable[[], None] | None = None,
    name: str | None = None,
    rows_per_move: int = 1,
) -> dict:
    """Generate the dataset folder ``out_dir`` (data file, datacard, checksum); returns the card.

    ``tasks`` default to the registry's :meth:`~hirlbench.plugin.registry.Registry.default_tasks`;
    ``teacher`` to the generator of the default dataset.
    """
    from joblib import Parallel, delayed

    from hirlbench.plugin.manager import get_registry

    reg = get_registry()
    tasks = list(reg.default_tasks()) if tasks is None else tasks
    default_teacher = reg.default_dataset().generator
    teacher = teacher or default_teacher

    from hirlbench.data.validate import validate

    out = Path(out_dir)
    planned = plan_jobs(participants, seed, tasks)
    started = time.perf_counter()
    results: list[tuple[pd.DataFrame, dict]] = []
    runner = Parallel(n_jobs=jobs, return_as="generator")  # ordered: file order never depends on jobs
    for res in runner(delayed(run_job)(job, teacher, backend) for job in planned):
        results.append(res)
        if on_session:
            on_session()
    frame = expand_moves(pd.concat([r[0] for r in results], ignore_index=True), rows_per_move)
    personas = {p["participant_id"]: p for _, p in results}
    validate(frame, source="generated dataset", known_tasks=tasks)
    out.mkdir(parents=True, exist_ok=True)
    stage = out / STAGE_NAME  # every file is written here first, then moved into place: never a data file without its card
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir()
    try:
        card = _write_dataset(frame, stage, out, reg, tasks, teacher, default_teacher, participants, seed, backend,
                              rows_per_move, name, personas, started)
        for file in (DATA_FILE, "datacard.json", "datacard.md", "SHA256SUMS"):
            os.replace(stage / file, out / file)  # renames need no space: once written, all of them land
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return card


def _write_dataset(frame, stage: Path, out: Path, reg, tasks, teacher, default_teacher, participants, seed, backend,
                   rows_per_move, name, personas, started) -> dict:
    """Write the data file, its datacards and checksums into ``stage``; the datacard."""
    from hirlbench.data.io import sha256_file, write_table
    from hirlbench.data.summary import summarize
    from hirlbench.run.records import atomic_write_text, jsonable

    data_path = stage / DATA_FILE
    write_table(frame, data_path)
    digest = sha256_file(data_path)
    from hirlbench.data.judge import optimal_moves

    optimal = optimal_moves(reg, tasks)
    stats = summarize(frame, optimal=optimal)
    spec = reg.teacher(teacher)
    command = f"hirlbench dataset generate --participants {participants} --seed {seed} --backend {backend}"
    command += f" --teacher {teacher}" if teacher != default_teacher else ""
    command += f" --rows-per-move {rows_per_move}" if rows_per_move != 1 else ""
    card = {
        "name": name or out.name,
        "version": spec.version,
        "synthetic": True,
        "generator": {
            "command": f"{command} --out {out}",
            "participants": participants,
            "seed": seed,
            "tasks": list(tasks),
            "backend": backend,
            "teacher": teacher,
            "teacher_version": spec.version,
            "rows_per_move": rows_per_move,
            "seconds": round(time.perf_counter() - started, 1),
            "python": platform.python_version(),
        },
        "file": DATA_FILE,
        "sha256": digest,
        "size_bytes": data_path.stat().st_size,
        "licence": "CC0-1.0 (synthetic data generated by hirlbench)",
        "calibration": calibration(frame, stats),
        "summary": stats,
        "personas": list(personas.values()),
    }
    atomic_write_text(stage / "datacard.json", json.dumps(card, indent=2, sort_keys=True, default=jsonable) + "\n")
    atomic_write_text(stage / "datacard.md", datacard_markdown(card))
    atomic_write_text(stage / "SHA256SUMS", f"{digest}  {DATA_FILE}\n")
    return card


#: (statistic, target text, check, source) of the calibration table in every datacard
def _within(lo: float, hi: float) -> Callable[[Any], bool]:
    return lambda v: v is not None and lo <= v <= hi


CALIBRATION_TARGETS: tuple[tuple[str, str, Callable[[Any], bool], str], ...] = (
    ("label_share.none", "0.84 +- 0.03", _within(0.81, 0.87), "paper (Christofi et al. data): about 84-85 %"),
    ("label_share.demonstration", "0.10 +- 0.03", _within(0.07, 0.13), "paper: about 9-10 %"),
    ("label_share.feedback", "0.06 +- 0.03", _within(0.03, 0.09), "paper: about 6 %"),
    ("feedback_positive_share", "0.60-0.78", _within(0.60, 0.78), "CHARM: 66 % positive; Thomaz & Breazeal 2008"),
    ("positive_share_iqr", ">= 0.10", lambda v: v is not None and v >= 0.10, "CHARM: per-person IQR 0.59-0.77"),
    ("feedback_agrees_with_judged_move", ">= 0.75", lambda v: v is not None and v >= 0.75, "assumption (informative feedback)"),
    ("reaction_delay_median_s", "0.8-1.3", _within(0.8, 1.3), "CHARM: median 1.01 s (p10 0.45, p90 2.38)"),
    ("interventions_per_session_cv", ">= 0.3", lambda v: v is not None and v >= 0.3, "paper Fig. 5: people vary widely"),
    ("sessions_with_a_budget_spent", "> 0", lambda v: v is not None and v > 0, "assumption: budgets bind for some people"),
    ("reach_rate_last_over_first_fifth", "> 1", lambda v: v is not None and v > 1, "paper Fig. 5, task 1: more interventions later"),
)


def _registered_tasks() -> list[str]:
    from hirlbench.plugin.manager import get_registry

    return get_registry().default_tasks()


def calibration(frame: pd.DataFrame, stats: dict | None = None) -> dict:
    """The statistics the generator is calibrated to, measured on ``frame``, beside their targets."""
    from hirlbench.data.summary import session_table, summarize

    stats = stats if stats is not None else summarize(frame)
    sessions = session_table(frame)
    counts = sessions["interventions"].to_numpy(dtype=float)
    by_person = stats.get("feedback_positive_share_by_participant") or {}
    delay = stats.get("reaction_delay_s") or {}
    fifths = stats.get("intervention_rate_by_fifth", {})
    # the paper's task 1 (the statistic keeps its published name) is the first registered task
    first_task = next((fifths[t] for t in _registered_tasks() if t in fifths), None)
    spent = (sessions["demo_steps"] >= sessions["demo_budget"]) | (sessions["feedback"] >= sessions["feedback_budget"])
    measured = {
        "label_share.none": stats["label_share"]["none"],
        "label_share.demonstration": stats["label_share"]["demonstration"],
        "label_share.feedback": stats["label_share"]["feedback"],
        "feedback_positive_share": stats.get("feedback_positive_share"),
        "positive_share_iqr": (by_person["q3"] - by_person["q1"]) if by_person else None,
        "feedback_agrees_with_judged_move": stats.get("feedback_agrees_with_judged_move"),
        "reaction_delay_median_s": delay.get("median"),
        "interventions_per_session_cv": float(counts.std() / counts.mean()) if counts.mean() else None,
        "sessions_with_a_budget_spent": int(spent.sum()),
        "reach_rate_last_over_first_fifth": (first_task[4] / first_task[0]) if first_task and first_task[0] else None,
    }
    table = []
    for name, target, check, source in CALIBRATION_TARGETS:
        value = measured[name]
        value = round(float(value), 4) if isinstance(value, float) else value
        table.append({"statistic": name, "measured": value, "target": target, "met": bool(check(value)), "source": source})
    return {
        "targets": table,
        "label_share": {k: round(float(v), 4) for k, v in stats["label_share"].items()},
        "max_demo_steps_per_session": int(sessions["demo_steps"].max()),
        "max_feedback_per_session": int(sessions["feedback"].max()),
    }


def datacard_markdown(card: dict) -> str:
    """The human-readable datacard."""
    cal = card["calibration"]
    gen = card["generator"]
    share = cal["label_share"]
    styles: dict[str, int] = {}
    for p in card["personas"]:
        styles[p.get("style", "?")] = styles.get(p.get("style", "?"), 0) + 1
    s = card["summary"]
    lines = [
        f"# Datacard: {card['name']} (version {card['version']})",
        "",
        "**This dataset is synthetic.** It was not recorded from people. The human teaching data of",
        "the paper (Christofi et al.) is not public, so hirlbench ships sessions generated in its own",
        "tasks by a population of human-like *persona* teachers (`persona` teacher, see",
        "`docs/persona-teachers.md`) teaching the real Q-learning + policy-shaping learner.",
        "Use it to develop and compare simulated teachers; do not read its numbers as facts about",
        "humans. A lab with real human sessions in schema v1 runs every command on its own file with",
        "`--dataset PATH` (see `docs/dataset-schema.md`).",
        "",
        "## How it was made",
        "",
        f"- Command: `{gen['command']}` ({gen['seconds']} s on this machine)",
        f"- Teacher `{gen['teacher']}` version {gen.get('teacher_version', 1)}; rows per move: {gen.get('rows_per_move', 1)}",
        f"- {gen['participants']} participants x {len(gen['tasks'])} tasks ({', '.join(gen['tasks'])}), "
        f"backend `{gen['backend']}`, teacher `{gen['teacher']}`, root seed {gen['seed']}",
        "- Budgets per session: 150 demonstration steps, 75 feedback signals",
        "- Persona styles drawn: " + ", ".join(f"{k} {v}" for k, v in sorted(styles.items())),
        "",
        "## Size and balance",
        "",
        f"- File: `{card['file']}`, {card['size_bytes']:,} bytes, sha256 `{card['sha256']}`",
        f"- Rows: {s['rows']:,}; participants: {s['participants']}; sessions: {s['sessions']}",
        f"- Labels: none {share['none']:.1%}, demonstration {share['demonstration']:.1%}, "
        f"feedback {share['feedback']:.1%} (target about 84 / 10 / 6 %)",
        "",
        "## Calibration (measured on this file)",
        "",
        "| statistic | measured | target | met | source |",
        "| --- | ---: | --- | --- | --- |",
        *[
            f"| {t['statistic']} | {t['measured']} | {t['target']} | {'yes' if t['met'] else 'NO'} | {t['source']} |"
            for t in cal["targets"]
        ],
        "",
        f"Most demonstration steps in one session: {cal['max_demo_steps_per_session']} (budget 150); "
        f"most feedback: {cal['max_feedback_per_session']} (budget 75). Intervention rate per fifth of the "
        "session, by task: " + "; ".join(
            f"{task} {', '.join(f'{v:.3f}' for v in rates)}" for task, rates in s.get("intervention_rate_by_fifth", {}).items()
        ) + ".",
        "",
        "## Licence",
        "",
        f"{card['licence']}",
        "",
    ]
    return "\n".join(lines)
