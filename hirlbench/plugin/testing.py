"""Checks a plugin author calls from their own tests, in the manner of scikit-learn's common checks.

Each ``check_*`` runs one registered (or not yet registered) item through the contract it must
keep and raises :class:`ContractError` (an ``AssertionError``) with one sentence naming the item
and the problem; it returns nothing when the item keeps the contract::

    from hirlbench.plugin.testing import check_teacher
    from my_plugin import MY_TEACHER_SPEC

    def test_my_teacher_keeps_the_contract():
        check_teacher(MY_TEACHER_SPEC)

:func:`parametrize_with_checks` gives a ``pytest.mark.parametrize`` over every registered item of
a kind, which is how hirlbench's own suite checks its built-ins.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from hirlbench.plugin import manager
from hirlbench.plugin.registry import (
    ContractError,
    DatasetSpec,
    LearnerSpec,
    MetricSpec,
    TaskSpec,
    TeacherSpec,
    UnknownNameError,
    resolve,
)
from hirlbench.sim.teaching import N_ACTIONS

__all__ = [
    "CHECKS", "ContractError", "check_dataset", "check_learner", "check_metric", "check_task",
    "check_teacher", "parametrize_with_checks",
]

_SPEC_OF_KIND = {"teachers": TeacherSpec, "learners": LearnerSpec, "tasks": TaskSpec, "metrics": MetricSpec,
                 "datasets": DatasetSpec}


def _fail(what: str, problem: str) -> None:
    raise ContractError(f"{what}: {problem}")


def _spec(kind: str, spec: Any) -> Any:
    """``spec`` itself, or the registered spec of ``kind`` when given its name; else ContractError."""
    singular = kind[:-1]
    if isinstance(spec, str):
        try:
            return _registry().get(kind, spec)
        except UnknownNameError as exc:
            raise ContractError(str(exc)) from None
    expected = _SPEC_OF_KIND[kind]
    if not isinstance(spec, expected):
        name = getattr(spec, "name", spec)
        _fail(f"{singular} {name!r}", f"expected a {expected.__name__} (or a registered name), got {type(spec).__name__}")
    return spec


def _registry():
    return manager.get_registry()


# -- teachers ----------------------------------------------------------------------------------


class _Checked:
    """Wraps a scripted teacher and checks every answer of ``decide`` against the contract."""

    def __init__(self, teacher: Any, name: str):
        self.teacher, self.name, self.calls = teacher, name, 0

    def reset(self, ctx: Any) -> None:
        self.teacher.reset(ctx)

    def decide(self, ctx: Any) -> Any:
        from hirlbench.sim.teaching import Demonstration, Feedback

        answer = self.teacher.decide(ctx)
        self.calls += 1
        if answer is None:
            return None
        if isinstance(answer, Feedback):
            if answer.value not in (1, -1):
                _fail(f"teacher {self.name!r}", f"decide returned Feedback({answer.value!r}); the value must be +1 or -1")
            return answer
        if isinstance(answer, Demonstration):
            acts = answer.actions
            if not acts or any(not isinstance(a, int) or not 0 <= a < N_ACTIONS for a in acts):
                _fail(f"teacher {self.name!r}", f"decide returned Demonstration({list(acts)!r}); actions must be 0..5")
            return answer
        _fail(
            f"teacher {self.name!r}",
            f"decide returned {answer!r} (a {type(answer).__name__}); expected None, Feedback or Demonstration",
        )


def check_teacher(spec: TeacherSpec | str, task: str | None = None, seed: int = 0, time_limit_s: float = 120.0) -> None:
    """Check a teacher (a spec or a registered name): its spec, and for a scripted teacher two short sessions on ``task``.

    Scripted: ``factory(**params)`` builds a teacher with ``reset`` and ``decide``; every answer
    is None, ``Feedback(+1|-1)`` or ``Demonstration(actions in 0..5)``; the same seed gives the
    same rows. Learned: ``factory(**params)`` is an unfitted classifier that fits the six
    features, predicts labels in {0, 1, 2} and three probabilities per row summing to 1.
    """
    spec = _spec("teachers", spec)
    what = f"teacher {spec.name!r}"
    if not spec.description:
        _fail(what, "has no description")
    if spec.family == "learned":
        _check_learned(spec)
        return
    reg = manager.get_registry()
    task = task or reg.default_tasks()[0]
    if task not in reg.names("tasks"):
        _fail(what, f"cannot be checked on task {task!r}: no such task is registered ({', '.join(reg.names('tasks'))})")
    try:
        built = spec.build()
    except Exception as exc:  # noqa: BLE001 - the point is to report it
        _fail(what, f"factory(**params) raised {type(exc).__name__}: {exc}")
    for method in ("reset", "decide"):
        if not callable(getattr(built, method, None)):
            _fail(what, f"the built teacher has no {method}() method")
    rows = [_teacher_session(spec, task, seed, time_limit_s) for _ in range(2)]
    if not rows[0].equals(rows[1]):
        _fail(what, f"two sessions with seed {seed} on {task!r} differ: draw randomness from session_context.rng")
    stated = [m for m in ("decision_distribution", "valence_distribution") if callable(getattr(built, m, None))]
    if stated:
        _check_distribution(built, what, task, stated)


def _check_distribution(teacher: Any, what: str, task: str, methods: Sequence[str]) -> None:
    """The optional ``decision_distribution(rows, recorded)`` / ``valence_distribution(rows, recorded)``
    on a recorded session of the default dataset: an (n, 3) array of probabilities in [0, 1] whose
    rows sum to 1 / an (n,) array of probabilities in [0, 1]. A ``ValueError`` (not defined on
    these rows) is allowed."""
    import numpy as np

    from hirlbench.data.judge import expert_outcomes, optimal_moves
    from hirlbench.fit.deploy import content_policies
    from hirlbench.sim.teaching import RecordedSession

    frame = _registry_default_frame()
    rows = frame[frame["task"] == task]
    if rows.empty:
        return
    reg = manager.get_registry()
    first = rows[rows["session_id"] == rows["session_id"].iloc[0]].sort_values(["episode", "step"])
    from hirlbench.sim.session import SessionConfig

    gamma = SessionConfig(learner=reg.learner(reg.default_learner())).resolved_learner_params().get("gamma")
    recorded = RecordedSession(task, optimal_moves(reg, [task]).get(task), int(first["demo_budget"].iloc[0]),
                               int(first["feedback_budget"].iloc[0]), extra={"content_policy": content_policies(frame)[task]},
                               expert=expert_outcomes(reg, [task]).get(task), gamma=None if gamma is None else float(gamma))
    for method in methods:
        try:
            proba = np.asarray(getattr(teacher, method)(first, recorded), dtype=float)
        except ValueError:
            continue  # "not defined on these rows": the run notes it and shows —
        except Exception as exc:  # noqa: BLE001 - the point is to report it
            _fail(what, f"{method} raised {type(exc).__name__}: {exc}")
        want = (len(first), 3) if method == "decision_distribution" else (len(first),)
        if proba.shape != want:
            _fail(what, f"{method} returned shape {proba.shape} for {len(first)} rows; expected {want}")
        if not np.all(np.isfinite(proba)) or proba.min() < 0 or proba.max() > 1:
            _fail(what, f"{method} returned values outside [0, 1] (or NaN)")
        if method == "decision_distribution" and not np.allclose(proba.sum(axis=1), 1.0, atol=1e-6):
            _fail(what, "decision_distribution's rows do not sum to 1")


def _teacher_session(spec: TeacherSpec, task: str, seed: int, time_limit_s: float):
    from hirlbench.fit.deploy import content_policies
    from hirlbench.sim.session import SessionConfig, run_session

    reg = manager.get_registry()
    task_spec = reg.task(task)
    env = task_spec.make(backend=task_spec.fastest_backend)
    extra = {}
    try:
        extra["content_policy"] = content_policies(_registry_default_frame())[task]
    except Exception:  # noqa: BLE001 - teachers that need no data run without it
        pass
    checked = _Checked(spec.build(), spec.name)
    try:
        result = run_session(env, checked, seed=seed, config=SessionConfig(time_limit_s=time_limit_s), task_name=task,
                             extra=extra)
    except ContractError:
        raise
    except Exception as exc:  # noqa: BLE001
        _fail(f"teacher {spec.name!r}", f"a session on {task!r} raised {type(exc).__name__}: {exc}")
    finally:
        env.close()
    if checked.calls == 0:
        _fail(f"teacher {spec.name!r}", "decide was never called")
    return result.rows


def _registry_default_frame():
    from hirlbench.data.catalog import open_dataset

    return open_dataset().frame


def _check_learned(spec: TeacherSpec) -> None:
    what = f"teacher {spec.name!r}"
    rng = np.random.default_rng(0)
    X = rng.normal(size=(240, 6))
    y = np.where(X[:, 0] > 0.8, 1, np.where(X[:, 1] > 0.8, 2, 0))
    groups = np.repeat([f"p{i}" for i in range(8)], len(X) // 8)  # 8 participants, for a fit that takes groups
    try:
        from hirlbench.fit.evaluate import fit_with_groups

        model = resolve(spec.factory)(**dict(spec.params))
        fit_with_groups(model, X, y, groups)
        proba = np.asarray(model.predict_proba(X), dtype=float)
        pred = np.asarray(model.predict(X))
    except Exception as exc:  # noqa: BLE001
        _fail(what, f"fit/predict on six features raised {type(exc).__name__}: {exc}")
    if proba.shape != (len(X), 3):
        _fail(what, f"predict_proba gave shape {proba.shape}, expected ({len(X)}, 3)")
    if not np.allclose(proba.sum(axis=1), 1.0) or (proba < 0).any():
        _fail(what, "predict_proba rows must be probabilities summing to 1")
    if not set(np.unique(pred)) <= {0, 1, 2}:
        _fail(what, f"predict gave labels {sorted(set(np.unique(pred)))}, expected a subset of 0, 1, 2")


# -- tasks -------------------------------------------------------------------------------------

TASK_ATTRIBUTES = ("seconds_per_step", "session_time_limit", "max_episode_steps")
TASK_METHODS = ("distance_to_goal", "expert_action", "optimal_actions", "optimal_path_length",
                "shortest_path_length", "expert_path", "geometry")


def check_task(spec: TaskSpec | str, seed: int = 0) -> None:
    """Check a task (a spec or a registered name) on every backend it declares: the task API,
    ``action_space == Discrete(6)``, determinism, and that the expert's moves reach the goal in
    ``optimal_path_length()`` steps with reward -1 per move; ``action_outcomes()`` (when the
    task has it) must agree with ``shortest_path_length()`` and ``optimal_actions()``."""
    import gymnasium

    spec = _spec("tasks", spec)
    what = f"task {spec.name!r}"
    for backend in spec.backends:
        try:
            env = spec.make(backend=backend)
        except Exception as exc:  # noqa: BLE001 - the point is to report it
            _fail(f"{what} ({backend})", f"factory(backend={backend!r}) raised {type(exc).__name__}: {exc}")
        try:
            where = f"{what} ({backend})"
            space = getattr(env, "action_space", None)
            if space != gymnasium.spaces.Discrete(N_ACTIONS):
                _fail(where, f"action_space must be Discrete({N_ACTIONS}) (the six moves), got {space!r}")
            for name in TASK_ATTRIBUTES:
                value = getattr(env, name, None)
                if not isinstance(value, (int, float)) or value <= 0:
                    _fail(where, f"{name} must be a positive number, got {value!r}")
            for name in TASK_METHODS:
                if not callable(getattr(env, name, None)):
                    _fail(where, f"has no {name}() method")
            first = env.reset(seed=seed)
            again = env.reset(seed=seed)
            if not np.array_equal(np.asarray(first[0]), np.asarray(again[0])):
                _fail(where, f"reset(seed={seed}) twice gave different observations")
            if not isinstance(env.state_key, str):
                _fail(where, f"state_key must be a str, got {type(env.state_key).__name__}")
            steps = int(env.optimal_path_length())
            terminated, n = False, 0
            for n in range(1, steps + 1):
                d = float(env.distance_to_goal())
                if not math.isfinite(d) or d < 0:
                    _fail(where, f"distance_to_goal() must be a finite distance >= 0, got {d!r}")
                a = env.expert_action()
                if a not in env.optimal_actions() or not 0 <= int(a) < N_ACTIONS:
                    _fail(where, f"expert_action() {a!r} is not among optimal_actions() {env.optimal_actions()}")
                _check_outcomes(env, where)
                _, reward, terminated, truncated, info = env.step(int(a))
                if reward != -1:
                    blocked = isinstance(info, dict) and info.get("physically_blocked")
                    _fail(where, f"an expert move (action {int(a)}, step {n}) gave reward {reward!r}; "
                                 "the contract is -1 per move" + (
                                     "; the backend blocked it physically (the arm touched something or missed "
                                     "the cell): `hirlbench tasks check` names the cells it cannot reach" if blocked else ""))
                if terminated:
                    break
            if not terminated or n != steps:
                _fail(where, f"the expert's moves did not reach the goal in optimal_path_length() = {steps} steps")
        finally:
            env.close()


def _check_outcomes(env: Any, where: str) -> None:
    """``action_outcomes()`` (optional): six rewards and six moves-left that match the shortest paths."""
    outcomes = getattr(env, "action_outcomes", None)
    if outcomes is None:
        return
    rewards, lengths = outcomes()
    if len(rewards) != N_ACTIONS or len(lengths) != N_ACTIONS:
        _fail(where, f"action_outcomes() must give {N_ACTIONS} rewards and {N_ACTIONS} moves-left, "
                     f"got {len(rewards)} and {len(lengths)}")
    here = int(env.shortest_path_length())
    closer = sorted(a for a in range(N_ACTIONS) if int(lengths[a]) == here - 1)
    if closer != sorted(int(a) for a in env.optimal_actions()):
        _fail(where, f"action_outcomes() says moves {closer} lead one move closer from {env.state_key!r}, "
                     f"optimal_actions() says {sorted(env.optimal_actions())}")


# -- metrics and datasets ----------------------------------------------------------------------

def _sample_sessions(k: int) -> list[dict]:
    out = []
    for i in range(k):
        done = i % 3 != 2
        out.append({
            "metrics": {"outcome": "Done" if done else "Time", "success": done, "attempts": 2 + i % 3 if done else None,
                        "time_to_completion": 100.0 + 10 * i if done else None, "total_reward": -80.0 - i,
                        "demo_steps": 4 * (i % 4), "demonstrations": i % 4, "feedback": 3 + i % 5,
                        "feedback_positive": 2 + i % 3, "steps": 200 + i, "greedy_success": 1.0 if done else 0.0,
                        "greedy_path_ratio": 1.1 if done else None},
            "trace": {"demonstrations": i % 4, "feedback": 3 + i % 5,
                      "demo_progress": [round(0.2 * j + 0.05 * (i % 3), 4) for j in range(i % 4)],
                      "feedback_progress": [round(0.15 * j + 0.01 * i, 4) for j in range(3 + i % 5)],
                      "feedback_gaps": [1.0 + (i + j) % 4 for j in range(2 + i % 5)]},
        })
    return out


def _with_steps(sessions: list[dict]) -> list[dict]:
    """The sample sessions with a few step rows each in the dataset row form (``steps``)."""
    out = []
    for i, sess in enumerate(sessions):
        rows = []
        for t in range(12):
            label = "feedback" if (t + i) % 3 == 0 else "demonstration" if (t + i) % 5 == 0 else "none"
            rows.append({"participant_id": f"p{i}", "session_id": f"s{i}", "task": "sample_task", "episode": 0, "step": t + 1,
                         "t_episode": float(t + 1), "t_session": float(t + 1), "state_key": f"{t % 4},0,0",
                         "action": t % 6, "reward": -1.0, "cum_reward": -float(t + 1), "distance_to_goal": 0.1,
                         "label": label, "feedback_value": (1 if t % 2 else -1) if label == "feedback" else None,
                         "demo_id": f"d{t}" if label == "demonstration" else None, "cum_demo_steps": 0,
                         "cum_feedback": 0, "demo_budget": 50, "feedback_budget": 75, "episode_success": False})
        out.append({**sess, "steps": rows})
    return out


def check_learner(spec: LearnerSpec | str, seed: int = 0) -> None:
    """A learner (a spec or a registered name): builds from ``factory(rng=..., **params)``, meets the scalar contract, and teaches on a batched task."""
    import json

    import numpy as np

    spec = _spec("learners", spec)
    from hirlbench.plugin.contracts import Learner
    from hirlbench.sim.learner import params_dict
    from hirlbench.sim.session import SessionConfig, run_sessions

    learner = spec.build(rng=np.random.default_rng(seed))
    if not isinstance(learner, Learner):
        missing = [m for m in ("act", "action_probabilities", "greedy_action", "observe", "receive_feedback", "rng", "params")
                   if not hasattr(learner, m)]
        raise ContractError(f"learner {spec.name!r} lacks {', '.join(missing)}")
    p = np.asarray(learner.action_probabilities("s"), dtype=float)
    if p.shape != (6,) or p.min() < 0 or not np.isclose(p.sum(), 1.0):
        raise ContractError(f"learner {spec.name!r}: action_probabilities must be 6 probabilities summing to 1, got {p}")
    for name, a in (("act", learner.act("s")), ("greedy_action", learner.greedy_action("s"))):
        if int(a) != a or not 0 <= a < 6:
            raise ContractError(f"learner {spec.name!r}: {name} must return an action 0-5, got {a!r}")
    try:
        json.dumps(params_dict(learner.params))
    except TypeError as exc:
        raise ContractError(f"learner {spec.name!r}: params are not JSON-able ({exc})") from None
    res = run_sessions(manager.get_registry().default_tasks()[0], [_ProbeTeacher(), _ProbeTeacher()], [seed, seed + 1],
                       SessionConfig(learner=spec, time_limit_s=30))
    if any(r["outcome"]["steps"] <= 0 for r in res):
        raise ContractError(f"learner {spec.name!r}: a session did not run")


class _ProbeTeacher:
    """Exercises a learner's whole contract: a short expert demonstration every 10th step,
    feedback on whether the learner's move is on a shortest path every 3rd."""

    def reset(self, session_context: Any) -> None:
        self.steps = 0

    def decide(self, step_context: Any) -> Any:
        from hirlbench.sim.teaching import Demonstration, Feedback

        self.steps += 1
        moves = step_context.env.expert_path(2) if self.steps % 10 == 0 and step_context.demo_budget_left > 1 else []
        if moves:
            return Demonstration(moves)
        if self.steps % 3 == 0 and step_context.feedback_budget_left > 0:
            return Feedback(1 if step_context.learner_action in step_context.env.optimal_actions() else -1)
        return None


