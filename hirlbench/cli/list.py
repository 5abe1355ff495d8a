"""`hirlbench list`: the registered teachers, learners, tasks, metrics and datasets."""

from __future__ import annotations

import json
from typing import Optional

import typer
from rich.table import Table

from hirlbench.cli.choices import Kind
from hirlbench.plugin.params import param_table
from hirlbench.plugin.registry import KINDS
from hirlbench.ui import console, registry


def _describe(kind: str, spec) -> dict:
    row = {
        "kind": kind[:-1],
        "name": spec.name,
        "plugin": spec.plugin,
        "version": spec.version,
        "description": spec.description,
    }
    if kind in ("teachers", "learners"):
        row["family"] = spec.family
        row["params"] = dict(spec.params)
        row["parameters"] = param_table(spec)  # every declared parameter: type, default, range
    if kind == "learners":
        row["batched"] = spec.batch_factory is not None
    elif kind == "tasks":
        row["backends"] = list(spec.backends)
        row["batch_backends"] = list(spec.batch_backends)
        row["gym_id"] = spec.gym_id
        row["self_check"] = spec.check is not None
    elif kind == "metrics":
        row["metric_kind"] = spec.kind
        row["higher_is_better"] = spec.higher_is_better
    elif kind == "datasets":
        row["path"] = spec.path
        row["default"] = spec.default
    return row


def list_cmd(
    kind: Optional[Kind] = typer.Argument(None, help="One kind (default: all)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON list of objects."),
) -> None:
    """List the registered teachers, tasks, metrics and datasets, with the plugin of each."""
    reg = registry()
    kinds = [kind.value] if kind else list(KINDS)
    rows = [_describe(k, spec) for k in kinds for spec in reg.items(k)]
    if as_json:
        print(json.dumps(rows, indent=2, default=str))
        return
    for k in kinds:
        table = Table(title=k, title_justify="left", show_lines=False)
        for col in ("name", "plugin", "version", "description"):
            table.add_column(col, overflow="fold")
        for spec in reg.items(k):
            table.add_row(spec.name, spec.plugin, str(spec.version), spec.description)
        console.print(table)
