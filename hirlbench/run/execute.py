"""`hirlbench run`: run a :class:`~hirlbench.run.plan` of sessions and write their records.

Session ``i`` of task ``t`` gets ``SeedSequence(root, spawn_key=(crc32(t), i))`` for every
teacher (common random numbers: teachers meet the same learner seeds), so records depend only
on the seed, never on the number of workers or on which other teachers run.

The pipeline of :func:`run_benchmark`: check the options (:mod:`~hirlbench.run.config`) and the
output folder, read the dataset, compute its features and folds once
(:func:`~hirlbench.run.plan.fit_data`), fit and compile the learned teachers
(:func:`~hirlbench.run.plan.plan_teachers`), build the :class:`~hirlbench.run.plan.RunContext`,
then lock the folder and run the jobs (chunks of sessions of one plan, task and fold) in this
process or in workers; the records go into the :class:`~hirlbench.run.records.RecordStore`.
Every teacher is compared with every participant of the task.

Safety (issue 12): every input is checked before the output folder is locked and written; a
plugin's failing teacher fails its own sessions with ``error`` records (see ``docs/benchmark.md``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field, replace
from typing import Any, Iterator, Protocol, Sequence

from hirlbench.errors import PluginError
from hirlbench.run.coverage import check_coverage
from hirlbench.run.resume import check_resume_params
from hirlbench.run.config import RunConfig, RunConfigError, check_config, check_scheduler, default_jobs, machine_cores
from hirlbench.run.keys import SessionKey, human_key, session_seed
from hirlbench.run.reference import RECORDED, ReferencePeople, parse_reference, reference_label, reference_people
from hirlbench.run.outdir import FolderLock, check_output_folder, claim
from hirlbench.run.plan import (
    LearnerPlan, RunContext, TeacherPlan, fit_data, plan_learners, plan_teachers, run_context,
)
from hirlbench.run.staging import Staging
from hirlbench.run.workers import keep_worker_caches
from hirlbench.run.records import RecordStore, human_sessions, provenance
from hirlbench.sim.guard import guarded_factory
from hirlbench.sim.session import DEFAULT_BATCH_SIZE

CHUNK = 5  # pybullet sessions per worker job: amortises sending the fitted model to a worker
KINEMATIC_CHUNK = DEFAULT_BATCH_SIZE  # kinematic sessions per job: one engine lock-step batch (1.4-1.7x the sessions/s of 250)

__all__ = [  # what other modules import from here (the rest is this module's own)
    "CHUNK", "KINEMATIC_CHUNK", "RunConfig", "RunConfigError", "RunResult", "TeacherPlan", "LearnerPlan",
    "machine_cores", "run_benchmark", "run_chunk", "session_jobs", "session_seed",
]


@dataclass
class RunResult:
    """What a run did: the records file, sessions run and skipped, plugin failures, notes, time, folds."""

    records: str
    sessions_run: int
    sessions_skipped: int
    failures: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    folds: list[list[str]] = field(default_factory=list)
    jobs: int = 1
    predictive: list[dict] = field(default_factory=list)  #: the folder's predictive records (Table I)
    leaderboard: dict[str, Any] | None = None  #: :func:`~hirlbench.report.leaderboard.build_leaderboard`'s result

    def as_dict(self) -> dict[str, Any]:
        """The run's summary as ``hirlbench run --json`` prints it."""
        return {"records": self.records, "sessions_run": self.sessions_run, "sessions_skipped": self.sessions_skipped,
                "failures": self.failures, "notes": self.notes, "seconds": self.seconds, "folds": self.folds,
                "jobs": self.jobs}

    def __getitem__(self, name: str) -> Any:  # a summary read like the dict it was before
        return self.as_dict()[name]


_ENV_CACHE: dict[tuple[str, str], Any] = {}


def _env(spec: Any, backend: str):
    """One environment per (task, backend) per worker process (building one costs ~0.2 s); ``spec``: the TaskSpec."""
    key = (spec.name, backend)
    env = _ENV_CACHE.get(key)
    if env is None:
        env = _ENV_CACHE[key] = spec.make(backend=backend)
    return env


