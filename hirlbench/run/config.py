"""What a run is asked to do: :class:`RunConfig`, and every check that needs no data.

Every option is checked here, before a dataset is read or a folder touched (docs/benchmark.md,
"Safety"); :func:`check_config` raises one :class:`RunConfigError` sentence for the first problem.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from hirlbench.errors import HirlbenchError, SchedulerError
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.guard import DEFAULT_DECISION_TIME_LIMIT_S
from hirlbench.sim.teaching import DECISION_MODES

DEFAULT_SESSIONS = 30
#: where the sessions run: this machine's processes (joblib loky) or a Dask cluster
EXECUTORS: tuple[str, ...] = ("loky", "dask")
#: which rows a deployed decision model is fitted on: decision points (default) or every row (the paper's)
FIT_ROWS: tuple[str, ...] = ("decision", "all")
#: ``--jobs`` by default: every core of the machine, at most this many (a fold fit and a worker
#: each hold a copy of the fitted models; beyond 8 the fits are no longer the wait)
MAX_DEFAULT_JOBS = 8


def decision_modes(decision: str | Sequence[str]) -> tuple[str, ...]:
    """``"argmax,sample"``, ``["argmax", "sample"]`` or ``"sample"`` as a tuple of modes, in order, once each."""
    items = decision.split(",") if isinstance(decision, str) else [m for d in decision for m in str(d).split(",")]
    return tuple(dict.fromkeys(m.strip() for m in items))


def machine_cores() -> int:
    """Cores this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return max(os.cpu_count() or 1, 1)


#: the environment variable that sets ``--jobs`` when the option is not given (the test suite sets
#: it to 1: it runs two tests at once, one a core, and a pool of workers per test only costs their start)
JOBS_ENV = "HIRLBENCH_JOBS"


def default_jobs() -> int:
    """``--jobs`` when it is not given: ``$HIRLBENCH_JOBS`` when set, else the machine's cores, at
    most :data:`MAX_DEFAULT_JOBS`."""
    value = os.environ.get(JOBS_ENV)
    if value is not None and value.strip():
        try:
            jobs = int(value)
        except ValueError:
            jobs = 0
        if jobs < 1:
            raise RunConfigError(f"environment variable {JOBS_ENV} must be a whole number >= 1, got {value!r}")
        return jobs
    return min(machine_cores(), MAX_DEFAULT_JOBS)


#: --sessions above this overflow the session plan's index arithmetic (refused before anything is touched)
MAX_SESSIONS = 10**12
#: more folds than any dataset has participants (beyond the participants, a sentence later)
MAX_FOLDS = 10**6


@dataclass
class RunConfig:
    """Everything a run depends on (recorded)."""

    teachers: Sequence[str]
    tasks: Sequence[str] = field(default_factory=lambda: get_registry().default_tasks())  #: default: every registered task
    sessions: int = DEFAULT_SESSIONS
    seed: int = 0
    dataset: str | None = None
    #: learned teachers' decision modes, in order: "argmax", "sample" or both (a comma list is read too)
    decision: str | Sequence[str] = "sample"
    params: dict[str, dict] = field(default_factory=dict)  #: teacher -> estimator/teacher params
    backend: str = "pybullet"
    jobs: int | None = 1  #: worker processes (fold fits and sessions); None: :func:`default_jobs`
    executor: str = "loky"
    scheduler: str | None = None
    out: Path = Path("hirlbench-results")
    resume: bool = False
    compiled: bool = True  #: False: deploy the fitted scikit-learn model itself (slow reference)
    folds: int = 5  #: cross-fitting folds over participants
    fit_rows: str = "decision"  #: deployed models are fitted on "decision" points (default) or "all" rows
    learners: Sequence[str] = field(default_factory=lambda: [get_registry().default_learner()])  #: every teacher teaches every one of these
    learner_params: dict[str, dict] = field(default_factory=dict)  #: learner -> params overrides
    force: bool = False  #: write into a folder that holds files hirlbench did not write
    decision_time_limit_s: float | None = DEFAULT_DECISION_TIME_LIMIT_S  #: per ``decide`` call; None: none
    steps: bool = True  #: write every session's rows to ``steps/`` (hirlbench.run.steps): the conditional realism reads them
    plugin_isolation: str = "auto"  #: plugin teachers in a child process: auto (not built in), process, none
    #: the people realism compares with: "recorded" (the dataset's, held-out) or "fresh:N" (hirlbench.run.reference)
    reference: str = "recorded"

    @property
    def decisions(self) -> tuple[str, ...]:
        """The decision modes, parsed once: ``("argmax",)``, ``("sample",)`` or ``("argmax", "sample")``."""
        return decision_modes(self.decision)


