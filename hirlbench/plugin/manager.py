"""The plugin manager factory: built-in plugins plus the entry-point group ``hirlbench``.

Built-ins are registered exactly like external plugins. A plugin that fails to import or raises
in a hook is recorded in ``Registry.failures`` by name; the others keep working.
``HIRLBENCH_DISABLE_PLUGINS=a,b`` blocks plugins by name.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import traceback
from functools import lru_cache
from typing import Iterable

import pluggy

from hirlbench.plugin import hookspecs
from hirlbench.plugin.registry import KINDS, PluginFailure, Registry

ENTRY_POINT_GROUP = "hirlbench"

#: The built-in plugins, in load order.
DEFAULT_PLUGINS: tuple[str, ...] = (
    "hirlbench_panda",
    "hirlbench_teachers",
    "hirlbench_learners",
    "hirlbench_metrics",
    "hirlbench_datasets",
)


def disabled_plugins() -> set[str]:
    """Plugin names blocked by ``HIRLBENCH_DISABLE_PLUGINS`` (comma-separated)."""
    raw = os.environ.get("HIRLBENCH_DISABLE_PLUGINS", "")
    return {p.strip() for p in raw.split(",") if p.strip()}


def _short_error(exc: BaseException) -> str:
    last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    where = f" ({last[0].filename}:{last[0].lineno})" if last else ""
    return f"{type(exc).__name__}: {exc}{where}"


def make_plugin_manager(
    builtins: Iterable[str] = DEFAULT_PLUGINS,
    load_entry_points: bool = True,
    extra: Iterable[tuple[str, object]] = (),
) -> tuple[pluggy.PluginManager, list[PluginFailure]]:
    """Build a plugin manager with ``builtins``, the entry points and ``extra`` (name, module) pairs."""
    pm = pluggy.PluginManager("hirlbench")
    pm.add_hookspecs(hookspecs)
    failures: list[PluginFailure] = []
    blocked = disabled_plugins()

    def add(name: str, load) -> None:
        if name in blocked or pm.has_plugin(name):
            return
        try:
            module = load()
            pm.register(module, name=name)
        except Exception as exc:  # a broken plugin must not take the others down
            failures.append(PluginFailure(name, "import", _short_error(exc)))
            return
        try:
            pm.check_pending()
        except pluggy.PluginValidationError as exc:
            pm.unregister(name=name)
            failures.append(PluginFailure(name, "validate", str(exc)))

    for name in builtins:
        add(name, lambda name=name: importlib.import_module(name))
    if load_entry_points:
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            add(ep.name, ep.load)
    for name, module in extra:
        add(name, lambda module=module: module)
    return pm, failures


def build_registry(
    pm: pluggy.PluginManager, failures: list[PluginFailure] | None = None
) -> Registry:
    """Call every plugin's hooks one plugin at a time and collect what they register."""
    registry = Registry()
    registry.failures.extend(failures or [])
    registry.plugins = [name for name, _ in pm.list_name_plugin()]
    for kind in KINDS:
        caller = getattr(pm.hook, f"register_{kind}")
        for impl in caller.get_hookimpls():  # registration order
            plugin = impl.plugin_name
            staged: list[object] = []
            try:
                impl.function(register=staged.append)
                for spec in staged:
                    registry.add(kind, spec, plugin)
            except Exception as exc:
                registry.failures.append(PluginFailure(plugin, f"register_{kind}", _short_error(exc)))
    return registry


@lru_cache(maxsize=1)
def get_registry() -> Registry:
    """The process-wide registry of built-in and installed plugins (built once)."""
    pm, failures = make_plugin_manager()
    return build_registry(pm, failures)
