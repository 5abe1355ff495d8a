"""`hirlbench run`: fit learned teachers, deploy every teacher in every task, write records.

Session ``i`` of task ``t`` gets ``SeedSequence(root, spawn_key=(crc32(t), i))`` for every
teacher (common random numbers: teachers meet the same learner seeds), so records depend only
on the seed, never on the number of workers or on which other teachers run.

Cross-fitting: the participants are dealt into ``folds`` folds (:func:`hirlbench.evaluate.participant_folds`);
session ``i`` belongs to fold ``i % folds``. A learned teacher's fold-``k`` model is fitted on the
other folds' participants and deployed only in fold-``k`` sessions, with the content policy of
those participants' sessions of the same task; scripted teachers that use data (``human_rate``)
get the same per-fold policy. Every teacher is compared with every participant of the task.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from hirlbench.results import RecordStore, human_sessions, provenance, session_trace
from hirlbench.session import run_session

DEFAULT_TASKS: tuple[str, ...] = ("reach", "reach_obstacle", "sequential")
DEFAULT_SESSIONS = 30
CHUNK = 5  # pybullet sessions per worker job: amortises sending the fitted model to a worker
KINEMATIC_CHUNK = 250  # kinematic sessions per job: they advance together, so bigger is faster


@dataclass
class TeacherPlan:
    """One teacher as the run deploys it."""

    name: str
    version: int
    family: str
    plugin: str
    params: dict[str, Any]
    decision: str
    predictor: Any = None  #: learned only: features (1, 6) -> probabilities (3,), fold ``fold``'s model
    fold: int = 0  #: the fold whose model and content this plan deploys (records carry it)

    def identity(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "version": self.version,
            "family": self.family,
            "plugin": self.plugin,
            "params": self.params,
            "decision": self.decision,
        }


@dataclass
class RunConfig:
    """Everything a run depends on (recorded)."""

    teachers: Sequence[str]
    tasks: Sequence[str] = DEFAULT_TASKS
    sessions: int = DEFAULT_SESSIONS
    seed: int = 0
    dataset: str | None = None
    decision: str = "argmax"  #: learned teachers: "argmax", "sample" or "argmax,sample" (both)
    params: dict[str, dict] = field(default_factory=dict)  #: teacher -> estimator/teacher params
    backend: str = "pybullet"
    jobs: int = 1
    executor: str = "loky"
    scheduler: str | None = None
    out: Path = Path("hirlbench-results")
    resume: bool = False
    compiled: bool = True  #: False: deploy the fitted scikit-learn model itself (slow reference)
    folds: int = 5  #: cross-fitting folds over participants
    fit_rows: str = "decision"  #: deployed models are fitted on "decision" points (default) or "all" rows


def session_seed(root: int, task: str, index: int) -> np.random.SeedSequence:
    """The seed of session ``index`` of ``task``, the same for every teacher."""
    return np.random.SeedSequence(root, spawn_key=(zlib.crc32(task.encode()), index))


def params_digest(params: dict[str, Any]) -> str:
    """Short digest of a teacher's parameters, so tuned and default runs never share a key."""
    import hashlib
    import json

    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:8]


def session_key(plan: TeacherPlan, task: str, task_version: int, backend: str, index: int, folds: int = 5) -> str:
    return (
        f"session|{plan.name}@{plan.version}#{params_digest(plan.params)}|{task}@{task_version}|"
        f"{backend}|{plan.decision}|f{index % folds}of{folds}|{index:04d}"
    )


_ENV_CACHE: dict[tuple[str, str], Any] = {}


def _env(task: str, backend: str):
    """One environment per (task, backend) per worker process (building one costs ~0.2 s)."""
    key = (task, backend)
    env = _ENV_CACHE.get(key)
    if env is None:
        from hirlbench.plugins import get_registry

        env = _ENV_CACHE[key] = get_registry().task(task).make(backend=backend)
    return env


