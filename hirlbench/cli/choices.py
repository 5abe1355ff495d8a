"""The command line's choice options: one definition per choice, used by typer.

Fixed choices (executor, decision rule, protocol, ...) are enums of the core's own constants, so
``--help`` shows their allowed values. Choices that plugins define (the backends tasks declare,
the tuning objectives, the registered task names) are :class:`RegistryChoice` s: building the
command line and ``--help`` never load a plugin (a plugin's slow or failing import cannot delay
or break them); the registry is read when a value is given, or by the command that runs. Their
help says where the values are listed (``hirlbench list tasks --json``). A value outside them
is refused by the parser in one sentence naming the option and the allowed values (exit 2).
"""

from __future__ import annotations

from enum import Enum
from typing import Any, Callable

import typer

from hirlbench.plugin.manager import get_registry
from hirlbench.plugin.registry import KINDS
from hirlbench.run.config import EXECUTORS, FIT_ROWS
from hirlbench.sim.isolation import ISOLATION_MODES
from hirlbench.sim.teaching import DECISION_MODES


def _enum(name: str, values) -> type[Enum]:
    return Enum(name, {v: v for v in values}, type=str)  # type: ignore[return-value]


#: ``--decision``: how a learned teacher turns predicted probabilities into one decision
Decision = _enum("Decision", DECISION_MODES)
#: ``--executor``: where ``hirlbench run`` runs its sessions
Executor = _enum("Executor", EXECUTORS)
#: ``--fit-rows``: which rows a deployed model is fitted on
FitRows = _enum("FitRows", FIT_ROWS)
#: ``--plugin-isolation``: which plugin teachers run in a child process (hirlbench.sim.isolation)
PluginIsolation = _enum("PluginIsolation", ISOLATION_MODES)


#: :data:`hirlbench.fit.evaluate.PROTOCOLS`, written out so that building the command line does not
#: import pandas (tests/test_cli.py checks they agree)
PROTOCOLS: tuple[str, ...] = ("paper", "grouped", "decision")

#: :data:`hirlbench.data.features.FEATURE_SETS`' names, written out for the same reason
FEATURE_SET_NAMES: tuple[str, ...] = ("paper", "history")
#: ``hirlbench evaluate --features``
FeatureSet = _enum("FeatureSet", FEATURE_SET_NAMES)

#: ``hirlbench evaluate --protocol`` (``all`` = every protocol) and ``hirlbench tune --protocol``
Protocol = _enum("Protocol", PROTOCOLS + ("all",))
TuneProtocol = _enum("TuneProtocol", PROTOCOLS)
#: ``hirlbench list KIND``
Kind = _enum("Kind", KINDS)


def task_names() -> list[str]:
    """Every registered task, in registration order (the default task list of every command)."""
    return get_registry().default_tasks()


def backend_names() -> list[str]:
    """Every backend some registered task declares, in order of first appearance."""
    seen: dict[str, None] = {}
    for spec in get_registry().items("tasks"):
        seen.update(dict.fromkeys(spec.backends))
    return list(seen)


def default_backend() -> str | None:
    """The first backend the first registered task declares (tasks list their reference backend first)."""
    names = backend_names()
    return names[0] if names else None


def objective_names() -> list[str]:
    """``hirlbench tune --objective``: one per registered predictive metric (ranking ones first) and
    the realism objective; the names of :func:`hirlbench.fit.tune.objectives` (tests/test_cli.py checks)."""
    reg = get_registry()
    predictive = reg.ranking("predictive") + [m for m in reg.metrics_of("predictive") if m.rank is None]
    return [m.name for m in predictive] + ["realism"]


class RegistryChoice:
    """A choice option whose values plugins define, as typer's ``parser``: the registry is read
    only when a value is given (``--help`` and the options left out never read it).

    ``values``: the one function listing the allowed values; ``listed``: the command that lists them.
    """

    def __init__(self, name: str, values: Callable[[], list[str]], listed: str):
        self.__name__ = name  # typer names the parameter type after its parser
        self.values, self.listed = values, listed

    def __call__(self, value: Any) -> str:
        allowed = self.values()
        if value not in allowed:
            raise typer.BadParameter(f"{value!r} is not one of {', '.join(map(repr, allowed)) or 'none registered'}")
        return value

    def help(self, text: str) -> str:
        """``text`` and where the values are listed."""
        return f"{text} Values: `{self.listed}`."


#: ``--backend``: a backend some registered task declares (default :func:`default_backend`)
BACKEND = RegistryChoice("BACKEND", backend_names, "hirlbench list tasks --json")
#: ``hirlbench tune --objective``
OBJECTIVE = RegistryChoice("OBJECTIVE", objective_names, "hirlbench list metrics")


def tasks_help(what: str = "Comma-separated tasks") -> str:
    """Help text for ``--tasks`` (the default is every registered task; the names are not read here)."""
    return f"{what} (default: every registered task; `hirlbench list tasks`)."


def split_tasks(value: str | None) -> list[str]:
    """``--tasks a,b`` as a list; None or empty means every registered task."""
    if value is None:
        return task_names()
    return [t.strip() for t in value.split(",") if t.strip()]


def split_choices(values: list[str] | None, choices: type[Enum], option: str) -> list[str]:
    """A repeatable option's values, each of which may be a comma list (``--decision argmax,sample``
    or ``--decision argmax --decision sample``), in order and once each; a value outside
    ``choices`` is refused in one sentence naming the option."""
    allowed = [c.value for c in choices]
    out: list[str] = []
    for value in values or []:
        for item in str(value).split(","):
            item = item.strip()
            if item not in allowed:
                raise typer.BadParameter(f"{item!r} is not one of {', '.join(allowed)}", param_hint=option)
            if item not in out:
                out.append(item)
    return out
