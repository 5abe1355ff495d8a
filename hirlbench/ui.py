"""Terminal output shared by the commands: consoles, one-sentence errors, progress bars."""

from __future__ import annotations

import contextlib
import os
import sys

import typer

from hirlbench.errors import HirlbenchError
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

def _console(stderr: bool = False) -> Console:
    # piped output (files, CI logs) gets room for the wide tables instead of rich's 80 columns
    probe = Console(stderr=stderr)
    return probe if probe.is_terminal else Console(stderr=stderr, width=160)


console = _console()
err_console = _console(stderr=True)


class UserError(HirlbenchError):
    """A mistake by the user (bad option, bad file): printed as one sentence, exit code 2."""


def fail(message: str, code: int = 2) -> None:
    """Print ``message`` as one error sentence and exit with ``code``."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def registry():
    """The plugin registry, with plugin failures printed as warnings on stderr."""
    from hirlbench.plugin.manager import get_registry

    reg = get_registry()
    for f in reg.failures:
        err_console.print(
            f"[yellow]warning:[/] plugin {f.plugin!r} failed at {f.stage}: {f.error}",
            highlight=False,
            soft_wrap=True,
        )
    return reg


def progress(transient: bool = False) -> Progress:
    """A rich progress bar on stderr (description, bar, n/N, elapsed, remaining)."""
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=transient,
    )


@contextlib.contextmanager
def quiet_stdout():
    """Silence file descriptor 1 for the block (C libraries such as pybullet print there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@contextlib.contextmanager
def stdout_to_stderr(active: bool = True):
    """While the block runs, what is printed to stdout (Python's or a C library's, fd 1) goes to stderr.

    ``run --json`` wraps the run in it, so a plugin that prints cannot corrupt the JSON object
    printed on stdout afterwards. ``active=False``: a no-op.
    """
    if not active:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    old = sys.stdout
    try:
        os.dup2(2, 1)
        sys.stdout = sys.stderr
        yield
    finally:
        try:
            sys.stderr.flush()
        finally:
            sys.stdout = old
            os.dup2(saved, 1)
            os.close(saved)