def run_chunk(plan: TeacherPlan, task: str, indices: Sequence[int], ctx: dict[str, Any]) -> list[dict]:
    """Run sessions ``indices`` of ``plan`` on ``task`` in this process; returns their records.

    On the kinematic backend the sessions advance together (``run_sessions_vectorised``:
    identical numbers to the scalar loop, many times faster); on pybullet one by one.
    """
    from hirlbench.session import SessionConfig

    env = _env(task, ctx["backend"])
    config: SessionConfig = ctx["session_config"]
    seeds = [session_seed(ctx["seed"], task, i) for i in indices]
    ids = [f"{plan.name}-{task}-{i:04d}" for i in indices]
    fold = indices[0] % ctx["folds"] if len(indices) else 0
    assert all(i % ctx["folds"] == fold for i in indices), "a chunk holds sessions of one fold"
    extra = {"content_policy": ctx["content_policy"][fold][task]}
    started = time.perf_counter()
    if ctx["backend"] == "kinematic":
        from hirlbench.vector_session import run_sessions_vectorised

        results = run_sessions_vectorised(task, plan, seeds, config, session_ids=ids, extra=extra)
        each = (time.perf_counter() - started) / max(len(indices), 1)
        done = [(r["outcome"], r["trace"], r.get("content_sources", {}), each) for r in results]
    else:
        done = []
        for ss, sid in zip(seeds, ids):
            t0 = time.perf_counter()
            teacher = _teacher(plan, extra["content_policy"])
            result = run_session(env, teacher, seed=ss, config=config, task_name=task, session_id=sid, extra=extra)
            sources = dict(getattr(teacher, "sources", {}) or {})
            done.append((result.outcome, session_trace(result.rows), sources, time.perf_counter() - t0))
    geometry = env.geometry()
    return [
        {
            **provenance(),
            "kind": "session",
            "key": session_key(plan, task, ctx["task_versions"][task], ctx["backend"], i, ctx["folds"]),
            "fold": {"index": i % ctx["folds"], "folds": ctx["folds"]},
            "run": {"seed": ctx["seed"], "dataset": ctx["dataset"]},
            "teacher": plan.identity(),
            "task": {"name": task, "version": ctx["task_versions"][task], "geometry": geometry},
            "backend": ctx["backend"],
            "session_config": config.as_dict(),
            "seeds": {"root": ctx["seed"], "session_index": i, "spawn_key": list(ss.spawn_key)},
            "wall_time_s": round(wall, 4),
            "metrics": outcome,
            "content_sources": dict(sorted(sources.items())),
            "trace": trace,
        }
        for i, ss, (outcome, trace, sources, wall) in zip(indices, seeds, done)
    ]


def _teacher(plan: TeacherPlan, policy: Any) -> Any:
    from hirlbench.deploy import DeployedTeacher
    from hirlbench.plugins import get_registry

    if plan.family == "learned":
        return DeployedTeacher(plan.predictor, policy, plan.decision)
    return get_registry().teacher(plan.name).build(**plan.params)


def plan_teachers(config: RunConfig, dataset, seed: int) -> tuple[list[TeacherPlan], list[dict]]:
    """Resolve teacher names; cross-fit learned ones (one model per fold). Returns plans (one per
    teacher, decision mode and fold) and the predictive records (out-of-fold scores)."""
    from hirlbench.compile import FittedPredictor, compile_model
    from hirlbench.data.features import compute_features
    from hirlbench.data.structure import decision_points
    from hirlbench.evaluate import fit_and_score
    from hirlbench.plugins import get_registry

    reg = get_registry()
    frame = dataset.frame
    protocol = "decision" if config.fit_rows == "decision" else "grouped"
    X = compute_features(frame)
    rows = decision_points(frame) if config.fit_rows == "decision" else np.ones(len(frame), dtype=bool)
    plans, predictive = [], []
    for name in config.teachers:
        spec = reg.teacher(name)
        params = dict(config.params.get(name, {}))
        resolved = {**dict(spec.params), **params}
        if spec.family != "learned":
            plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, "scripted"))
            continue
        record, models = fit_and_score(spec, dataset, protocol, seed, params=params or None, folds=config.folds)
        predictive.append(
            {
                **provenance(),
                "key": f"predictive|{spec.name}@{spec.version}#{params_digest(record.get('params', {}))}|{protocol}|{config.folds}",
                "run": {"seed": seed, "dataset": dataset.provenance()},
                **record,
            }
        )
        who = frame["participant_id"].astype(str)
        for k, (model, held) in enumerate(zip(models, record["fold_participants"])):
            if config.compiled:
                train_rows = rows & ~who.isin(held).to_numpy()
                predictor = compile_model(model, X_check=X[train_rows])
            else:
                predictor = FittedPredictor(model)
            for mode in config.decision.split(","):
                plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, mode, predictor, k))
    return plans, predictive


