"""`hirlbench bench`: measured speed ratios (never asserted in tests; machines here are noisy).

(a) loop overhead: teaching-loop moves/s (pybullet backend, `none` teacher) vs raw panda-gym
    ``PandaReach-v3`` steps/s; (b) one-decision latency, scikit-learn vs compiled, per learned
    teacher; (c) vectorised kinematic vs scalar pybullet session throughput, with the learned
    ``layered_rf`` and with the scripted ``oracle``; (d) sessions/s with N workers vs 1 (pybullet
    backend); (e) sessions per hour of ``layered_rf`` on the kinematic backend on all cores.

Each ratio comes with ``limits``: where its time goes, measured (a profile of the measured
work grouped by module, or the parts of a decision timed apart), so a short figure says what
to speed up next.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

DEFAULT_DECISION_TEACHERS = ("logistic", "flat_rf", "layered_rf", "xgboost", "layered_xgboost", "balanced_rf")


def _best_of(fn: Callable[[], Any], repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def raw_panda_steps_per_second(steps: int = 2000) -> float:
    """Raw panda-gym PandaReach-v3 steps/s (random actions, one process)."""
    import gymnasium as gym
    import panda_gym  # noqa: F401  registers the envs

    from hirlbench.ui import quiet_stdout

    with quiet_stdout():  # pybullet prints its connect options on stdout, which --json owns
        env = gym.make("PandaReach-v3")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, 3)).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset(seed=0)
    dt = time.perf_counter() - t
    env.close()
    return steps / dt


def _task(tag: str | None = None) -> str:
    """The task a measurement runs on when none is given: the first registered one (with ``tag``)."""
    from hirlbench.plugin.manager import get_registry

    return get_registry().task_with(tag)


def loop_moves_per_second(task: str | None = None, sessions: int = 3) -> float:
    """Teaching-loop moves/s on the pybullet backend with the `none` teacher (learner included)."""
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import run_session

    reg = get_registry()
    env = reg.task(task or _task()).make(backend="pybullet")
    moves = 0
    t = time.perf_counter()
    for s in range(sessions):
        moves += run_session(env, reg.teacher("none").build(), seed=s, record_rows=True).outcome["steps"]
    dt = time.perf_counter() - t
    env.close()
    return moves / dt


def decision_latency(teachers=DEFAULT_DECISION_TEACHERS, dataset=None, seed: int = 0, rows: int = 300,
                     rounds: int = 5) -> dict[str, dict]:
    """Single-row decision latency of each learned teacher: scikit-learn model vs compiled.

    ``rounds`` rounds each time scikit-learn on ``rows // 10`` rows (at least 20) and the
    compiled model on ``rows`` rows, one after the other; the latencies are the rounds' medians
    and ``speedup`` is the median of the rounds' ratios, with their range in ``speedup_range``.
    """
    import warnings

    from hirlbench.fit.compile import compile_model
    from hirlbench.data.catalog import open_dataset
    from hirlbench.data.features import compute_features
    from hirlbench.fit.evaluate import fit_teacher_model
    from hirlbench.plugin.manager import get_registry

    reg = get_registry()
    frame = open_dataset(dataset).frame
    X = compute_features(frame)
    sample = X[np.random.default_rng(seed).choice(len(X), size=rows, replace=False)]
    out = {}
    for name in teachers:
        spec = reg.teacher(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = fit_teacher_model(spec, frame, seed=seed)
        compiled = compile_model(model, X_check=X)
        one = [x.reshape(1, -1) for x in sample]
        n_sk = max(20, rows // 10)
        for x in one:  # warm: the first call loads the kernel
            compiled.decide_labels(x)
        # rounds of scikit-learn, the deployed argmax decision (what a session calls) and the
        # probabilities (`sample` mode) back to back: each round's ratios pair timings taken
        # within a second of each other, so the host's drift between minutes cancels
        timed = np.array([(
            _best_of(lambda: [model.predict_proba(x) for x in one[:n_sk]], 1) / n_sk,
            _best_of(lambda: [compiled.decide_labels(x) for x in one], 1) / len(one),
            _best_of(lambda: [compiled.predict_proba(x) for x in one], 1) / len(one),
        ) for _ in range(rounds)])
        t_sk, t_c, t_p = np.median(timed, axis=0)
        ratio = timed[:, 0] / timed[:, 1]
        row = {"sklearn_us": t_sk * 1e6, "compiled_us": t_c * 1e6, "speedup": float(np.median(ratio)),
               "speedup_range": [float(ratio.min()), float(ratio.max())], "rounds": rounds,
               "compiled_proba_us": t_p * 1e6, "speedup_proba": float(np.median(timed[:, 0] / timed[:, 2])),
               "backends": list(compiled.backends), "exact": compiled.exact}
        # the walk itself, apart from the Python around it (what limits the decision)
        stages = [s for s in (getattr(compiled, "stage1", None), getattr(compiled, "stage", None)) if s is not None]
        if stages:
            t_w = _best_of(lambda: [stages[0](x) for x in one]) / len(one)
            row["first_stage_us"] = t_w * 1e6
        out[name] = row
    return out


def _module_of(filename: str) -> str:
    """A readable owner for a profiled function: ``hirlbench/x.py``, a plugin file, or a library name."""
    parts = Path(filename).parts
    for anchor in ("hirlbench", "plugins"):
        if anchor in parts and "site-packages" not in parts:
            i = len(parts) - 1 - parts[::-1].index(anchor)
            return "/".join(parts[i:])
    if "site-packages" in parts:
        return parts[parts.index("site-packages") + 1].split(".")[0]
    return "python" if filename.startswith(("<", "~")) or not filename else Path(filename).name


def profile_shares(fn: Callable[[], Any], top: int = 4) -> list[dict[str, Any]]:
    """Run ``fn`` under cProfile: the ``top`` modules by own time, with their share of all own time.

    Compiled code (the numba forest kernel, ONNX Runtime, NumPy's C loops) counts towards the
    module that calls it.
    """
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    stats = pstats.Stats(prof).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)
    by: dict[str, float] = {}
    for (filename, _, fname), (_, _, tottime, _, callers) in stats.items():
        owner = _module_of(filename)
        if filename == "~" and callers:  # a builtin / C function: charge its callers
            caller = max(callers.items(), key=lambda kv: kv[1][2])[0]
            owner = _module_of(caller[0])
        by[owner] = by.get(owner, 0.0) + tottime
    total = sum(by.values()) or 1.0
    ranked = sorted(by.items(), key=lambda kv: -kv[1])[:top]
    return [{"module": m, "share": round(t / total, 3)} for m, t in ranked]


def _describe(shares: list[dict[str, Any]]) -> str:
    return ", ".join(f"{d['module']} {d['share']:.0%}" for d in shares)


def _bench_chunk(task: str, teacher: str, indices) -> int:
    """Scripted-teacher sessions on the pybullet backend, on the run's per-process env; returns moves."""
    from hirlbench.plugin.manager import get_registry
    from hirlbench.run.execute import _env
    from hirlbench.run.keys import session_seed
    from hirlbench.sim.session import run_session

    env = _env(get_registry().task(task), "pybullet")  # the run's per-process env cache takes the TaskSpec
    moves = 0
    for i in indices:
        tutor = get_registry().teacher(teacher).build()
        moves += run_session(env, tutor, seed=session_seed(0, task, i), record_rows=True).outcome["steps"]
    return moves


def _timed_chunk(task: str, teacher: str, indices) -> float:
    """Busy seconds of one :func:`_bench_chunk` call (in whichever process runs it)."""
    started = time.perf_counter()
    _bench_chunk(task, teacher, indices)
    return time.perf_counter() - started


def parallel_speedup(workers: int = 2, sessions: int = 60, teacher: str = "huang", task: str | None = None) -> dict[str, float]:
    """Sessions/s of the pybullet backend with ``workers`` loky processes vs one (default task: a
    ``multi_target`` one, whose sessions are the longest).

    Also where the missing speed-up goes: ``busy_share`` is the workers' summed busy time over
    ``workers`` x wall time (low: dispatch, pickling, idle workers); ``worker_slowdown`` is
    their summed busy time over the one-process time (above 1: the same sessions ran slower in
    the pool, i.e. the cores were not free).
    """
    from joblib import Parallel, delayed

    task = task or _task("multi_target")
    n_chunks = workers * 6  # several chunks per worker, so unequal sessions even out
    chunks = [list(range(i, sessions, n_chunks)) for i in range(n_chunks)]
    with Parallel(n_jobs=workers) as pool:
        # warm both sides alike: the pool's workers and this process each build their env first
        pool(delayed(_timed_chunk)(task, teacher, [0]) for _ in range(workers))
        _timed_chunk(task, teacher, [0])
        one = sum(_timed_chunk(task, teacher, c) for c in chunks)
        t = time.perf_counter()
        busy = sum(pool(delayed(_timed_chunk)(task, teacher, c) for c in chunks))
        many = time.perf_counter() - t
    return {"workers": workers, "sessions": sessions, "one_worker_s": one, "n_workers_s": many, "speedup": one / many,
            "busy_share": busy / (workers * many), "worker_slowdown": busy / one}


_PLAN_FILES: dict[str, Any] = {}


def _vector_chunk(plan_file: str, task: str, seeds: list, batch_size: int) -> tuple[int, float]:
    """Worker side of :func:`sessions_per_hour`: (sessions, busy seconds); the plan is loaded once per process."""
    import pickle

    from hirlbench.sim.session import run_sessions as run_sessions_vectorised

    if plan_file not in _PLAN_FILES:
        with open(plan_file, "rb") as fh:
            _PLAN_FILES[plan_file] = pickle.load(fh)
    started = time.perf_counter()
    res = run_sessions_vectorised(task, _PLAN_FILES[plan_file], seeds, batch_size=batch_size)
    return len(res), time.perf_counter() - started


def sessions_per_hour(
    teacher: str = "layered_rf", task: str | None = None, sessions: int = 8000,
    workers: int | None = None, batch_size: int | None = None,
) -> dict[str, Any]:
    """Steady-state sessions per hour of the vectorised kinematic loop on ``workers`` processes (default: all cores).

    The teacher is fitted and compiled once (not timed) and loaded once per worker; the pool is
    warmed with one chunk per worker before the timed ``sessions`` run in chunks of
    ``batch_size`` (default: ``hirlbench run``'s kinematic job size).
    ``busy_share`` is the workers' summed busy time over ``workers`` x wall time.
    """
    import pickle

    from joblib import Parallel, delayed

    from hirlbench.run.execute import KINEMATIC_CHUNK
    from hirlbench.run.keys import session_seed

    workers = workers or os.cpu_count() or 1
    batch_size = batch_size or KINEMATIC_CHUNK
    task = task or _task("obstacle")
    plan = learned_plan(teacher)
    with tempfile.TemporaryDirectory() as tmp:
        plan_file = os.path.join(tmp, "plan.pkl")
        with open(plan_file, "wb") as fh:
            pickle.dump(plan, fh, protocol=pickle.HIGHEST_PROTOCOL)
        seeds = [session_seed(0, task, i) for i in range(sessions)]
        chunks = [seeds[i : i + batch_size] for i in range(0, sessions, batch_size)]
        with Parallel(n_jobs=workers) as pool:
            pool(delayed(_vector_chunk)(plan_file, task, chunks[0][:50], batch_size) for _ in range(workers))
            started = time.perf_counter()
            done = pool(delayed(_vector_chunk)(plan_file, task, c, batch_size) for c in chunks)
            wall = time.perf_counter() - started
    busy = sum(b for _, b in done)
    n = sum(k for k, _ in done)
    return {"teacher": teacher, "task": task, "sessions": n, "workers": workers, "batch_size": batch_size,
            "seconds": wall, "sessions_per_hour": n / wall * 3600, "per_worker_sessions_per_s": n / busy,
            "busy_share": busy / (workers * wall)}


def host_info() -> dict[str, Any]:
    """The machine a bench ran on: CPU model, cores this process may use, load average at start
    (1, 5, 15 min), Python and platform; ratios from different hosts differ (docs/benchmark.md)."""
    import platform

    from hirlbench.run.config import machine_cores

    model = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {"cpu_model": model, "cores": machine_cores(), "cpu_count": os.cpu_count(), "load_at_start": load,
            "python": platform.python_version(), "platform": platform.platform()}


#: rounds of each figure of :func:`run_bench` (``quick``: 1); a ratio's numerator and denominator are
#: measured back to back within a round, the figure is the rounds' median and ``<figure>_range``
#: their range, so a host's drift between minutes shows instead of moving the figure unseen
BENCH_ROUNDS = 3


def in_rounds(measure: Callable[[int], dict[str, Any]], value: Callable[[dict[str, Any]], float],
              rounds: int) -> tuple[dict[str, Any], float, list[float]]:
    """``measure(i)`` for ``i`` in ``range(rounds)``: (round 0's result with every round's value under
    ``"rounds"``, the values' median, their [min, max])."""
    results = [measure(i) for i in range(rounds)]
    values = [float(value(r)) for r in results]
    first = {**results[0], "rounds": values}
    return first, float(np.median(values)), [min(values), max(values)]


def run_bench(quick: bool = False) -> dict[str, Any]:
    """All four measurements; ``quick`` uses fewer repetitions (one round of each figure)."""
    host = host_info()
    rounds = 1 if quick else BENCH_ROUNDS
    raw = raw_panda_steps_per_second(1000 if quick else 3000)
    loop = loop_moves_per_second(sessions=2 if quick else 4)
    latency = decision_latency(("layered_rf", "logistic") if quick else DEFAULT_DECISION_TEACHERS)

    from hirlbench.sim.session import run_sessions as run_sessions_vectorised

    n_kin = 200 if quick else 1000
    detour = _task("obstacle")

    def throughput(teacher: str) -> Callable[[int], dict[str, Any]]:
        # the one-session-at-a-time kinematic loop (informational, 100 sessions) in the first round only
        return lambda i: measure_throughput(detour, teacher, n_kin, backends=(
            ("vectorised", "kinematic", "pybullet") if i == 0 else ("vectorised", "pybullet")))

    for teacher in ("layered_rf", "oracle"):  # not timed: numba compiles (or loads) the lock-step kernels here
        measure_throughput(detour, teacher, 20, backends=("vectorised",))
    speedup = lambda r: r["speedup_vs_pybullet"]  # noqa: E731
    kin, kin_x, kin_range = in_rounds(throughput("layered_rf"), speedup, rounds)
    kin_s, kin_s_x, kin_s_range = in_rounds(throughput("oracle"), speedup, rounds)
    par, par_x, par_range = in_rounds(lambda i: parallel_speedup(workers=min(2, os.cpu_count() or 1), sessions=24 if quick else 60),
                                      lambda r: r["speedup"], rounds)
    sph, sph_x, sph_range = in_rounds(lambda i: sessions_per_hour(sessions=2000 if quick else 8000),
                                      lambda r: r["sessions_per_hour"], rounds)
    rf = {k: v for k, v in latency.items() if k.endswith("rf")} or latency
    worst = min(rf, key=lambda k: rf[k]["speedup"])

    # what limits each ratio, measured
    from hirlbench.sim.session import run_session

    def pybullet_loop():
        from hirlbench.plugin.manager import get_registry

        env = get_registry().task(_task()).make(backend="pybullet")
        run_session(env, get_registry().teacher("none").build(), seed=0, record_rows=True)
        env.close()

    from hirlbench.run.keys import session_seed

    seeds = [session_seed(0, detour, i) for i in range(250)]
    plan = learned_plan("layered_rf")
    w = latency[worst]
    walk = w.get("first_stage_us")
    limits = {
        "loop_overhead": "teaching loop per move (pybullet, none teacher): " + _describe(profile_shares(pybullet_loop)),
        "decision_speedup": (
            f"worst forest {worst}: {w['compiled_us']:.1f} us per decision"
            + (f", of which {walk:.1f} us is the first stage's probabilities alone (one kernel call: walk + its "
               f"Python wrapper) and {max(w['compiled_us'] - walk, 0.0):.1f} us the rest (a layered teacher's second stage; a "
               f"tuned teacher's calibration map and rule, in the same kernel call; the predictor's Python)" if walk else "")
            + f"; backends {'/'.join(w['backends'])}"
        ),
        "kinematic_speedup": "vectorised layered_rf loop: " + _describe(profile_shares(lambda: run_sessions_vectorised(detour, plan, seeds, batch_size=250))),
        "kinematic_speedup_scripted": "vectorised oracle loop: " + _describe(profile_shares(lambda: run_sessions_vectorised(detour, "oracle", seeds, batch_size=250))),
        "parallel_speedup": (
            f"rounds {', '.join(f'{v:.2f}' for v in par['rounds'])}; in the first, "
            f"{par['workers']} workers over {par['sessions']} pybullet sessions: {par['one_worker_s']:.2f} s -> "
            f"{par['n_workers_s']:.2f} s; workers busy {par['busy_share']:.0%} of the wall time (the rest: dispatch, "
            f"pickling, waiting for the last chunk), and the same sessions took {par['worker_slowdown']:.2f}x as long "
            f"inside the pool as in one process (above 1: the cores were not free)"
        ),
        "sessions_per_hour": (
            f"first round: {sph['workers']} workers x {sph['per_worker_sessions_per_s']:.0f} sessions/s each while busy, "
            f"workers busy {sph['busy_share']:.0%} of the wall time; one process alone ran "
            f"{kin['vectorised']['sessions_per_s']:.0f} sessions/s (kinematic_speedup's measure), so the pool's cores "
            f"gave {sph['per_worker_sessions_per_s'] / kin['vectorised']['sessions_per_s']:.0%} of that each; per worker "
            f"the vectorised loop itself (see kinematic_speedup)"
        ),
    }
    return {
        "loop_overhead": loop / raw,
        "decision_speedup": rf[worst]["speedup"],
        "kinematic_speedup": kin_x,
        "kinematic_speedup_scripted": kin_s_x,
        "parallel_speedup": par_x,
        "sessions_per_hour": sph_x,
        "decision_speedup_range": rf[worst]["speedup_range"],
        "kinematic_speedup_range": kin_range,
        "kinematic_speedup_scripted_range": kin_s_range,
        "parallel_speedup_range": par_range,
        "sessions_per_hour_range": sph_range,
        "rounds": rounds,
        "decision_us": {k: v["compiled_us"] for k, v in latency.items()},
        "host": host,
        "limits": limits,
        "absolute": {
            "raw_panda_steps_per_s": raw,
            "loop_moves_per_s": loop,
            "decision_latency": latency,
            "kernel_first_call": kernel_first_call(),
            "kinematic": kin,
            "kinematic_scripted": kin_s,
            "parallel": par,
            "sessions_per_hour": sph,
        },
    }


_FIRST_CALL = """
import time
import numpy as np
from sklearn.tree import DecisionTreeClassifier
t = time.perf_counter()
from hirlbench.fit.kernel import ForestKernel
imported = time.perf_counter() - t
X = np.random.default_rng(0).normal(size=(50, 6)); y = (X[:, 0] > 0).astype(int)
k = ForestKernel(DecisionTreeClassifier().fit(X, y))
t = time.perf_counter(); k(X[:1]); k(X); print(imported, time.perf_counter() - t)
"""


def kernel_first_call() -> dict[str, Any]:
    """Seconds of a fresh process's first forest-kernel calls: numba compiling (empty cache), then loading its cache."""
    import subprocess
    import sys

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "HIRLBENCH_KERNEL_CACHE": tmp}
        for name in ("compile_s", "cached_s"):
            res = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, capture_output=True, text=True, check=True)
            imported, first = map(float, res.stdout.split())
            out[name] = first
            out["import_s"] = imported
    return out


