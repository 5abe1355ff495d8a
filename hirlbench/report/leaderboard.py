"""Leaderboards from run records alone: tables (md, csv, json, html), terminal tables, figures.

The work is split by stage: :mod:`~hirlbench.report.grouping` (records -> groups),
:mod:`~hirlbench.report.scoring` (groups -> rows), :mod:`~hirlbench.report.render` (rows -> text)
and :mod:`~hirlbench.report.figures`; this module puts them together (:func:`build_leaderboard`)
and is where callers import them from.

Session records are grouped by (teacher, teacher version, decision, task, task version, backend,
dataset): one row per group, never pooled across versions, backends or datasets. Each group is
compared with the ``human`` record of its task and dataset (every participant; runs cross-fit). Tables are
split into sections, one per (task, task version, backend, dataset), ranked by realism score
(descending) within a section, with the human reference as the last, unranked row. Metrics come
from the registry (``kind`` downstream and realism), so the core names the columns it lays out but
computes none of them itself. Columns, ranking and figures: docs/metrics-and-leaderboard.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Sequence

from hirlbench.report.figures import _figure_scope, plot_fig4, plot_fig5, select_series
from hirlbench.report.grouping import (
    HUMAN, Group, RunRecords, default_registry, failed_rows, gather_records, group_sessions, load_records,
    stream_records,
)
from hirlbench.report.render import (
    display_columns, format_cell, print_tables, render_csv, render_failed_markdown, render_html, render_json,
    render_markdown, terminal_columns,
)
from hirlbench.report.scoring import leaderboard_rows, score_groups
from hirlbench.run.records import atomic_write_text

__all__ = [
    "HUMAN", "Group", "RunRecords", "build_leaderboard", "display_columns", "failed_rows", "format_cell",
    "gather_records", "group_sessions", "leaderboard_rows", "load_records", "plot_fig4", "plot_fig5", "print_tables",
    "render_csv", "render_html", "render_json", "render_markdown", "score_groups", "select_series", "stream_records",
    "terminal_columns",
]


def build_leaderboard(
    records: Iterable[dict] | RunRecords,
    out_dir: str | Path,
    *,
    seed: int = 0,
    n_resamples: int = 2000,
    realism_resamples: int = 200,
    figure_teachers: Sequence[str] | None = None,
    registry: Any = None,
    n_jobs: int = 1,
) -> dict[str, Any]:
    """Write leaderboard.md/.csv/.json/.html, fig4.png and fig5.png to ``out_dir`` from ``records``
    (any iterable, read once: :func:`gather_records`; or what it gathered).

    Returns the path of each file under ``md``, ``csv``, ``json``, ``html``, ``fig4``, ``fig5``,
    the rows under ``rows`` (for :func:`print_tables`) and, as leaderboard.json holds them, under
    ``json_rows``. Same records and seed, same bytes, whatever ``n_jobs``: the worker processes
    metric plugins may use through joblib (``joblib.Parallel()`` without ``n_jobs`` picks them up;
    the conditional realism test fits its folds there).
    """
    out = Path(out_dir)
    registry = default_registry(registry)
    gathered = records if isinstance(records, RunRecords) else gather_records(records)
    groups = gathered.groups
    from joblib import parallel_config

    with parallel_config(n_jobs=max(1, int(n_jobs))):
        rows = score_groups(groups, seed=seed, n_resamples=n_resamples, realism_resamples=realism_resamples,
                            registry=registry)
    paths: dict[str, Any] = {
        "md": out / "leaderboard.md",
        "csv": out / "leaderboard.csv",
        "json": out / "leaderboard.json",
        "html": out / "leaderboard.html",
        "fig4": out / "fig4.png",
        "fig5": out / "fig5.png",
    }
    from hirlbench.report import learner_matrix

    failed = gathered.failed
    view = learner_matrix.learner_view(groups, seed=seed)
    atomic_write_text(paths["md"], render_markdown(rows, registry) + render_failed_markdown(failed)
                      + learner_matrix.render_markdown(view))
    atomic_write_text(paths["csv"], render_csv(rows))
    json_text = render_json([*rows, *failed, *view])
    atomic_write_text(paths["json"], json_text)
    atomic_write_text(paths["html"], render_html(rows, learner_matrix.render_html(view), registry))
    scope = _figure_scope(groups)
    series = select_series(scope, figure_teachers, registry=registry)
    plot_fig4(scope, series, paths["fig4"], registry)
    plot_fig5(scope, series, paths["fig5"])
    paths["rows"] = rows
    paths["learner_view"] = view
    paths["json_rows"] = json.loads(json_text)  # the rows exactly as leaderboard.json holds them
    return paths
