"""Spec dataclasses for what plugins register, and the registry that looks them up."""

from __future__ import annotations

import difflib
import importlib
import re
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Literal, Mapping

from hirlbench.errors import HirlbenchError

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_DATASET_NAME_RE = re.compile(r"^[a-z][a-z0-9_.\-]*$")


class RegistryError(HirlbenchError):
    """A registration problem (bad spec, duplicate name)."""


class ContractError(AssertionError):
    """A plugin item breaks its contract; the message names the item and the problem.

    Raised by the checkers of :mod:`hirlbench.plugin.testing` (an ``AssertionError``, so pytest
    shows it as a failed check) and, as :class:`SpecError`, by a spec built with bad fields.
    """


class SpecError(RegistryError, ContractError):
    """A spec built with a bad field (name, version, family, kind): both a :class:`RegistryError`
    (registration refuses it) and a :class:`ContractError` (what the checkers document)."""


class UnknownNameError(HirlbenchError, LookupError):
    """No item of that kind has that name; the message suggests the closest names."""


def resolve(target: Any) -> Any:
    """Return ``target`` itself, or import it when it is a lazy ``"module:attr"`` string."""
    if not isinstance(target, str):
        return target
    module_name, sep, attr = target.partition(":")
    if not sep or not module_name or not attr:
        raise RegistryError(f"lazy reference {target!r} is not of the form 'module:attr'")
    obj: Any = importlib.import_module(module_name)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _check_name(kind: str, name: str, pattern: re.Pattern[str] = _NAME_RE) -> None:
    if not isinstance(name, str) or not pattern.match(name):
        raise SpecError(f"{kind} name {name!r} must be snake_case (lowercase letters, digits, _)")


def _check_version(kind: str, name: str, version: Any) -> None:
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise SpecError(f"{kind} {name!r}: version must be a positive int, got {version!r}")


@dataclass(frozen=True)
class TeacherSpec:
    """A teacher that plugins register.

    name: snake_case, unique across all plugins.
    factory: callable or lazy ``"module:attr"``. For ``family="scripted"``, ``factory(**params)``
        returns an object with ``reset(session_context)`` and ``decide(step_context)``. For
        ``family="learned"``, it returns an unfitted scikit-learn-compatible classifier over
        feature vectors (labels 0 none, 1 demonstration, 2 feedback), which hirlbench fits and
        deploys with the content policy.
    family: ``"learned"`` or ``"scripted"``.
    description: one line for ``hirlbench list``.
    version: bump whenever behaviour changes; results of different versions are never ranked together.
    params: default keyword arguments passed to ``factory`` (recorded in every result).
    search_space: optional callable (or lazy string) ``f(trial) -> dict`` for ``hirlbench tune``.
    param_ranges: optional ``{param: (low, high)}``, inclusive bounds of numeric parameters (None:
        open), checked wherever parameters are given (``--param``, ``--params``, tune results) and
        listed by ``hirlbench list teachers --json``.
    needs_dataset: a scripted teacher that reads the dataset (``session_context.extra["content_policy"]``)
        and so cannot run on a task the dataset has no human sessions of; learned teachers always need it.
    plugin: filled in by the registry: the plugin that registered it.
    """

    name: str
    factory: Callable[..., Any] | str
    family: Literal["learned", "scripted"]
    description: str
    version: int = 1
    params: Mapping[str, Any] = field(default_factory=dict)
    search_space: Callable[..., dict] | str | None = None
    plugin: str = ""
    needs_dataset: bool = False
    param_ranges: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_name("teacher", self.name)
        _check_version("teacher", self.name, self.version)
        if self.family not in ("learned", "scripted"):
            raise SpecError(
                f"teacher {self.name!r}: family must be 'learned' or 'scripted', got {self.family!r}"
            )

    def build(self, **overrides: Any) -> Any:
        """Call the factory with the default params updated by ``overrides``."""
        return resolve(self.factory)(**{**dict(self.params), **overrides})


