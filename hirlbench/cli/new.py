"""`hirlbench new teacher|learner|task|metric NAME --out DIR`: a plugin package to start from."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from hirlbench.plugin.scaffold import KINDS, write_scaffold
from hirlbench.ui import console

NewKind = Enum("NewKind", {k: k for k in KINDS}, type=str)  # type: ignore[misc]


def new(
    kind: NewKind = typer.Argument(..., help="What the plugin adds: teacher, learner, task or metric."),
    name: str = typer.Argument(..., help="Its snake_case name (also the package and entry-point name)."),
    out: Path = typer.Option(None, "--out", help="Folder to write (new or empty; default: ./hirlbench-NAME)."),
) -> None:
    """Write a pip-installable plugin package: entry point, docstring'd skeleton and a passing test.

    Then: `pip install -e DIR`, `pytest DIR`, `hirlbench check NAME`. Exit code 2: a bad name
    or an output folder that is a file or not empty (nothing is written).
    """
    folder = out if out is not None else Path(f"hirlbench-{name.replace('_', '-')}")
    files = write_scaffold(kind.value, name, folder)
    console.print(f"wrote {len(files)} files to {folder}:", highlight=False)
    for f in files:
        console.print(f"  {f}", highlight=False)
    console.print(f"next: pip install -e {folder} && pytest {folder} && hirlbench check {name}", highlight=False)
