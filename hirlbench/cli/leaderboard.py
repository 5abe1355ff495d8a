"""`hirlbench leaderboard`: rebuild the leaderboard and figures from a run folder's records."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from hirlbench.ui import console, fail


def leaderboard(
    records_dir: Path = typer.Argument(Path("hirlbench-results"), help="A run folder with records.jsonl."),
    out: Optional[Path] = typer.Option(None, "--out", help="Where to write the leaderboard (default: the run folder)."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="Bootstrap seed (default: the run's --seed, read from its records)."),
    as_json: bool = typer.Option(False, "--json", help="Print the files written and the leaderboard rows as one JSON object."),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1,
                                       help="Worker processes for the realism test's fits (default: every core, at most 8; the same bytes for any number)."),
) -> None:
    """Rebuild leaderboard.md/csv/json/html and the figures from the records alone."""
    from hirlbench.cli.run import leaderboard_report
    from hirlbench.report.leaderboard import build_leaderboard, gather_records, print_tables, stream_records

    try:
        gathered = gather_records(stream_records(records_dir), steps=records_dir)  # read (and checked) before anything is written
    except ValueError as exc:
        fail(str(exc))
    if not gathered.n_records:
        fail(f"no records in {str(records_dir)!r}; run `hirlbench run` first")
    from hirlbench.run.config import RunConfigError, default_jobs
    from hirlbench.run.outdir import FolderLock, check_output_folder, claim

    try:
        n_jobs = default_jobs() if jobs is None else jobs
    except RunConfigError as exc:
        fail(str(exc))
    target = check_output_folder(out or records_dir, what="--out" if out else "run folder")
    with FolderLock(target):
        claim(target)
        result = build_leaderboard(gathered, target, seed=gathered.seed or 0 if seed is None else seed, n_jobs=n_jobs)
    if as_json:
        print(json.dumps(leaderboard_report(result), indent=2))
        return
    print_tables(result["rows"], console)
    console.print(f"leaderboard and figures written to {target}/", highlight=False)