# --- session throughput: batched kinematic vs one session at a time ---------------------------

_LEARNED_CACHE: dict[tuple[str, str], tuple[Any, float]] = {}


def learned_plan(name: str = "layered_rf", decision: str = "argmax", dataset: str | None = None):
    """Registry teacher ``name`` fitted on a dataset's frame (default: the bundled one), compiled, with its content policy."""
    key = (name, str(dataset))
    if key not in _LEARNED_CACHE:
        from hirlbench.fit.compile import compile_model
        from hirlbench.data.catalog import open_dataset
        from hirlbench.data.features import compute_features
        from hirlbench.fit.deploy import ContentPolicy, LearnedPlan
        from hirlbench.fit.evaluate import fit_teacher_model
        from hirlbench.plugin.manager import get_registry

        started = time.perf_counter()
        frame = open_dataset(dataset).frame
        model = fit_teacher_model(get_registry().teacher(name), frame, seed=0)
        compiled = compile_model(model, X_check=compute_features(frame))
        policy = ContentPolicy.from_frame(frame)
        _LEARNED_CACHE[key] = (LearnedPlan(compiled, policy), time.perf_counter() - started)
    plan, _ = _LEARNED_CACHE[key]
    return type(plan)(plan.predictor, plan.policy, decision)


def _is_learned(teacher: Any) -> bool:
    if isinstance(teacher, str):
        from hirlbench.plugin.manager import get_registry

        return get_registry().teacher(teacher).family == "learned"
    return getattr(teacher, "predictor", None) is not None


