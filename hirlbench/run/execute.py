"""`hirlbench run`: fit learned teachers, deploy every teacher in every task, write records.

Session ``i`` of task ``t`` gets ``SeedSequence(root, spawn_key=(crc32(t), i))`` for every
teacher (common random numbers: teachers meet the same learner seeds), so records depend only
on the seed, never on the number of workers or on which other teachers run.

Cross-fitting: the participants are dealt into ``folds`` folds (:func:`hirlbench.fit.evaluate.participant_folds`);
session ``i`` belongs to fold ``i % folds``. A learned teacher's fold-``k`` model is fitted on the
other folds' participants and deployed only in fold-``k`` sessions, with the content policy of
those participants' sessions of the same task; scripted teachers that use data (``human_rate``)
get the same per-fold policy. Every teacher is compared with every participant of the task.

Safety (issue 12): every input is checked before the output folder is locked and written; a
plugin's failing teacher fails its own sessions with ``error`` records (see ``docs/benchmark.md``).
"""

from __future__ import annotations

import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from hirlbench.errors import HirlbenchError, PluginError, SchedulerError
from hirlbench.sim.guard import DEFAULT_DECISION_TIME_LIMIT_S, GuardedPredictor, guarded_factory
from hirlbench.run.outdir import FolderLock, check_output_folder, claim
from hirlbench.plugin.params import blame_params, check_params
from hirlbench.run.records import RecordStore, human_sessions, provenance
from hirlbench.sim.session import DEFAULT_BATCH_SIZE

DEFAULT_SESSIONS = 30
CHUNK = 5  # pybullet sessions per worker job: amortises sending the fitted model to a worker
KINEMATIC_CHUNK = DEFAULT_BATCH_SIZE  # kinematic sessions per job: one engine lock-step batch (1.4-1.7x the sessions/s of 250)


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
    failure: str | None = None  #: why the plugin's teacher cannot run (its sessions get error records)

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
    tasks: Sequence[str] = field(default_factory=lambda: _registry().default_tasks())  #: default: every registered task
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
    learners: Sequence[str] = field(default_factory=lambda: [_registry().default_learner()])  #: every teacher teaches every one of these
    learner_params: dict[str, dict] = field(default_factory=dict)  #: learner -> params overrides
    force: bool = False  #: write into a folder that holds files hirlbench did not write
    decision_time_limit_s: float | None = DEFAULT_DECISION_TIME_LIMIT_S  #: per ``decide`` call; None: none


def _registry() -> Any:
    from hirlbench.plugin.manager import get_registry

    return get_registry()


class RunConfigError(HirlbenchError, ValueError):
    """A run option that cannot work (no tasks, a bad seed, a backend a task lacks, ...)."""


def session_seed(root: int, task: str, index: int) -> np.random.SeedSequence:
    """The seed of session ``index`` of ``task``, the same for every teacher."""
    return np.random.SeedSequence(root, spawn_key=(zlib.crc32(task.encode()), index))


def params_digest(params: dict[str, Any]) -> str:
    """Short digest of a teacher's parameters, so tuned and default runs never share a key."""
    import hashlib
    import json

    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:8]


@dataclass
class LearnerPlan:
    """One learner as the run deploys it."""

    name: str
    version: int
    family: str
    plugin: str
    params: dict[str, Any]  #: the overrides passed to the factory
    resolved: dict[str, Any]  #: the params the built learner reports (recorded)

    def identity(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version, "family": self.family, "plugin": self.plugin,
                "params": self.resolved}

    def tag(self) -> str:
        """The learner's part of a session key: name, version and params digest."""
        return f"{self.name}@{self.version}#{params_digest(self.resolved)}"