class RunConfigError(HirlbenchError, ValueError):
    """A run option that cannot work (no tasks, a bad seed, a backend a task lacks, ...)."""


RECORDED = "recorded"
#: most fresh people a run may draw (each is one session per task)
MAX_FRESH_PEOPLE = 100_000
_FRESH = re.compile(r"fresh:(\d+)")


@dataclass(frozen=True)
class PeopleReference:
    """The people of a run's ``human`` records: the recorded ones, or ``people`` fresh ones."""

    kind: str = RECORDED
    people: int | None = None

    @property
    def key_suffix(self) -> str:
        """What a ``human`` record's key adds for this reference (nothing for the recorded people)."""
        return "" if self.kind == RECORDED else f"|fresh{self.people}"


def parse_reference(text: str, folds: int) -> PeopleReference:
    """``recorded`` or ``fresh:N`` (N at least the number of folds); one sentence otherwise."""
    value = str(text).strip()
    if value == RECORDED:
        return PeopleReference()
    match = _FRESH.fullmatch(value)
    if match is None:
        raise RunConfigError(f"--reference must be 'recorded' or 'fresh:N' (N new people of the dataset's generator), got {text!r}")
    n = int(match.group(1))
    if not folds <= n <= MAX_FRESH_PEOPLE:
        raise RunConfigError(f"--reference fresh:N needs N between --folds ({folds}) and {MAX_FRESH_PEOPLE:,}, got {n:,}")
    return PeopleReference("fresh", n)


def check_config(config: RunConfig, reg: Any) -> None:
    """Every option of a run that can be checked without data: one sentence for the first problem."""
    if isinstance(config.seed, bool) or not isinstance(config.seed, int) or config.seed < 0:
        raise RunConfigError(f"--seed must be a whole number >= 0, got {config.seed!r}")
    if not isinstance(config.sessions, int) or config.sessions < 1:
        raise RunConfigError(f"--sessions must be at least 1, got {config.sessions!r}")
    if config.sessions > MAX_SESSIONS:  # issue 25: checked before anything is touched
        raise RunConfigError(f"--sessions must be at most {MAX_SESSIONS:,} (10**12), got {config.sessions:,}")
    for option, names in (("--teacher", config.teachers), ("--tasks", config.tasks), ("--learner", config.learners)):
        twice = sorted({n for n in names if list(names).count(n) > 1})
        if twice:  # every session would run twice and then conflict with itself
            raise RunConfigError(f"{option} names {twice[0]!r} twice; name each once")
    if config.jobs is not None and (not isinstance(config.jobs, int) or config.jobs < 1):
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
    modes = config.decisions
    if not modes or any(m not in DECISION_MODES for m in modes):
        raise RunConfigError(f"--decision must be argmax, sample or argmax,sample; got {config.decision!r}")
    if config.executor not in EXECUTORS:
        raise RunConfigError(f"--executor must be {' or '.join(EXECUTORS)}, got {config.executor!r}")
    if isinstance(config.folds, bool) or not isinstance(config.folds, int) or config.folds < 2:
        raise RunConfigError(f"--folds must be at least 2, got {config.folds!r}")
    if config.folds > MAX_FOLDS:
        raise RunConfigError(f"--folds must be at most {MAX_FOLDS:,} (folds are dealt over participants), got {config.folds:,}")
    if config.fit_rows not in FIT_ROWS:
        raise RunConfigError(f"--fit-rows must be {' or '.join(FIT_ROWS)}, got {config.fit_rows!r}")
    if config.scheduler is not None and config.executor != "dask":
        raise RunConfigError("--scheduler needs --executor dask")
    from hirlbench.sim.isolation import ISOLATION_MODES

    if config.plugin_isolation not in ISOLATION_MODES:
        raise RunConfigError(f"--plugin-isolation must be one of {', '.join(ISOLATION_MODES)}, got {config.plugin_isolation!r}")
    parse_reference(config.reference, config.folds)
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
