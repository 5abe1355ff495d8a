"""A run's plan, built once from its :class:`~hirlbench.run.config.RunConfig`: the teachers and
learners as deployed (:class:`TeacherPlan`, :class:`LearnerPlan`) and the :class:`RunContext`
every job gets.

Cross-fitting: the participants are dealt into ``folds`` folds
(:func:`hirlbench.fit.evaluate.participant_folds`); session ``i`` belongs to fold ``i % folds``.
A learned teacher's fold-``k`` model is fitted on the other folds' participants and deployed only
in fold-``k`` sessions, paired (:class:`~hirlbench.fit.deploy.LearnedPlan`) with the content
policy of those participants' sessions of the task; scripted teachers that use data
(``human_rate``) get the same per-fold policy.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hirlbench.errors import HirlbenchError
from hirlbench.plugin.params import blame_params, check_params
from hirlbench.run.config import RunConfig
from hirlbench.run.keys import SessionKey, predictive_key, setup_digest, teacher_tag
from hirlbench.run.records import provenance
from hirlbench.sim.guard import GuardedPredictor


@dataclass
class TeacherPlan:
    """One teacher as the run deploys it (one per teacher, decision mode and, if learned, fold)."""

    name: str
    version: int
    family: str
    plugin: str
    params: dict[str, Any]  #: the teacher's declared params with the run's overrides (recorded, digested in keys)
    decision: str  #: "argmax" / "sample" for learned teachers, "scripted" otherwise
    predictor: Any = None  #: learned only: features (1, 6) -> probabilities (3,), fold ``fold``'s model
    fold: int = 0  #: the fold whose model and content this plan deploys (records carry it)
    failure: str | None = None  #: why the plugin's teacher cannot run (its sessions get error records)

    def identity(self) -> dict[str, Any]:
        """The teacher's part of a session record."""
        return {
            "name": self.name,
            "version": self.version,
            "family": self.family,
            "plugin": self.plugin,
            "params": self.params,
            "decision": self.decision,
        }

    def tag(self) -> str:
        """The teacher's part of a session key: name, version and params digest."""
        return teacher_tag(self.name, self.version, self.params)

    def folds_run(self, folds: int) -> Sequence[int]:
        """The folds whose sessions this plan runs: a learned plan its model's fold, a scripted one all."""
        return [self.fold] if self.family == "learned" else range(folds)


@dataclass
class LearnerPlan:
    """One learner as the run deploys it."""

    name: str
    version: int
    family: str
    plugin: str
    params: dict[str, Any]  #: the overrides passed to the factory
    resolved: dict[str, Any]  #: the params the built learner reports (recorded); its declared ones if it failed
    failure: str | None = None  #: why the plugin's learner cannot be built (its sessions get error records)

    def identity(self) -> dict[str, Any]:
        """The learner's part of a session record."""
        return {"name": self.name, "version": self.version, "family": self.family, "plugin": self.plugin,
                "params": self.resolved}

    def tag(self) -> str:
        """The learner's part of a session key: name, version and params digest."""
        return teacher_tag(self.name, self.version, self.resolved)


@dataclass(frozen=True)
class RunContext:
    """What every job of a run gets besides its plan, task and session indices (sent to workers)."""

    seed: int
    backend: str
    session_config: Any  #: :class:`hirlbench.sim.session.SessionConfig`: the budgets (the learner is set per job)
    setup: str  #: :func:`~hirlbench.run.keys.setup_digest` of ``session_config``
    content: list[dict[str, Any]]  #: fold -> task -> the training participants' content policy
    folds: int
    task_versions: dict[str, int]
    dataset: dict[str, Any]  #: the dataset's provenance (name, path, sha256)
    time_limit_s: float | None  #: per ``decide`` call
    isolation: str = "auto"  #: which plugin teachers run in a child process (:mod:`hirlbench.sim.isolation`)
    parent_pid: int = field(default_factory=os.getpid)
    steps_dir: str | None = None  #: where jobs write their sessions' rows (``steps/``), None: not kept

    def key(self, plan: TeacherPlan, task: str, index: int, learner: LearnerPlan) -> SessionKey:
        """The key of session ``index`` of ``plan`` teaching ``learner`` on ``task``."""
        return SessionKey(plan.tag(), task, self.task_versions[task], self.backend, plan.decision, index, self.folds,
                          f"{learner.tag()}#{self.setup}", self.seed, self.dataset.get("sha256", ""))