def plan_learners(config: Any) -> list[LearnerPlan]:
    """Resolve the run's learner names (unknown ones raise with 'did you mean')."""
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import SessionConfig

    plans = []
    for name in dict.fromkeys(getattr(config, "learners", None) or [get_registry().default_learner()]):
        spec = get_registry().learner(name)
        params = dict(getattr(config, "learner_params", {}).get(name, {}))
        resolved = SessionConfig(learner=spec, learner_params=params).resolved_learner_params()
        plans.append(LearnerPlan(spec.name, spec.version, spec.family, spec.plugin, params, resolved))
    return plans


def run_tag(seed: int, dataset_sha256: str) -> str:
    """The part of every key that names the run's seed and dataset: ``seed0|data3f2a9c1e5b7d``."""
    return f"seed{seed}|data{(dataset_sha256 or 'none')[:12]}"


def setup_digest(session_config: Any) -> str:
    """Digest of the learner's params and the session budgets (``SessionConfig.as_dict()``)."""
    return params_digest(session_config.as_dict() if hasattr(session_config, "as_dict") else dict(session_config))


def session_key(plan: TeacherPlan, task: str, task_version: int, backend: str, index: int, folds: int = 5, *,
                seed: int = 0, dataset_sha256: str = "", setup: str = "") -> str:
    """Key of one session record: teacher (version, params digest), task, backend, decision mode,
    fold, learner and budgets digest, seed, dataset sha256 and session index — two sessions that
    could differ never share a key."""
    return (
        f"session|{plan.name}@{plan.version}#{params_digest(plan.params)}|{task}@{task_version}|"
        f"{backend}|{plan.decision}|f{index % folds}of{folds}|learner#{setup}|{run_tag(seed, dataset_sha256)}|"
        f"{index:04d}"
    )


def _key_of(ctx: dict[str, Any], plan: TeacherPlan, task: str, index: int, learner: LearnerPlan | None = None) -> str:
    setup = ctx["setup"] if learner is None else f"{learner.tag()}#{ctx['setup']}"
    return session_key(plan, task, ctx["task_versions"][task], ctx["backend"], index, ctx["folds"], seed=ctx["seed"],
                       dataset_sha256=ctx["dataset"].get("sha256", ""), setup=setup)


_ENV_CACHE: dict[tuple[str, str], Any] = {}


def _env(task: str, backend: str):
    """One environment per (task, backend) per worker process (building one costs ~0.2 s)."""
    key = (task, backend)
    env = _ENV_CACHE.get(key)
    if env is None:
        from hirlbench.plugin.manager import get_registry

        env = _ENV_CACHE[key] = get_registry().task(task).make(backend=backend)
    return env


def run_chunk(plan: TeacherPlan, task: str, indices: Sequence[int], ctx: dict[str, Any],
              learner: LearnerPlan | None = None) -> list[dict]:
    """Run sessions ``indices`` of ``plan`` teaching ``learner`` on ``task`` in this process; their records.

    Where the task declares the backend batched (``TaskSpec.batch_backends``) the sessions
    advance together over one array env; elsewhere one after the other on this process's env.
    Either way through the one engine (:func:`hirlbench.sim.session.run_sessions`).
    """
    from dataclasses import replace

    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import SessionConfig, run_sessions

    watch_parent(ctx.get("parent_pid"))
    learner = learner or plan_learners(None)[0]
    backend = ctx["backend"]
    spec = get_registry().task(task)
    env = _env(task, backend)
    config: SessionConfig = replace(ctx["session_config"], learner=learner.name, learner_params=learner.params)
    seeds = [session_seed(ctx["seed"], task, i) for i in indices]
    ids = [f"{plan.name}-{task}-{i:04d}" for i in indices]
    fold = indices[0] % ctx["folds"] if len(indices) else 0
    assert all(i % ctx["folds"] == fold for i in indices), "a chunk holds sessions of one fold"
    extra = {"content_policy": ctx["content_policy"][fold][task]}
    started = time.perf_counter()
    done: list[Any] = []
    if plan.failure is not None:
        done = [PluginError(plan.plugin, plan.name, plan.failure)] * len(indices)
    elif spec.batched(backend):
        try:
            results = run_sessions(spec, _teacher_source(plan, ctx), seeds, config, session_ids=ids, extra=extra)
        except PluginError as exc:  # a lock-step batch fails as a whole
            done = [exc] * len(indices)
        else:
            each = (time.perf_counter() - started) / max(len(indices), 1)
            done = [(r, each) for r in results]
    else:
        for ss, sid in zip(seeds, ids):
            t0 = time.perf_counter()
            try:
                (r,) = run_sessions(env, _teacher_source(plan, ctx), [ss], config, task_name=task, session_ids=[sid],
                                    extra=extra)
            except PluginError as exc:
                done.append(exc)
                continue
            done.append((r, time.perf_counter() - t0))
    return _records(plan, task, indices, seeds, done, ctx, learner, env.geometry())