def check_metric(spec: MetricSpec | str) -> None:
    """Check a metric: kind and direction declared, and its function returns a float on sample input
    (downstream: ``fn(metrics)``, or ``fn(session)`` with ``inputs="session"``, on sessions with step
    rows and on one without (``steps`` None); realism: ``fn(sim_sessions, human_sessions)``, equal sides
    giving no worse a value than different ones; predictive: ``fn(y_true, y_pred)``)."""
    spec = _spec("metrics", spec)
    what = f"metric {spec.name!r}"
    if spec.kind not in ("downstream", "realism", "predictive"):
        _fail(what, f"kind must be downstream, realism or predictive, got {spec.kind!r}")
    if not isinstance(spec.higher_is_better, bool):
        _fail(what, "higher_is_better must be True or False")
    fn = resolve(spec.fn)
    sessions = _sample_sessions(12)
    try:
        if spec.kind == "downstream" and getattr(spec, "inputs", "metrics") == "session":
            from hirlbench.report.steps import session_view

            with_steps = [session_view(s) for s in _with_steps(sessions)]
            values = [fn(v) for v in with_steps] + [fn(session_view(sessions[0]))]  # and one without steps
        elif spec.kind == "downstream":
            values = [fn(s["metrics"]) for s in sessions]
        elif spec.kind == "realism":
            same = fn(sessions, sessions)
            other = fn(sessions, _sample_sessions(7))
            values = [same, other]
        else:
            values = [fn([0, 0, 1, 2, 2, 0], [0, 1, 1, 2, 0, 0])]
    except Exception as exc:  # noqa: BLE001
        _fail(what, f"calling it on sample input raised {type(exc).__name__}: {exc}")
    for v in values:
        if not isinstance(v, (float, int, np.floating, np.integer)):
            _fail(what, f"returned {v!r} (a {type(v).__name__}); expected a float (NaN where undefined)")
    if spec.kind == "realism":
        same, other = (float(v) for v in values)
        if not (math.isnan(same) or math.isnan(other)):
            better = same >= other if spec.higher_is_better else same <= other
            if not better:
                _fail(what, f"scores identical sides ({same:.3g}) worse than different ones ({other:.3g})")