def run_benchmark(config: RunConfig, on_start: Callable[[int], None] | None = None,
                  on_done: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``config``: records into ``config.out``; returns a summary (counts, timings)."""
    from hirlbench.data.catalog import open_dataset
    from hirlbench.deploy import content_policies
    from hirlbench.evaluate import participant_folds
    from hirlbench.plugins import get_registry
    from hirlbench.session import SessionConfig

    started = time.perf_counter()
    reg = get_registry()
    tasks = list(config.tasks)
    task_versions = {t: reg.task(t).version for t in tasks}
    for t in tasks:
        if config.backend not in reg.task(t).backends:
            raise ValueError(f"task {t!r} has no backend {config.backend!r}")
    dataset = open_dataset(config.dataset)
    frame = dataset.frame
    folds = participant_folds(frame, config.folds, config.seed)
    who = frame["participant_id"].astype(str)
    policies = [content_policies(frame[~who.isin(held)]) for held in folds]

    store = RecordStore(config.out)
    if not config.resume:
        store.reset()
    done = store.keys()

    for task in tasks:
        key = f"human|{dataset.sha256}|{task}@{task_versions[task]}"
        if key not in done:
            rows = frame[frame["task"] == task]
            sessions = human_sessions(rows)
            fold_of = {p: k for k, held in enumerate(folds) for p in held}
            for sess in sessions:
                sess["fold"] = fold_of.get(sess["participant_id"])
            store.add({
                **provenance(), "kind": "human", "key": key,
                "run": {"seed": config.seed, "dataset": dataset.provenance()},
                "task": {"name": task, "version": task_versions[task]},
                "dataset": dataset.provenance(),
                "participants": sorted(map(str, rows["participant_id"].unique())),
                "folds": folds,
                "sessions": sessions,
            })

    plans, predictive = plan_teachers(config, dataset, config.seed)
    for rec in predictive:
        store.add(rec)

    ctx = {
        "seed": config.seed,
        "backend": config.backend,
        "session_config": SessionConfig(),
        "content_policy": policies,
        "folds": config.folds,
        "task_versions": task_versions,
        "dataset": dataset.provenance(),
    }
    jobs = []
    for plan in plans:
        learned = plan.family == "learned"
        for task in tasks:
            for fold in ([plan.fold] if learned else range(config.folds)):
                todo = [i for i in range(fold, config.sessions, config.folds)
                        if session_key(plan, task, task_versions[task], config.backend, i, config.folds) not in done]
                size = KINEMATIC_CHUNK if config.backend == "kinematic" else CHUNK
                for k in range(0, len(todo), size):
                    jobs.append((plan, task, todo[k:k + size]))
    total = sum(len(j[2]) for j in jobs)
    if on_start:
        on_start(total)
    n_done = 0
    for records in _execute(jobs, ctx, config):
        for rec in records:
            store.add(rec)
        n_done += len(records)
        if on_done:
            on_done(len(records))
    path = store.consolidate()
    return {
        "records": str(path),
        "sessions_run": n_done,
        "sessions_skipped": config.sessions * len({(p.name, p.decision) for p in plans}) * len(tasks) - n_done,
        "seconds": round(time.perf_counter() - started, 2),
        "folds": folds,
    }


def _execute(jobs, ctx, config: RunConfig):
    """Yield each job's records as it finishes: in-process, joblib loky, or a Dask cluster."""
    from joblib import Parallel, delayed

    if config.jobs == 1 and config.executor == "loky":
        for plan, task, idx in jobs:
            yield run_chunk(plan, task, idx, ctx)
        return
    calls = (delayed(run_chunk)(plan, task, idx, ctx) for plan, task, idx in jobs)
    if config.executor == "dask":
        import joblib
        from dask.distributed import Client

        with Client(config.scheduler) if config.scheduler else Client(processes=True, n_workers=config.jobs, threads_per_worker=1) as _client:
            with joblib.parallel_config(backend="dask"):
                yield from Parallel(return_as="generator_unordered")(calls)
        return
    yield from Parallel(n_jobs=config.jobs, backend="loky", return_as="generator_unordered")(calls)


def _bench_chunk(task: str, teacher: str, indices) -> int:
    """Scripted-teacher sessions on the pybullet backend (for `hirlbench bench`); returns moves."""
    from hirlbench.plugins import get_registry
    from hirlbench.session import run_session

    env = _env(task, "pybullet")
    moves = 0
    for i in indices:
        tutor = get_registry().teacher(teacher).build()
        moves += run_session(env, tutor, seed=session_seed(0, task, i), record_rows=True).outcome["steps"]
    return moves