def measure_throughput(
    task: str | None = None,
    teacher: Any = "none",
    n_sessions: int = 1000,
    *,
    backends: Sequence[str] = ("vectorised", "kinematic", "pybullet"),
    scalar_sessions: dict[str, int] | None = None,
    config: Any = None,
    seed: int = 0,
    batch_size: int | None = 1000,
) -> dict[str, Any]:
    """Sessions per second (one process) of ``teacher`` on ``task``: batched kinematic vs one session at a time.

    ``teacher``: a registry name (learned ones are fitted on the bundled dataset and compiled,
    see :func:`learned_plan`; fitting is not timed) or a :class:`LearnedPlan`. The vectorised
    run (``"vectorised"``: the task's batch env) runs ``n_sessions``; one session at a time on one
    env (``"kinematic"``, ``"pybullet"``) runs the first ``scalar_sessions[backend]`` of the same seeds (default: up to 100 and 20),
    env construction not timed. Seeds are ``hirlbench run``'s (``hirlbench.run.keys.session_seed``).
    Returns per backend sessions, seconds, sessions/s, steps/s and mean steps, plus the
    speed-ups of the vectorised loop.
    """
    from hirlbench.run.keys import session_seed
    from hirlbench.fit.deploy import DeployedTeacher
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import SessionConfig, run_session, run_sessions

    config = config or SessionConfig()
    task = task or _task()
    learned = _is_learned(teacher)
    name = teacher if isinstance(teacher, str) else type(teacher).__name__
    plan = (learned_plan(teacher) if isinstance(teacher, str) else teacher) if learned else None
    seeds = [session_seed(seed, task, i) for i in range(n_sessions)]
    limits = {"kinematic": min(n_sessions, 100), "pybullet": min(n_sessions, 20), **(scalar_sessions or {})}
    out: dict[str, Any] = {
        "task": task,
        "teacher": name,
        "n_sessions": n_sessions,
        "time_limit_s": config.time_limit_s,
        "batch_size": batch_size,
    }
    if learned and isinstance(teacher, str):
        out["fit_seconds"] = round(_LEARNED_CACHE[(teacher, "None")][1], 3)
    for backend in backends:
        if backend == "vectorised":
            started = time.perf_counter()
            res = run_sessions(task, plan if learned else teacher, seeds, config, batch_size=batch_size)
            secs = time.perf_counter() - started
            steps = sum(r["outcome"]["steps"] for r in res)
            k = len(res)
        else:
            k = limits[backend]
            env = get_registry().task(task).make(backend=backend)
            spec = None if learned else get_registry().teacher(teacher) if isinstance(teacher, str) else None
            steps = 0
            started = time.perf_counter()
            for ss in seeds[:k]:
                if learned:
                    t = DeployedTeacher(plan.predictor, plan.policy, plan.decision)
                elif spec is not None:
                    t = spec.build()
                else:
                    t = teacher()
                steps += run_session(env, t, ss, config, task_name=task, record_rows=False).outcome["steps"]
            secs = time.perf_counter() - started
            env.close()
        out[backend] = {
            "sessions": k,
            "seconds": round(secs, 4),
            "sessions_per_s": round(k / secs, 2) if secs > 0 else float("inf"),
            "steps_per_s": round(steps / secs, 1) if secs > 0 else float("inf"),
            "mean_steps": round(steps / k, 2) if k else None,
        }
    if "vectorised" in out:
        for backend in ("pybullet", "kinematic"):
            if backend in out:
                out[f"speedup_vs_{backend}"] = round(out["vectorised"]["sessions_per_s"] / out[backend]["sessions_per_s"], 1)
    return out