def check_dataset(spec: DatasetSpec | str) -> None:
    """Check a dataset (a spec or a registered name): its file exists and passes schema v1 validation."""
    from pathlib import Path

    spec = _spec("datasets", spec)
    from hirlbench.data.errors import DatasetError
    from hirlbench.data.validate import load_dataset

    what = f"dataset {spec.name!r}"
    if not Path(spec.path).exists():
        _fail(what, f"its file {spec.path!r} does not exist")
    try:
        load_dataset(spec.path, known_tasks=manager.get_registry().names("tasks"))
    except DatasetError as exc:
        _fail(what, str(exc))


CHECKS: dict[str, Callable[[Any], None]] = {
    "teachers": check_teacher,
    "tasks": check_task,
    "learners": check_learner,
    "metrics": check_metric,
    "datasets": check_dataset,
}


def parametrize_with_checks(kind: str, items: Iterable[Any] | None = None):
    """``pytest.mark.parametrize("spec, check", ...)`` over every registered item of ``kind``.

    Use as ``@parametrize_with_checks("teachers")`` on ``def test_x(spec, check): check(spec)``.
    """
    import pytest

    specs = list(items) if items is not None else manager.get_registry().items(kind)
    return pytest.mark.parametrize("spec, check", [(s, CHECKS[kind]) for s in specs], ids=[s.name for s in specs])