def _records(plan, task, indices, seeds, done, ctx, learner: LearnerPlan, geometry) -> list[dict]:
    session_config = {**ctx["session_config"].as_dict(), "learner": learner.resolved}
    out = []
    for i, ss, res in zip(indices, seeds, done):
        base = {
            **provenance(),
            "key": _key_of(ctx, plan, task, i, learner),
            "fold": {"index": i % ctx["folds"], "folds": ctx["folds"]},
            "run": {"seed": ctx["seed"], "dataset": ctx["dataset"]},
            "teacher": plan.identity(),
            "learner": learner.identity(),
            "task": {"name": task, "version": ctx["task_versions"][task], "geometry": geometry},
            "backend": ctx["backend"],
            "session_config": session_config,
            "seeds": {"root": ctx["seed"], "session_index": i, "spawn_key": list(ss.spawn_key)},
        }
        if isinstance(res, PluginError):
            out.append({**base, "kind": "error",
                        "error": {"plugin": res.plugin, res.kind: res.item, "reason": res.reason, "message": str(res)}})
            continue
        r, wall = res
        out.append({**base, "kind": "session", "wall_time_s": round(wall, 4), "metrics": r["outcome"],
                    "content_sources": dict(sorted(r["content_sources"].items())), "trace": r["trace"]})
    return out


def _teacher(plan: TeacherPlan, policy: Any, ctx: dict[str, Any]) -> Any:
    """The runtime teacher of one session: a deployed learned model, or the plugin's teacher, guarded."""
    from hirlbench.fit.deploy import DeployedTeacher
    from hirlbench.plugin.manager import get_registry

    if plan.family == "learned":
        return DeployedTeacher(plan.predictor, policy, plan.decision)
    return guarded_factory(get_registry().teacher(plan.name), dict(plan.params), ctx.get("time_limit_s"))()


def _teacher_source(plan: TeacherPlan, ctx: dict[str, Any]) -> Any:
    """What the engine deploys: the learned plan, or a factory of guarded teachers."""
    if plan.family == "learned":
        return plan
    from hirlbench.plugin.manager import get_registry

    return guarded_factory(get_registry().teacher(plan.name), dict(plan.params), ctx.get("time_limit_s"))


_WATCHING: list[int] = []


def watch_parent(parent_pid: int | None, interval_s: float = 1.0) -> None:
    """In a worker process: exit at once when the run's main process has gone (no orphaned workers).

    Started once per process by the first job; a no-op in the main process itself.
    """
    import threading

    if parent_pid is None or os.getpid() == parent_pid or _WATCHING:
        return
    _WATCHING.append(parent_pid)

    first_parent = os.getppid()

    def alive() -> bool:  # a dead parent is reaped, or (a zombie) has handed this process to a reaper
        if os.getppid() != first_parent:
            return False
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass
        return True

    def loop() -> None:
        while True:
            time.sleep(interval_s)
            if not alive():
                os._exit(1)

    threading.Thread(target=loop, name="hirlbench-parent-watch", daemon=True).start()