def plan_learners(config: RunConfig | None) -> list[LearnerPlan]:
    """Resolve the run's learner names (unknown ones raise with 'did you mean')."""
    from hirlbench.plugin import manager
    from hirlbench.sim.session import SessionConfig

    reg = manager.get_registry()
    plans = []
    for name in dict.fromkeys(getattr(config, "learners", None) or [reg.default_learner()]):
        spec = reg.learner(name)
        params = dict(getattr(config, "learner_params", {}).get(name, {}))
        if spec.plugin in manager.DEFAULT_PLUGINS and getattr(config, "plugin_isolation", "auto") != "process":
            resolved, failure = SessionConfig(learner=spec, learner_params=params).resolved_learner_params(), None
        else:  # a plugin's factory: it fails (or, isolated, ends, hangs) its own sessions, never the run
            resolved, failure = _resolved_params(spec, params, config)
        plans.append(LearnerPlan(spec.name, spec.version, spec.family, spec.plugin, params, resolved, failure))
    return plans


def resolved_learner_params(spec: Any, params: dict[str, Any]) -> dict[str, Any]:
    """The params a learner built with ``params`` reports (the factory is called once)."""
    from hirlbench.sim.session import SessionConfig

    return SessionConfig(learner=spec, learner_params=params).resolved_learner_params()


def _resolved_params(spec: Any, params: dict[str, Any], config: Any) -> tuple[dict[str, Any], str | None]:
    """A plugin learner's resolved params, built in its child process where it is isolated
    (:class:`hirlbench.sim.isolation.SessionRunner`), else under the guard; on failure its declared
    params (so its sessions still have keys) and the reason."""
    from hirlbench.errors import PluginError
    from hirlbench.sim.guard import DEFAULT_DECISION_TIME_LIMIT_S
    from hirlbench.sim.isolation import SessionRunner, isolation_for

    limit = getattr(config, "decision_time_limit_s", DEFAULT_DECISION_TIME_LIMIT_S)
    limit = math.inf if limit is None else limit
    try:
        if isolation_for(spec, getattr(config, "plugin_isolation", "auto")):
            return SessionRunner(spec).call("building the learner", guarded_learner_params, spec, params, limit), None
        return guarded_learner_params(spec, params, limit), None
    except PluginError as exc:
        return spec.resolved_params(params), exc.reason


def guarded_learner_params(spec: Any, params: dict[str, Any], limit: float) -> dict[str, Any]:
    """:func:`resolved_learner_params` under the learner's guard (``limit`` seconds; a failure is a PluginError)."""
    from hirlbench.sim.guard import GuardedLearners

    return GuardedLearners(None, spec, limit).timed("building the learner", 1, resolved_learner_params, (spec, params))


@dataclass
class FitData:
    """The dataset as the fits read it, computed once: the feature matrix (the one feature
    function's), the rows deployed models are fitted on, and the participant folds."""

    X: np.ndarray
    folds: list[list[str]]
    protocol: str  #: "decision" (fitted on decision points) or "grouped" (every row)
    frame: Any = None  #: the dataset's rows (for the feature sets other than ``paper``)
    _other: dict = field(default_factory=dict)  #: feature set -> its matrix, computed once

    def matrix(self, feature_set: str) -> np.ndarray:
        """The feature matrix of ``feature_set`` (``X`` for ``paper``)."""
        if feature_set == "paper" or self.frame is None:
            return self.X
        if feature_set not in self._other:
            from hirlbench.fit.evaluate import feature_matrix

            self._other[feature_set] = feature_matrix(self.frame, feature_set)
        return self._other[feature_set]