@dataclass(frozen=True)
class TaskSpec:
    """A task: a gymnasium environment with 6 discrete grid moves (docs/tasks.md, ``hirlbench.plugin.contracts.Task``).

    factory: callable or lazy ``"module:attr"``; ``factory(backend=..., **params)`` returns the env.
    backends: the backends the factory accepts; the first is the default.
    gym_id: the id it is registered under with gymnasium, if any.
    batch_factory: optional callable or lazy ``"module:attr"``; ``batch_factory(n=n, **params)``
        returns n copies of the task's MDP advanced together as arrays (see docs/engine.md).
    batch_backends: the backends whose sessions ``batch_factory`` reproduces exactly; runs on
        these backends advance many sessions with one array operation per step, runs on the
        others one session at a time through the same engine.
    check: optional callable or lazy ``"module:attr"``; ``check(name, moves=..., seed=...)``
        returns a list of dicts, one per self-check of the task's backends, each with ``check``
        (what is checked, a short sentence), ``ok`` (bool) and any measured numbers
        (``hirlbench tasks check`` prints them and exits 1 when one is not ok).
    tags: snake_case features of the task (e.g. ``obstacle``, ``multi_target``); tools that need
        a task of some kind pick the first registered task with the tag (``Registry.task_with``),
        so the core names none.
    """

    name: str
    factory: Callable[..., Any] | str
    description: str
    version: int = 1
    backends: tuple[str, ...] = ("pybullet",)
    gym_id: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    batch_factory: Callable[..., Any] | str | None = None
    batch_backends: tuple[str, ...] = ()
    check: Callable[..., Any] | str | None = None
    plugin: str = ""
    tags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _check_name("task", self.name)
        _check_version("task", self.name, self.version)
        for tag in self.tags:
            _check_name(f"task {self.name!r} tag", tag)

    def check_capabilities(self, plugin: str) -> None:
        """Refuse, in one sentence naming ``plugin``, capabilities the spec declares but cannot serve.

        Called once, when the spec is registered: a task with no backend, a batched backend
        without a ``batch_factory``, or a batched backend that is not among its backends.
        """
        where = f"plugin {plugin!r} registered task {self.name!r}"
        if not self.backends:
            raise RegistryError(f"{where} with no backend; a task needs at least one")
        if self.batch_backends and self.batch_factory is None:
            raise RegistryError(
                f"{where} with batched backends {', '.join(self.batch_backends)} but no batch_factory to run them"
            )
        unknown = [b for b in self.batch_backends if b not in self.backends]
        if unknown:
            raise RegistryError(f"{where} with batched backends {', '.join(unknown)} that are not among its backends")

    def batched(self, backend: str) -> bool:
        """Whether sessions on ``backend`` advance in lock-step over ``batch_factory``'s arrays."""
        return backend in self.batch_backends

    def check_backend(self, backend: str | None) -> str:
        """``backend`` (default: the first listed) if the task has it; else one sentence naming what it has."""
        backend = backend or self.backends[0]
        if backend not in self.backends:
            raise UnknownNameError(
                f"task {self.name!r} has no backend {backend!r}; it has: {', '.join(self.backends)}"
            )
        return backend

    @property
    def fastest_backend(self) -> str:
        """The backend short checks and previews use: the first batched one, else the default."""
        return (self.batch_backends or self.backends)[0]

    def self_check(self, moves: int = 500, seed: int = 0) -> list[dict[str, Any]]:
        """Run the task's declared ``check`` (a callable or a lazy ``"module:attr"``) on itself: one
        dict per self-check of its backends (``check``, ``ok``, what was measured); ``[]`` when it
        declares none. What ``hirlbench tasks check`` runs; a task's own tests may call it too."""
        return run_self_check(self, moves=moves, seed=seed)

    def make(self, backend: str | None = None, **overrides: Any) -> Any:
        """Build the task's environment on ``backend`` (default: the first listed)."""
        backend = self.check_backend(backend)
        return resolve(self.factory)(backend=backend, **{**dict(self.params), **overrides})

    def make_batch(self, n: int) -> Any:
        """``n`` copies of the task's kinematic MDP advanced together (needs ``batch_factory``)."""
        if self.batch_factory is None:
            raise UnknownNameError(f"task {self.name!r} has no batched backend (no batch_factory)")
        return resolve(self.batch_factory)(n=n, **dict(self.params))


def run_self_check(spec: Any, moves: int = 500, seed: int = 0) -> list[dict[str, Any]]:
    """``spec.check`` (callable or lazy ``"module:attr"``) run on ``spec.name``; ``[]`` without one."""
    if getattr(spec, "check", None) is None:
        return []
    return list(resolve(spec.check)(spec.name, moves=moves, seed=seed))