def plan_teachers(config: RunConfig, dataset, seed: int,
                  notes: list[str] | None = None) -> tuple[list[TeacherPlan], list[dict]]:
    """Resolve teacher names; cross-fit learned ones (one model per fold). Returns plans (one per
    teacher, decision mode and fold) and the predictive records (out-of-fold scores).

    Parameters are checked and scripted teachers built once here, so a bad value fails before
    anything is written. A learned plugin whose model fails to fit gets plans marked failed (its
    sessions become error records); a model that cannot be compiled is deployed as fitted.
    """
    from hirlbench.fit.compile import CompileError, FittedPredictor, compile_model
    from hirlbench.data.features import compute_features
    from hirlbench.data.structure import decision_points
    from hirlbench.fit.evaluate import fit_and_score
    from hirlbench.plugin.manager import get_registry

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
            check_params(spec, params)
            with blame_params(spec, params):  # a bad value fails here, not inside a session
                spec.build(**params)
            plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, "scripted"))
            continue
        try:
            record, models = fit_and_score(spec, dataset, protocol, seed, params=params or None, folds=config.folds)
        except HirlbenchError:
            raise
        except Exception as exc:  # the plugin's model failed to fit: its sessions fail, the others run
            reason = f"fitting its decision model raised {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
            for k in range(config.folds):
                for mode in config.decision.split(","):
                    plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, mode,
                                             fold=k, failure=reason))
            continue
        predictive.append(
            {
                **provenance(),
                "key": f"predictive|{spec.name}@{spec.version}#{params_digest(record.get('params', {}))}|{protocol}|"
                       f"{config.folds}|{run_tag(seed, dataset.sha256)}",
                "run": {"seed": seed, "dataset": dataset.provenance()},
                **record,
            }
        )
        who = frame["participant_id"].astype(str)
        for k, (model, held) in enumerate(zip(models, record["fold_participants"])):
            predictor = None
            if config.compiled:
                train_rows = rows & ~who.isin(held).to_numpy()
                try:
                    predictor = compile_model(model, X_check=X[train_rows])
                except CompileError as exc:  # e.g. a plugin's own classifier: deploy it as fitted
                    if notes is not None and k == 0:
                        notes.append(f"teacher {spec.name!r} is deployed as fitted, not compiled: {exc}")
            if predictor is None:
                predictor = FittedPredictor(model)
            predictor = GuardedPredictor(predictor, spec.plugin, spec.name)
            for mode in config.decision.split(","):
                plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, mode, predictor, k))
    return plans, predictive


def check_config(config: RunConfig, reg: Any) -> None:
    """Every option of a run that can be checked without data: one sentence for the first problem."""
    from hirlbench.fit.deploy import DECISION_MODES

    if isinstance(config.seed, bool) or not isinstance(config.seed, int) or config.seed < 0:
        raise RunConfigError(f"--seed must be a whole number >= 0, got {config.seed!r}")
    if not isinstance(config.sessions, int) or config.sessions < 1:
        raise RunConfigError(f"--sessions must be at least 1, got {config.sessions!r}")
    if not isinstance(config.jobs, int) or config.jobs < 1:
        raise RunConfigError(f"--jobs must be at least 1, got {config.jobs!r}")
    if not list(config.teachers):
        raise RunConfigError("name at least one --teacher (or --all); `hirlbench list teachers` shows them")
    if not list(config.tasks):
        raise RunConfigError("--tasks names no task; give one or more of " + ", ".join(reg.names("tasks")))
    for name in config.teachers:
        reg.teacher(name)
    for name in config.params:
        if name not in config.teachers:
            raise RunConfigError(f"parameters were given for teacher {name!r}, which is not in this run")
    for t in config.tasks:
        reg.task(t).check_backend(config.backend)
    modes = config.decision.split(",")
    if not modes or any(m not in DECISION_MODES for m in modes):
        raise RunConfigError(f"--decision must be argmax, sample or argmax,sample; got {config.decision!r}")
    if config.executor not in ("loky", "dask"):
        raise RunConfigError(f"--executor must be loky or dask, got {config.executor!r}")
    if isinstance(config.folds, bool) or not isinstance(config.folds, int) or config.folds < 2:
        raise RunConfigError(f"--folds must be at least 2, got {config.folds!r}")
    if config.fit_rows not in ("decision", "all"):
        raise RunConfigError(f"--fit-rows must be decision or all, got {config.fit_rows!r}")
    if config.scheduler is not None and config.executor != "dask":
        raise RunConfigError("--scheduler needs --executor dask")
    limit = config.decision_time_limit_s
    if limit is not None and (not isinstance(limit, (int, float)) or not limit > 0 or limit != limit):
        raise RunConfigError(f"--decision-time-limit must be a positive number of seconds, got {limit!r}")


