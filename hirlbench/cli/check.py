"""`hirlbench check PATH_OR_NAME`: run hirlbench's contract checkers on an installed plugin.

The argument is a plugin's folder (one with a ``pyproject.toml`` declaring entry points in the
group ``hirlbench``), a plugin's name (as ``hirlbench plugins`` lists it) or the name of one
registered item (teacher, learner, task, metric or dataset). Each item goes through the checker
of its kind (:mod:`hirlbench.plugin.testing`), the same one a plugin's own tests call.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Optional

import typer

from hirlbench.cli.choices import Kind
from hirlbench.errors import HirlbenchError
from hirlbench.plugin.registry import KINDS, Registry
from hirlbench.ui import console, err_console, registry


class CheckTargetError(HirlbenchError):
    """What ``hirlbench check`` was pointed at names no installed plugin or registered item."""


def plugins_of_folder(folder: Path) -> list[str]:
    """The ``hirlbench`` entry-point names a plugin folder's ``pyproject.toml`` declares."""
    pyproject = folder / "pyproject.toml"
    if not pyproject.is_file():
        raise CheckTargetError(f"{folder} has no pyproject.toml, so it is not a plugin folder")
    try:
        data = tomllib.loads(pyproject.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CheckTargetError(f"{pyproject} is not valid TOML: {exc}") from None
    names = list(data.get("project", {}).get("entry-points", {}).get("hirlbench", {}))
    if not names:
        raise CheckTargetError(f"{pyproject} declares no entry point in [project.entry-points.hirlbench]")
    return names


def targets(reg: Registry, what: str, kind: str | None = None) -> list[tuple[str, object]]:
    """The (kind, spec) pairs ``what`` (a folder, a plugin name or an item name) stands for."""
    path = Path(what)
    named = what in reg.plugins or any(what in reg.names(k) for k in KINDS)
    # a folder is the plugin folder it names, unless it is not one and the name is a plugin's or an
    # item's (a scaffold's package subfolder has the plugin's name: `hirlbench check NAME` from the
    # package root means the plugin)
    if path.is_dir() and ((path / "pyproject.toml").is_file() or not named):
        plugins = plugins_of_folder(path)
        missing = [p for p in plugins if p not in reg.plugins]
        failed = [f for f in reg.failures if f.plugin in plugins]
        if failed:
            raise CheckTargetError(f"plugin {failed[0].plugin!r} failed to load ({failed[0].stage}): {failed[0].error}")
        if missing:
            raise CheckTargetError(
                f"plugin {missing[0]!r} of {path} is not installed; run `pip install {path}` first")
    elif what in reg.plugins:
        plugins = [what]
    else:
        plugins = []
    kinds = [kind] if kind else list(KINDS)
    if plugins:
        found = [(k, s) for k in kinds for s in reg.items(k) if s.plugin in plugins]
        if not found:
            raise CheckTargetError(f"plugin {', '.join(plugins)} registered no {kind or 'item'}")
        return found
    found = [(k, reg.get(k, what)) for k in kinds if what in reg.names(k)]
    if not found:
        raise CheckTargetError(
            f"{what!r} is neither a plugin folder, an installed plugin ({', '.join(reg.plugins)}) "
            f"nor a registered {kind[:-1] if kind else 'teacher, learner, task, metric or dataset'}")
    return found


def check(
    path_or_name: str = typer.Argument(..., help="A plugin folder, a plugin name or an item name."),
    kind: Optional[Kind] = typer.Option(None, "--kind", help="Check only items of this kind."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as one JSON array (an object per item)."),
) -> None:
    """Run the contract checker of its kind on every item of an installed plugin (or on one item).

    Exit code 0: every item keeps its contract; 1: some item does not (its row says how);
    2: the plugin or item is unknown.
    """
    from hirlbench.plugin.testing import CHECKS, ContractError

    reg = registry()
    rows = []
    for k, spec in targets(reg, path_or_name, kind.value if kind else None):
        try:
            CHECKS[k](spec)
            rows.append({"kind": k[:-1], "name": spec.name, "plugin": spec.plugin, "ok": True, "problem": ""})
        except ContractError as exc:
            rows.append({"kind": k[:-1], "name": spec.name, "plugin": spec.plugin, "ok": False, "problem": str(exc)})
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            mark = "[green]ok[/]" if r["ok"] else "[bold red]FAILED[/]"
            console.print(f"{mark} {r['kind']} {r['name']} ({r['plugin']}){': ' + r['problem'] if r['problem'] else ''}",
                          highlight=False, soft_wrap=True)
    failed = [r for r in rows if not r["ok"]]
    if failed:
        err_console.print(f"{len(failed)} of {len(rows)} item(s) break their contract", highlight=False)
        raise typer.Exit(1)