@dataclass(frozen=True)
class LearnerSpec:
    """A learner (the learning robot) that plugins register; the contract is in ``docs/learners.md``.

    name: snake_case, unique across all plugins.
    factory: callable or lazy ``"module:attr"``; ``factory(rng=..., **params)`` returns one
        session's learner: ``act``, ``action_probabilities``, ``greedy_action``,
        ``observe(s, a, r, s2, done)``, ``receive_feedback(s, a, value)``, an ``rng`` attribute
        and ``params``; optionally ``receive_demonstration(s, a)``.
    family: snake_case name of the technique (e.g. ``policy_shaping``, ``reward_shaping``).
    description: one line for ``hirlbench list``.
    version: bump whenever behaviour changes; results of different versions are never ranked together.
    params: default keyword arguments passed to ``factory`` (recorded in every result).
    batch_factory: optional callable or lazy string; ``batch_factory(n=, state_index=, rngs=, **params)``
        returns n learners as one batched object over the state numbers of ``state_index``
        (state key -> number) (an optional speed-up that
        must give the scalar learner's numbers; see ``docs/learners.md``).
    plugin: filled in by the registry: the plugin that registered it.
    param_ranges: optional ``{param: (low, high)}`` inclusive bounds (None: open), as on TeacherSpec.
    """

    name: str
    factory: Callable[..., Any] | str
    family: str
    description: str
    version: int = 1
    params: Mapping[str, Any] = field(default_factory=dict)
    batch_factory: Callable[..., Any] | str | None = None
    plugin: str = ""
    param_ranges: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_name("learner", self.name)
        _check_version("learner", self.name, self.version)
        if not isinstance(self.family, str) or not _NAME_RE.match(self.family):
            raise SpecError(f"learner {self.name!r}: family must be a snake_case name, got {self.family!r}")

    def resolved_params(self, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The default params updated by ``overrides``."""
        return {**dict(self.params), **dict(overrides or {})}

    def build(self, rng: Any, **overrides: Any) -> Any:
        """One session's learner: ``factory(rng=rng, **params)``."""
        return resolve(self.factory)(rng=rng, **self.resolved_params(overrides))

    def build_batch(self, n: int, state_index: Mapping[str, int], rngs: Any, **overrides: Any) -> Any | None:
        """The batched implementation for ``n`` sessions, or None when the learner has none."""
        if self.batch_factory is None:
            return None
        return resolve(self.batch_factory)(n=n, state_index=state_index, rngs=rngs, **self.resolved_params(overrides))


HUMAN_TESTS: tuple[str, ...] = ("fisher", "mann_whitney")


@dataclass(frozen=True)
class MetricSpec:
    """A metric. ``kind`` is predictive | downstream | realism.

    fn: callable or lazy ``"module:attr"``. Downstream metrics take one session record's
        outcome mapping; realism metrics take (simulated sessions, human sessions); predictive
        metrics take (y_true, y_pred). Each returns a float (NaN when undefined).
    higher_is_better: the direction, used wherever the metric ranks or is optimised.

    How the leaderboard lays the metric out (columns appear in registration order;
    docs/metrics-and-leaderboard.md):

    rank: the metric's place in its table's ranking key (1 ranks, 2 breaks ties, ...; None: it
        does not rank). Realism and downstream metrics rank the leaderboard, whose rank-1 metric
        must be a realism metric (it is compared with the human ceiling); the rank-1 predictive
        metric heads the predictive table (``hirlbench tune``'s default objective).
    column: the column it fills in leaderboard rows (default: ``name``).
    label: its column header in the Markdown, HTML and terminal tables ('' : CSV and JSON only).
    digits: decimals shown in those tables.
    terminal: also shown in the terminal table.
    human_test: teacher vs human test per session value, in column ``p_<name>``: ``"fisher"``
        (a 0/1 outcome) or ``"mann_whitney"``; None: no test.
    test_label: the header of that p-value column.
    figure: ``(panel title, y axis label)`` of its panel in the teacher-vs-human figure (fig4).
    ceiling: the leaderboard's rank-1 realism metric: callable or lazy string
        ``f(human_sessions, n_sim, *, n_splits, seed) -> {"estimate", "low", "high"}``, the score
        people reach against other people at a teacher's sample sizes (the human row's value).
    inputs: downstream metrics only: ``"metrics"`` (default), ``fn(metrics)``; ``"session"``,
        ``fn(session)`` with ``session = {"metrics", "trace", "steps"}`` (``steps``: the session's
        step events as a DataFrame in the dataset row form, or None; :mod:`hirlbench.report.steps`).
        Realism metrics always get session dicts, ``steps`` included where recorded.
    rank_confidence: the same metric: callable or lazy string ``f(teachers_sessions, human_sessions,
        *, n_resamples, seed) -> [{"rank_low", "rank_high", "p_rank"}, ...]`` per ranked teacher.
    """

    name: str
    fn: Callable[..., float] | str
    kind: Literal["predictive", "downstream", "realism"]
    higher_is_better: bool
    description: str
    version: int = 1
    plugin: str = ""
    rank: int | None = None
    column: str = ""
    label: str = ""
    digits: int = 2
    terminal: bool = False
    human_test: Literal["fisher", "mann_whitney"] | None = None
    test_label: str = ""
    figure: tuple[str, str] | None = None
    ceiling: Callable[..., dict] | str | None = None
    rank_confidence: Callable[..., list] | str | None = None
    inputs: Literal["metrics", "session"] = "metrics"

    def __post_init__(self) -> None:
        _check_name("metric", self.name)
        if self.inputs not in ("metrics", "session"):
            raise SpecError(f"metric {self.name!r}: inputs must be 'metrics' or 'session', got {self.inputs!r}")
        _check_version("metric", self.name, self.version)
        if self.kind not in ("predictive", "downstream", "realism"):
            raise SpecError(
                f"metric {self.name!r}: kind must be predictive, downstream or realism, got {self.kind!r}"
            )
        if self.rank is not None and (isinstance(self.rank, bool) or not isinstance(self.rank, int) or self.rank < 1):
            raise SpecError(f"metric {self.name!r}: rank must be a positive int or None, got {self.rank!r}")
        if self.human_test is not None and self.human_test not in HUMAN_TESTS:
            raise SpecError(
                f"metric {self.name!r}: human_test must be one of {', '.join(HUMAN_TESTS)} or None, got {self.human_test!r}"
            )

    @property
    def column_name(self) -> str:
        """The leaderboard column the metric fills."""
        return self.column or self.name

    @property
    def binary(self) -> bool:
        """Whether its per-session value is a 0/1 outcome (it is tested with Fisher's exact test)."""
        return self.human_test == "fisher"

    def __call__(self, *args: Any, **kwargs: Any) -> float:
        return resolve(self.fn)(*args, **kwargs)


@dataclass(frozen=True)
class DatasetSpec:
    """A dataset of teaching sessions in schema v1; ``path`` is its data file (Parquet or CSV).

    generator: for a synthetic dataset, the scripted teacher whose default (drawn per session)
        is its generating process; leaderboards show that teacher as a reference row.
    """

    name: str
    path: str
    description: str
    version: int = 1
    default: bool = False
    plugin: str = ""
    generator: str | None = None

    def __post_init__(self) -> None:
        _check_name("dataset", self.name, _DATASET_NAME_RE)
        _check_version("dataset", self.name, self.version)


KINDS: tuple[str, ...] = ("teachers", "learners", "tasks", "metrics", "datasets")
_SPEC_TYPES: dict[str, type] = {
    "teachers": TeacherSpec,
    "learners": LearnerSpec,
    "tasks": TaskSpec,
    "metrics": MetricSpec,
    "datasets": DatasetSpec,
}
_SINGULAR = {"teachers": "teacher", "learners": "learner", "tasks": "task", "metrics": "metric", "datasets": "dataset"}


@dataclass
class PluginFailure:
    """A plugin that could not be loaded or raised in a hook."""

    plugin: str
    stage: str
    error: str


class Registry:
    """Everything the plugins registered, by kind and name, plus the plugins that failed."""

    def __init__(self) -> None:
        self._items: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
        self.failures: list[PluginFailure] = []
        self.plugins: list[str] = []

    def add(self, kind: str, spec: Any, plugin: str) -> None:
        """Add ``spec`` registered by ``plugin``; a duplicate name is an error naming both plugins."""
        expected = _SPEC_TYPES[kind]
        if not isinstance(spec, expected):
            raise RegistryError(
                f"plugin {plugin!r} registered {spec!r} in register_{kind}; expected a {expected.__name__}"
            )
        existing = self._items[kind].get(spec.name)
        if existing is not None:
            raise RegistryError(
                f"{_SINGULAR[kind]} {spec.name!r} is registered twice: by plugin "
                f"{existing.plugin!r} and by plugin {plugin!r}"
            )
        check = getattr(spec, "check_capabilities", None)
        if check is not None:
            check(plugin)
        self._items[kind][spec.name] = replace(spec, plugin=plugin)

    def items(self, kind: str) -> list[Any]:
        """All specs of ``kind``, sorted by name."""
        return [self._items[kind][n] for n in sorted(self._items[kind])]

    def names(self, kind: str) -> list[str]:
        """The names of ``kind``, sorted."""
        return sorted(self._items[kind])

    def in_registration_order(self, kind: str) -> list[Any]:
        """All specs of ``kind`` in the order the plugins registered them (built-ins first)."""
        return list(self._items[kind].values())

    def default_tasks(self) -> list[str]:
        """The tasks a run, a generated dataset or a tuning objective covers when none is named:
        every registered task, in registration order."""
        return [spec.name for spec in self.in_registration_order("tasks")]

    def metrics_of(self, *kinds: str) -> list[MetricSpec]:
        """The metrics of ``kinds``, in registration order (the order the leaderboard lays them out)."""
        return [m for m in self.in_registration_order("metrics") if m.kind in kinds]

    def ranking(self, *kinds: str) -> list[MetricSpec]:
        """The metrics of ``kinds`` that rank, in ranking-key order (``MetricSpec.rank``)."""
        return sorted((m for m in self.metrics_of(*kinds) if m.rank is not None), key=lambda m: m.rank)

    def headline(self, kind: str) -> MetricSpec:
        """The rank-1 metric of ``kind`` (the leaderboard's realism score, the predictive headline)."""
        ranked = self.ranking(kind)
        if not ranked:
            raise UnknownNameError(f"no {kind} metric is registered with rank=1 (is the hirlbench_metrics plugin disabled?)")
        return ranked[0]

    def task_with(self, tag: str | None = None) -> str:
        """The first registered task tagged ``tag`` (``TaskSpec.tags``), else the first registered task."""
        tasks = self.in_registration_order("tasks")
        if not tasks:
            raise UnknownNameError("no task is registered (is the hirlbench_panda plugin disabled?)")
        return next((t.name for t in tasks if tag in t.tags), tasks[0].name)

    def default_learner(self) -> str:
        """The learner sessions use when none is named: the first one registered."""
        learners = self.in_registration_order("learners")
        if not learners:
            raise UnknownNameError("no learner is registered (is the hirlbench_learners plugin disabled?)")
        return learners[0].name

    def get(self, kind: str, name: str) -> Any:
        """The spec of ``kind`` called ``name``; an unknown name raises with 'did you mean'."""
        try:
            return self._items[kind][name]
        except KeyError:
            raise UnknownNameError(unknown_message(_SINGULAR[kind], name, self.names(kind))) from None

    def teacher(self, name: str) -> TeacherSpec:
        return self.get("teachers", name)

    def learner(self, name: str) -> LearnerSpec:
        return self.get("learners", name)

    def task(self, name: str) -> TaskSpec:
        return self.get("tasks", name)

    def metric(self, name: str) -> MetricSpec:
        return self.get("metrics", name)

    def dataset(self, name: str) -> DatasetSpec:
        return self.get("datasets", name)

    def default_dataset(self) -> DatasetSpec:
        """The dataset marked default (the bundled one)."""
        defaults = [d for d in self.items("datasets") if d.default]
        if not defaults:
            raise UnknownNameError("no default dataset is registered; pass --dataset NAME|PATH")
        return defaults[0]


def unknown_message(kind: str, name: str, known: Iterable[str]) -> str:
    """One sentence: unknown name, the closest known names, and where to see them all."""
    known = list(known)
    close = difflib.get_close_matches(name, known, n=3, cutoff=0.5)
    msg = f"unknown {kind} {name!r}"
    if close:
        msg += "; did you mean " + " or ".join(repr(c) for c in close) + "?"
    elif known:
        msg += f"; known {kind}s: {', '.join(known)}"
    return msg + f" (see `hirlbench list {kind}s`)"