def fit_data(dataset: Any, config: RunConfig) -> FitData:
    """The features and folds of ``dataset`` for ``config``'s fits."""
    from hirlbench.data.features import compute_features
    from hirlbench.fit.evaluate import participant_folds

    frame = dataset.frame
    return FitData(compute_features(frame), participant_folds(frame, config.folds, config.seed),
                   "decision" if config.fit_rows == "decision" else "grouped", frame)


def plan_teachers(config: RunConfig, dataset: Any, data: FitData, n_jobs: int = 1,
                  notes: list[str] | None = None) -> tuple[list[TeacherPlan], list[dict]]:
    """Resolve teacher names; cross-fit learned ones (one model per fold, folds fitted in
    ``n_jobs`` processes). Returns plans (one per teacher, decision mode and fold) and the
    predictive records (out-of-fold scores).

    Parameters are checked and scripted teachers built once here, so a bad value fails before
    anything is written. A learned plugin whose model fails to fit gets plans marked failed (its
    sessions become error records); a model that cannot be compiled is deployed as fitted.
    """
    from hirlbench.fit.compile import CompileError, FittedPredictor
    from hirlbench.fit.evaluate import feature_set_of, fit_and_score, resolve_params
    from hirlbench.plugin import manager

    reg = manager.get_registry()
    seed = config.seed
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
            X = data.matrix(feature_set_of(resolve_params(spec, params or None, seed)))
            record, models, _, compiled = fit_and_score(
                spec, dataset, data.protocol, seed, params=params or None, folds=config.folds, features=X,
                n_jobs=n_jobs, compile_check=config.compiled)  # folds compiled where they were fitted
        except HirlbenchError:
            raise
        except Exception as exc:  # the plugin's model failed to fit: its sessions fail, the others run
            reason = f"fitting its decision model raised {type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
            for k in range(config.folds):
                for mode in config.decisions:
                    plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, mode,
                                             fold=k, failure=reason))
            continue
        # the predictive key digests the params the model was built with (random_state included),
        # the session keys the teacher's declared params with the overrides: both as recorded since v1
        predictive.append({
            **provenance(),
            "key": predictive_key(spec.name, spec.version, record.get("params", {}), data.protocol, config.folds,
                                  seed, dataset.sha256),
            "run": {"seed": seed, "dataset": dataset.provenance()},
            **record,
        })
        for k, model in enumerate(models):
            predictor = compiled[k] if compiled is not None else None
            if isinstance(predictor, CompileError):  # e.g. a plugin's own classifier: deploy it as fitted
                if notes is not None and k == 0:
                    notes.append(f"teacher {spec.name!r} is deployed as fitted, not compiled: {predictor}")
                predictor = None
            if predictor is None:
                predictor = FittedPredictor(model)
            predictor = GuardedPredictor(predictor, spec.plugin, spec.name)
            for mode in config.decisions:
                plans.append(TeacherPlan(spec.name, spec.version, spec.family, spec.plugin, resolved, mode, predictor, k))
    return plans, predictive


def run_context(config: RunConfig, dataset: Any, data: FitData, task_versions: dict[str, int],
                n_jobs: int = 1) -> RunContext:
    """The :class:`RunContext` of ``config`` on ``dataset``: budgets, per-fold content (built in
    ``n_jobs`` processes, or loaded: :func:`~hirlbench.fit.deploy.fold_content_policies`), provenance."""
    from hirlbench.fit.deploy import fold_content_policies
    from hirlbench.sim.session import SessionConfig

    session_config = SessionConfig()
    return RunContext(
        seed=config.seed, backend=config.backend, session_config=session_config,
        setup=setup_digest(session_config),
        content=fold_content_policies(dataset.frame, data.folds, dataset.sha256, n_jobs=n_jobs),
        folds=config.folds, task_versions=task_versions, dataset=dataset.provenance(),
        time_limit_s=config.decision_time_limit_s, isolation=config.plugin_isolation,
        steps_dir=str(Path(config.out).resolve()) if config.steps else None,
    )