def check_scheduler(address: str, timeout_s: float = 5.0) -> str:
    """``address`` if a TCP connection to it opens within ``timeout_s``, else a SchedulerError sentence."""
    import socket
    from urllib.parse import urlsplit

    text = address.strip()
    parsed = urlsplit(text if "://" in text else f"tcp://{text}")
    try:
        host, port = parsed.hostname, parsed.port
    except ValueError:
        host, port = None, None
    if parsed.scheme not in ("tcp", "tls") or not host or port is None:
        raise SchedulerError(f"--scheduler {address!r} is not a Dask scheduler address of the form tcp://HOST:PORT")
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise SchedulerError(f"no Dask scheduler answers at {address!r} ({why}); start one or leave out --scheduler") from None
    return address


def machine_cores() -> int:
    """Cores this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return max(os.cpu_count() or 1, 1)


def check_resume(store: RecordStore, seed: int, sha256: str) -> None:
    """Refuse ``--resume`` into a folder whose records were made with another seed or dataset."""
    for rec in store.iter_records():
        run = rec.get("run") or {}
        theirs_seed = run.get("seed")
        theirs_sha = (run.get("dataset") or {}).get("sha256")
        if theirs_seed is not None and theirs_seed != seed:
            raise RunConfigError(
                f"--resume: the records in {str(store.folder)!r} were made with --seed {theirs_seed}, not {seed}; "
                "resume with the same seed, or write to another --out"
            )
        if theirs_sha and sha256 and theirs_sha != sha256:
            raise RunConfigError(
                f"--resume: the records in {str(store.folder)!r} were made on another dataset "
                f"(sha256 {theirs_sha[:12]}, this one {sha256[:12]}); resume with the same dataset, or write to another --out"
            )


def run_benchmark(config: RunConfig, on_start: Callable[[int], None] | None = None,
                  on_done: Callable[[int], None] | None = None,
                  on_finish: Callable[[], None] | None = None,
                  on_records: Callable[[Iterator[dict]], Any] | None = None) -> dict[str, Any]:
    """Run ``config``: records into ``config.out``; returns a summary (counts, failures, notes, timings).

    Every input is checked first (options, output folder, scheduler, dataset, parameters, fits);
    only then is the folder locked and written. ``on_records`` is handed every record of the
    folder in key order while they are merged into ``records.jsonl``
    (:meth:`RecordStore.consolidate`); ``on_finish`` runs after, while the lock is still held
    (the command line writes the leaderboard there, from what ``on_records`` gathered).
    """
    from hirlbench.data.catalog import open_dataset
    from hirlbench.fit.deploy import content_policies
    from hirlbench.fit.evaluate import participant_folds
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import SessionConfig

    started = time.perf_counter()
    reg = get_registry()
    check_config(config, reg)
    out = check_output_folder(config.out, force=config.force)
    if config.executor == "dask" and config.scheduler:
        check_scheduler(config.scheduler)
    tasks = list(config.tasks)
    task_versions = {t: reg.task(t).version for t in tasks}
    dataset = open_dataset(config.dataset)
    frame = dataset.frame
    folds = participant_folds(frame, config.folds, config.seed)
    who = frame["participant_id"].astype(str)
    policies = [content_policies(frame[~who.isin(held)]) for held in folds]
    store = RecordStore(out)
    if config.resume:
        check_resume(store, config.seed, dataset.sha256)
    notes: list[str] = []
    plans, predictive = plan_teachers(config, dataset, config.seed, notes)
    session_config = SessionConfig()
    cores = machine_cores()
    jobs = config.jobs
    if jobs > cores:
        notes.append(f"--jobs {jobs} capped at {cores}, the cores of this machine")
        jobs = cores

    with FolderLock(out):  # from here on the folder is written; nothing above wrote anything
        claim(out)
        if not config.resume:
            store.reset()
        done = store.keys()
        first = _human_records(dataset, tasks, task_versions, folds, config.seed, done)
        store.add_chunk(first + [rec for rec in predictive if rec["key"] not in done])  # one part

        ctx = _context(config, session_config, policies, task_versions, dataset)
        size = KINEMATIC_CHUNK if all(reg.task(t).batched(config.backend) for t in tasks) else CHUNK
        learners = plan_learners(config)
        total = _sessions_to_run(ctx, plans, learners, tasks, config, done)
        if on_start:
            on_start(total)
        n_done = 0
        failures: dict[tuple[str, str], dict[str, Any]] = {}
        work = (
            (*job, learner)
            for learner in learners
            for job in session_jobs(plans, tasks, config.sessions, size, done,
                                    lambda p, t, i, lr=learner: _key_of(ctx, p, t, i, lr), config.folds)
        )
        n_workers = min(jobs, max(1, -(-total // size)))
        for records in _execute(work, ctx, config, n_workers):
            store.add_chunk(records)  # one part per job: one atomic write, not one per record
            _count_failures(failures, records)
            n_done += len(records)
            if on_done:
                on_done(len(records))
        path = store.consolidate(on_records)
        if on_finish:
            on_finish()
    return {
        "records": str(path),
        "sessions_run": n_done,
        "sessions_skipped": config.sessions * len({(p.name, p.decision) for p in plans}) * len(config.learners) * len(tasks) - n_done,
        "failures": sorted(failures.values(), key=lambda f: (f["teacher"], f["plugin"])),
        "notes": notes,
        "seconds": round(time.perf_counter() - started, 2),
        "folds": folds,
    }


def _context(config: RunConfig, session_config: Any, policies: list, task_versions: dict[str, int],
             dataset: Any) -> dict[str, Any]:
    """What every job of the run gets besides its plan, task and session indices."""
    return {
        "seed": config.seed,
        "backend": config.backend,
        "session_config": session_config,
        "setup": setup_digest(session_config),
        "content_policy": policies,
        "folds": config.folds,
        "task_versions": task_versions,
        "dataset": dataset.provenance(),
        "time_limit_s": config.decision_time_limit_s,
        "parent_pid": os.getpid(),
    }


def _human_records(dataset: Any, tasks: Sequence[str], task_versions: dict[str, int], folds: list, seed: int,
                   done: set[str]) -> list[dict]:
    """The ``human`` record of every task not yet in ``done``: the dataset's sessions of the task,
    each with the fold of its participant."""
    frame = dataset.frame
    out = []
    for task in tasks:
        key = f"human|{dataset.sha256}|{task}@{task_versions[task]}|seed{seed}"
        if key in done:
            continue
        rows = frame[frame["task"] == task]
        sessions = human_sessions(rows)
        fold_of = {p: k for k, held in enumerate(folds) for p in held}
        for sess in sessions:
            sess["fold"] = fold_of.get(sess["participant_id"])
        out.append({
            **provenance(), "kind": "human", "key": key,
            "run": {"seed": seed, "dataset": dataset.provenance()},
            "task": {"name": task, "version": task_versions[task]},
            "dataset": dataset.provenance(),
            "participants": sorted(map(str, rows["participant_id"].unique())),
            "folds": folds,
            "sessions": sessions,
        })
    return out


def _sessions_to_run(ctx: dict[str, Any], plans, learners, tasks, config: RunConfig, done: set[str]) -> int:
    """How many sessions the run still has to run (those of ``done`` below ``--sessions`` are finished)."""
    total = 0
    for learner in learners:
        for plan in plans:
            for task in tasks:
                for fold in _folds_of(plan, config.folds):
                    prefix = _key_of(ctx, plan, task, fold, learner)[:-len(f"{fold:04d}")]
                    finished = sum(1 for k in done if k.startswith(prefix) and _index_below(k, prefix, config.sessions))
                    total += len(range(fold, config.sessions, config.folds)) - finished
    return total


def _count_failures(failures: dict[tuple[str, str], dict[str, Any]], records: Sequence[dict]) -> None:
    """Count a job's ``error`` records per (teacher, plugin) for the run's summary."""
    for rec in records:
        if rec["kind"] == "error":
            err = rec["error"]
            f = failures.setdefault((rec["teacher"]["name"], err["plugin"]),
                                    {"teacher": rec["teacher"]["name"], "plugin": err["plugin"],
                                     "reason": err["reason"], "sessions": 0})
            f["sessions"] += 1


def _index_below(key: str, prefix: str, sessions: int) -> bool:
    try:
        return int(key[len(prefix):]) < sessions
    except ValueError:
        return False


def _folds_of(plan: TeacherPlan, folds: int) -> Sequence[int]:
    """The folds whose sessions ``plan`` runs: a learned plan its model's fold, a scripted one all."""
    return [plan.fold] if plan.family == "learned" else range(folds)