def run_chunk(plan: TeacherPlan, task: str, indices: Sequence[int], ctx: RunContext,
              learner: LearnerPlan | None = None) -> list[dict]:
    """Run sessions ``indices`` of ``plan`` teaching ``learner`` on ``task`` in this process; their records.

    Where the task declares the backend batched (``TaskSpec.batch_backends``) the sessions
    advance together over one array env; elsewhere one after the other on this process's env.
    Either way through the one engine (:func:`hirlbench.sim.session.run_sessions`). A plugin's
    learner that is isolated (:func:`~hirlbench.sim.isolation.isolation_for`) has its sessions run
    in its child process (:class:`~hirlbench.sim.isolation.SessionRunner`): the whole chunk there
    when it is batched, else one request per session, so a failure costs what it costs in-process.
    """
    from hirlbench.plugin import manager
    from hirlbench.sim.isolation import SessionRunner, isolation_for
    from hirlbench.sim.session import SessionConfig

    watch_parent(ctx.parent_pid)
    keep_worker_caches()
    learner = learner or plan_learners(None)[0]
    backend = ctx.backend
    reg = manager.get_registry()
    spec = reg.task(task)
    env = _env(spec, backend)
    lspec = reg.learner(learner.name)
    limit = math.inf if ctx.time_limit_s is None else ctx.time_limit_s
    config: SessionConfig = replace(ctx.session_config, learner=lspec, learner_params=learner.params,
                                    plugin_time_limit_s=limit)
    seeds = [session_seed(ctx.seed, task, i) for i in indices]
    ids = [f"{plan.name}-{task}-{i:04d}" for i in indices]
    fold = indices[0] % ctx.folds if len(indices) else 0
    assert all(i % ctx.folds == fold for i in indices), "a chunk holds sessions of one fold"
    content = ctx.content[fold].get(task)  # None: the dataset does not cover the task (run.coverage)
    extra = {"content_policy": content}
    source = _teacher_source(plan, content, ctx)
    rows = ctx.steps_dir is not None
    done: list[Any] = []
    if plan.failure is not None:
        done = [PluginError(plan.plugin, plan.name, plan.failure)] * len(indices)
    elif learner.failure is not None:
        done = [PluginError(learner.plugin, learner.name, learner.failure, kind="learner")] * len(indices)
    elif isolation_for(lspec, ctx.isolation):
        runner = SessionRunner(lspec)
        jobs = [(seeds, ids)] if spec.batched(backend) else [([ss], [sid]) for ss, sid in zip(seeds, ids)]
        for job_seeds, job_ids in jobs:
            try:
                done += _unpacked(*runner.call("running its sessions", run_sessions_packed, spec, backend, source,
                                               job_seeds, job_ids, config, extra, rows))
            except PluginError as exc:  # the child died, was killed or could not be reached: its job fails
                done += [exc] * len(job_seeds)
    else:
        done = run_sessions_here(spec, backend, source, seeds, ids, config, extra, rows)
    records = _records(plan, task, indices, seeds, done, ctx, learner, env.geometry())
    if rows:
        from hirlbench.run.steps import write_job_steps

        write_job_steps(ctx.steps_dir, [r["key"] for r in records],
                        [res[0]["rows"] if isinstance(res, tuple) else None for res in done])
    return records


def run_sessions_here(spec: Any, backend: str, source: Any, seeds: Sequence, ids: Sequence[str], config: Any,
                      extra: dict[str, Any], rows: bool) -> list[Any]:
    """Run one job's sessions in this process (the run's, a worker, or a learner's child): per session
    ``(result, seconds)``, or the :class:`~hirlbench.errors.PluginError` that failed it (a lock-step
    batch fails as a whole). ``spec``: the TaskSpec; ``config`` names the learner by its spec."""
    from hirlbench.sim.session import run_sessions

    started = time.perf_counter()
    if spec.batched(backend):
        try:
            results = run_sessions(spec, source, seeds, config, session_ids=ids, extra=extra, record_rows=rows)
        except PluginError as exc:
            return [exc] * len(seeds)
        each = (time.perf_counter() - started) / max(len(seeds), 1)
        return [(r, each) for r in results]
    env = _env(spec, backend)
    done: list[Any] = []
    for ss, sid in zip(seeds, ids):
        t0 = time.perf_counter()
        try:
            (r,) = run_sessions(env, source, [ss], config, task_name=spec.name, session_ids=[sid], extra=extra,
                                record_rows=rows)
        except PluginError as exc:
            done.append(exc)
            continue
        done.append((r, time.perf_counter() - t0))
    return done


