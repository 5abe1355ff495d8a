"""`hirlbench plugins`: every plugin, its version, what it registered, and any load error."""

from __future__ import annotations

import importlib.metadata
import json

import typer
from rich.table import Table

from hirlbench.ui import console, registry


def plugin_rows() -> list[dict]:
    """One dict per plugin (loaded or failed): name, distribution, version, registered items, errors."""
    from hirlbench import __version__
    from hirlbench.plugin.manager import DEFAULT_PLUGINS, ENTRY_POINT_GROUP
    from hirlbench.plugin.registry import KINDS

    reg = registry()
    dists = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        dists[ep.name] = (dist.name, dist.version) if dist is not None else (None, None)
    names = list(dict.fromkeys([*reg.plugins, *(f.plugin for f in reg.failures)]))
    rows = []
    for name in names:
        built_in = name in DEFAULT_PLUGINS
        dist, version = ("hirlbench", __version__) if built_in else dists.get(name, (None, None))
        registered = {k: [s.name for s in reg.items(k) if s.plugin == name] for k in KINDS}
        rows.append({
            "plugin": name,
            "built_in": built_in,
            "distribution": dist,
            "version": version,
            "registered": {k: v for k, v in registered.items() if v},
            "errors": [{"stage": f.stage, "error": f.error} for f in reg.failures if f.plugin == name],
        })
    return rows


def plugins_cmd(as_json: bool = typer.Option(False, "--json", help="Print a JSON list of objects.")) -> None:
    """List every plugin with its version, what it registered and any load error."""
    rows = plugin_rows()
    if as_json:
        print(json.dumps(rows, indent=2))
        return
    table = Table(title="plugins", title_justify="left")
    for col in ("plugin", "distribution", "version", "registered", "errors"):
        table.add_column(col, overflow="fold")
    for r in rows:
        table.add_row(
            r["plugin"], str(r["distribution"] or "—"), str(r["version"] or "—"),
            "; ".join(f"{k}: {len(v)}" for k, v in r["registered"].items()) or "—",
            "; ".join(f"{e['stage']}: {e['error']}" for e in r["errors"]) or "",
        )
    console.print(table)