def measure_scaling(
    task: str | None = None,
    teacher: Any = "none",
    sizes: Sequence[int] = (250, 500, 1000),
    time_limits: Sequence[float] = (150.0, 300.0, 600.0),
    seed: int = 0,
    repeats: int = 3,
) -> dict[str, Any]:
    """Wall time (best of ``repeats``) of the vectorised loop against sessions and session time limit.

    Runs ``sizes`` sessions at the task's own time limit, and ``max(sizes)`` sessions at each of
    ``time_limits``; reports seconds, session-steps and microseconds per session-step.
    """
    from hirlbench.run.keys import session_seed
    from hirlbench.sim.session import SessionConfig, run_sessions

    task = task or _task()
    plan = learned_plan(teacher) if _is_learned(teacher) and isinstance(teacher, str) else teacher
    runs = [(n, None) for n in sizes] + [(max(sizes), float(t)) for t in time_limits]
    rows = []
    for n, limit in dict.fromkeys(runs):
        seeds = [session_seed(seed, task, i) for i in range(n)]
        config = SessionConfig(time_limit_s=limit)
        best = float("inf")
        for _ in range(max(repeats, 1)):
            started = time.perf_counter()
            res = run_sessions(task, plan, seeds, config)
            best = min(best, time.perf_counter() - started)
        steps = sum(r["outcome"]["steps"] for r in res)
        rows.append({
            "sessions": n, "time_limit_s": limit, "seconds": round(best, 4), "session_steps": steps,
            "us_per_session_step": round(best / steps * 1e6, 3) if steps else None,
        })
    name = teacher if isinstance(teacher, str) else type(teacher).__name__
    return {"task": task, "teacher": name, "repeats": repeats, "runs": rows}