def run_sessions_packed(*args: Any) -> tuple[list[Any], Any, list[int | None]]:
    """:func:`run_sessions_here` in a learner's child: the sessions' rows as one table (one pickled
    frame is sent back far faster than a thousand small ones), the results without them, and each
    session's number of rows (None: no rows); :func:`_unpacked` undoes it."""
    import pandas as pd

    done = run_sessions_here(*args)
    frames = [d[0].get("rows") if isinstance(d, tuple) else None for d in done]
    present = [f for f in frames if f is not None]
    table = pd.concat(present, ignore_index=True) if present else None
    bare = [({**d[0], "rows": None}, d[1]) if isinstance(d, tuple) else d for d in done]
    return bare, table, [None if f is None else len(f) for f in frames]


def _unpacked(done: list[Any], table: Any, counts: list[int | None]) -> list[Any]:
    """The results of :func:`run_sessions_packed` with each session's rows back in place."""
    start = 0
    for d, n in zip(done, counts):
        if n is not None:
            if isinstance(d, tuple):
                d[0]["rows"] = table.iloc[start:start + n].reset_index(drop=True)
            start += n
    return done


def _records(plan: TeacherPlan, task: str, indices, seeds, done, ctx: RunContext, learner: LearnerPlan,
             geometry) -> list[dict]:
    session_config = ctx.session_config.as_dict(learner=learner.resolved)
    out = []
    for i, ss, res in zip(indices, seeds, done):
        base = {
            **provenance(),
            "key": str(ctx.key(plan, task, i, learner)),
            "fold": {"index": i % ctx.folds, "folds": ctx.folds},
            "run": {"seed": ctx.seed, "dataset": ctx.dataset},
            "teacher": plan.identity(),
            "learner": learner.identity(),
            "task": {"name": task, "version": ctx.task_versions[task], "geometry": geometry},
            "backend": ctx.backend,
            "session_config": session_config,
            "seeds": {"root": ctx.seed, "session_index": i, "spawn_key": list(ss.spawn_key)},
        }
        if isinstance(res, PluginError):
            out.append({**base, "kind": "error",
                        "error": {"plugin": res.plugin, res.kind: res.item, "reason": res.reason, "message": str(res)}})
            continue
        r, wall = res
        out.append({**base, "kind": "session", "wall_time_s": round(wall, 4), "metrics": r["outcome"],
                    "content_sources": dict(sorted(r["content_sources"].items())), "trace": r["trace"]})
    return out


def _teacher_source(plan: TeacherPlan, content: Any, ctx: RunContext) -> Any:
    """What the engine deploys: a learned plan's predictor paired with the fold's content
    (:class:`~hirlbench.fit.deploy.LearnedPlan`), or a factory of the plugin's guarded teachers."""
    if plan.family == "learned":
        from hirlbench.fit.deploy import LearnedPlan

        return LearnedPlan(plan.predictor, content, plan.decision)
    from hirlbench.plugin import manager
    from hirlbench.sim.isolation import isolation_for

    spec = manager.get_registry().teacher(plan.name)
    return guarded_factory(spec, dict(plan.params), ctx.time_limit_s, isolate=isolation_for(spec, ctx.isolation))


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


def check_resume_reference(store: RecordStore, info: dict) -> None:
    """Refuse ``--resume`` into a folder whose ``human`` records hold other people than ``--reference`` asks for."""
    for rec in store.iter_records():
        if rec.get("kind") == "human" and (rec.get("reference") or {"kind": RECORDED}) != info:
            raise RunConfigError(
                f"--resume: the records in {str(store.folder)!r} compare with {reference_label(rec.get('reference'))}, "
                f"not {reference_label(info)}; resume with the same --reference, or write to another --out")


class Progress(Protocol):
    """What :func:`run_benchmark` reports its progress to (the command line's progress bar)."""

    def start(self, total: int) -> None:
        """The sessions are about to run: ``total`` of them still to do."""

    def advance(self, n: int) -> None:
        """``n`` more sessions are finished."""