def session_jobs(plans, tasks, sessions: int, size: int, done: set[str], key, folds: int = 1) -> Iterator[tuple]:
    """``(plan, task, indices)`` chunks of the sessions still to run, generated lazily.

    Session ``i`` belongs to fold ``i % folds``; a chunk holds sessions of one fold. A run of a
    billion sessions starts at once and holds one chunk of indices at a time; without finished
    records nothing is looked up per session.
    """
    for plan in plans:
        for task in tasks:
            for fold in _folds_of(plan, folds):
                indices = range(fold, sessions, folds)
                if not done:
                    for k in range(0, len(indices), size):
                        yield plan, task, indices[k:k + size]
                    continue
                chunk: list[int] = []
                for i in indices:
                    if key(plan, task, i) not in done:
                        chunk.append(i)
                        if len(chunk) == size:
                            yield plan, task, chunk
                            chunk = []
                if chunk:
                    yield plan, task, chunk


def _execute(jobs, ctx, config: RunConfig, n_workers: int):
    """Yield each job's records as it finishes: in-process, joblib loky, or a Dask cluster.

    ``jobs`` is consumed lazily (a few chunks ahead of the workers), so the plan of a huge run
    is never held whole.
    """
    from joblib import Parallel, delayed

    if n_workers == 1 and config.executor == "loky":
        for plan, task, idx, learner in jobs:
            yield run_chunk(plan, task, idx, ctx, learner)
        return
    calls = (delayed(run_chunk)(plan, task, list(idx), ctx, learner) for plan, task, idx, learner in jobs)
    if config.executor == "dask":
        import joblib
        from dask.distributed import Client

        with Client(config.scheduler, timeout="10s") if config.scheduler else Client(processes=True, n_workers=n_workers, threads_per_worker=1) as _client:
            with joblib.parallel_config(backend="dask"):
                yield from Parallel(return_as="generator_unordered", pre_dispatch="2*n_jobs")(calls)
        return
    yield from Parallel(n_jobs=n_workers, backend="loky", return_as="generator_unordered", pre_dispatch="2*n_jobs")(calls)


def _bench_chunk(task: str, teacher: str, indices) -> int:
    """Scripted-teacher sessions on the pybullet backend (for `hirlbench bench`); returns moves."""
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import run_session

    env = _env(task, "pybullet")
    moves = 0
    for i in indices:
        tutor = get_registry().teacher(teacher).build()
        moves += run_session(env, tutor, seed=session_seed(0, task, i), record_rows=True).outcome["steps"]
    return moves