def run_benchmark(config: RunConfig, progress: Progress | None = None, *, leaderboard: bool = True) -> RunResult:
    """Run ``config``: records into ``config.out`` and, with ``leaderboard``, the leaderboard and
    figures beside them (bootstrapped with the run's seed); returns a :class:`RunResult`.

    Every input is checked first (options, output folder, scheduler, dataset, parameters, fits);
    only then is the folder locked and written. A run without ``--resume`` is written into a staging
    folder and swapped in only when it has finished (:mod:`hirlbench.run.staging`): a refused,
    interrupted or failing run leaves the previous records and leaderboard byte-identical. The records are read once at the end, as they
    are merged into ``records.jsonl`` (:meth:`RecordStore.consolidate`), and the leaderboard is
    built from what that pass gathered, under the folder's lock: it is part of the run's output.
    """
    from hirlbench.data.catalog import open_dataset
    from hirlbench.plugin import manager
    from hirlbench.run.likelihood import likelihood_records
    from hirlbench.run.steps import write_human_steps

    started = time.perf_counter()
    reg = manager.get_registry()
    check_config(config, reg)
    notes: list[str] = []
    jobs = _jobs(config, notes)  # $HIRLBENCH_JOBS checked before the folder is touched
    out = check_output_folder(config.out, force=config.force)
    if config.executor == "dask" and config.scheduler:
        check_scheduler(config.scheduler)
    tasks = list(config.tasks)
    task_versions = {t: reg.task(t).version for t in tasks}
    dataset = open_dataset(config.dataset)
    uncovered = check_coverage(dataset.name, dataset.frame, tasks, [reg.teacher(t) for t in config.teachers])
    covered = [t for t in tasks if t not in uncovered]  # tasks with human sessions (steps, likelihood)
    staging = Staging(out)
    store = RecordStore(staging.folder if config.resume and staging.pending() else out)
    if config.resume:  # an interrupted run without --resume is continued in its staging folder
        check_resume(store, config.seed, dataset.sha256)
    data = fit_data(dataset, config)
    if len(data.folds) < config.folds:  # a small study: one fold per participant, said in the notes
        notes.append(f"--folds {config.folds} reduced to {len(data.folds)}: the dataset has {len(data.folds)} participants")
        config = dataclasses.replace(config, folds=len(data.folds))
    people = reference_people(parse_reference(config.reference, config.folds), dataset, data.folds, covered,
                              config.seed, config.backend, reg, jobs=jobs)
    if config.resume:
        check_resume_reference(store, people.info)
    plans, predictive = plan_teachers(config, dataset, data, n_jobs=jobs, notes=notes)
    ctx = run_context(config, dataset, data, task_versions, n_jobs=jobs)
    learners = plan_learners(config)
    if config.resume:
        check_resume_params(str(store.folder), store.iter_records(), plans, learners)

    with FolderLock(out):  # from here on the folder is written; nothing above wrote anything
        claim(out)  # finishes a swap a kill interrupted
        if not config.resume:  # the previous records stay until this run has finished (run/staging.py)
            store = RecordStore(staging.start())
        elif not staging.pending():  # claim() finished a swap: the staged run is the folder's now
            store = RecordStore(out)
        if ctx.steps_dir is not None:  # the session rows go beside the records they belong to (staged too)
            ctx = dataclasses.replace(ctx, steps_dir=str(store.folder.resolve()))
        done = store.keys()
        first = _human_records(dataset, people, tasks, task_versions, config.seed, done)
        if config.steps:
            for rec in (r for r in first if r["task"]["name"] in covered):
                write_human_steps(store.folder, rec["key"], people.frame[people.frame["task"] == rec["task"]["name"]])
        gamma = learners[0].resolved.get("gamma") if learners else None  # the first learner's (the importance oracles read it)
        likely = likelihood_records(plans, dataset, data.folds, ctx.content, covered, task_versions, config.seed, done,
                                    notes, gamma=None if gamma is None else float(gamma))
        store.add_chunk(first + [rec for rec in predictive if rec["key"] not in done] + likely)  # one part
        size = KINEMATIC_CHUNK if all(reg.task(t).batched(config.backend) for t in tasks) else CHUNK
        total = _sessions_to_run(ctx, plans, learners, tasks, config.sessions, done)
        if progress is not None:
            progress.start(total)
        n_done = 0
        failures: dict[tuple[str, str], dict[str, Any]] = {}
        work = (
            (*job, learner)
            for learner in learners
            for job in session_jobs(plans, tasks, config.sessions, size, done,
                                    lambda p, t, i, lr=learner: str(ctx.key(p, t, i, lr)), config.folds)
        )
        n_workers = min(jobs, max(1, -(-total // size)))
        for records in _execute(work, ctx, config, n_workers):
            store.add_chunk(records)  # one part per job: one atomic write, not one per record
            _count_failures(failures, records)
            n_done += len(records)
            if progress is not None:
                progress.advance(len(records))
        from hirlbench.sim.isolation import shutdown

        shutdown()  # this process's plugin children: the sessions are done
        gathered, board = None, None
        if leaderboard:
            from hirlbench.report.leaderboard import build_leaderboard, gather_records

            read: list[Any] = []
            path = store.consolidate(lambda recs: read.append(gather_records(recs, steps=store.folder)))
            gathered = read[0]
            board = build_leaderboard(gathered, store.folder, seed=config.seed, n_jobs=jobs)  # beside its records
        else:
            path = store.consolidate()
        if store.folder == staging.folder:
            path, board = staging.commit(path, board)
    planned = config.sessions * len({(p.name, p.decision) for p in plans}) * len(learners) * len(tasks)
    return RunResult(
        records=str(path), sessions_run=n_done, sessions_skipped=planned - n_done,
        failures=sorted(failures.values(), key=lambda f: (f["teacher"], f["plugin"], f.get("learner", ""))), notes=notes,
        seconds=round(time.perf_counter() - started, 2), folds=data.folds, jobs=jobs,
        predictive=list(gathered.predictive) if gathered is not None else predictive, leaderboard=board,
    )


def _jobs(config: RunConfig, notes: list[str]) -> int:
    """The run's worker processes: ``--jobs`` (default every core, capped), at most the machine's cores."""
    cores = machine_cores()
    jobs = default_jobs() if config.jobs is None else config.jobs
    if jobs > cores:
        notes.append(f"--jobs {jobs} capped at {cores}, the cores of this machine")
        jobs = cores
    return jobs


def _human_records(dataset: Any, people: ReferencePeople, tasks: Sequence[str], task_versions: dict[str, int],
                   seed: int, done: set[str]) -> list[dict]:
    """The ``human`` record of every task not yet in ``done``: the reference people's sessions of the
    task (the dataset's, or fresh ones: :mod:`hirlbench.run.reference`), each with the fold of its
    participant, and which people they are (``reference``)."""
    frame, folds = people.frame, people.folds
    out = []
    for task in tasks:
        key = human_key(dataset.sha256, task, task_versions[task], seed) + people.reference.key_suffix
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
            "reference": people.info,
            "sessions": sessions,
        })
    return out


def _sessions_to_run(ctx: RunContext, plans, learners, tasks, sessions: int, done: set[str]) -> int:
    """How many sessions the run still has to run (those of ``done`` below ``--sessions`` are finished)."""
    total = 0
    for learner in learners:
        for plan in plans:
            for task in tasks:
                for fold in plan.folds_run(ctx.folds):
                    prefix = ctx.key(plan, task, fold, learner).prefix()
                    finished = 0
                    for k in done:
                        index = SessionKey.index_of(k, prefix)
                        finished += index is not None and index < sessions
                    total += len(range(fold, sessions, ctx.folds)) - finished
    return total


def _count_failures(failures: dict[tuple[str, str], dict[str, Any]], records: Sequence[dict]) -> None:
    """Count a job's ``error`` records per (teacher, plugin, failed learner) for the run's summary
    (a failure of a plugin's learner names it in ``learner``)."""
    for rec in records:
        if rec["kind"] == "error":
            err = rec["error"]
            learner = err.get("learner")
            f = failures.setdefault((rec["teacher"]["name"], err["plugin"], learner),
                                    {"teacher": rec["teacher"]["name"], "plugin": err["plugin"],
                                     "reason": err["reason"], "sessions": 0, **({"learner": learner} if learner else {})})
            f["sessions"] += 1


def session_jobs(plans, tasks, sessions: int, size: int, done: set[str], key, folds: int = 1) -> Iterator[tuple]:
    """``(plan, task, indices)`` chunks of the sessions still to run, generated lazily.

    Session ``i`` belongs to fold ``i % folds``; a chunk holds sessions of one fold. A run of a
    billion sessions starts at once and holds one chunk of indices at a time; without finished
    records nothing is looked up per session.
    """
    for plan in plans:
        for task in tasks:
            for fold in plan.folds_run(folds):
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


