"""The leaderboard's figures: Fig. 4 (metric panels per task) and Fig. 5 (cumulative interventions)."""

from __future__ import annotations

import io
import math
import re
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hirlbench.run.records import atomic_write_bytes
from hirlbench.report.grouping import FIG5_GRID, HUMAN, MAX_FIGURE_TEACHERS, Group, default_registry
from hirlbench.report.scoring import section_order
def _figure_scope(groups: list[Group]) -> list[Group]:
    """The groups the figures show: the most common dataset, each task's highest version."""
    if not groups:
        return []
    counts = Counter(g.dataset_sha256 for g in groups for _ in g.sessions)
    dataset = min(counts, key=lambda sha: (-counts[sha], sha))
    scoped = [g for g in groups if g.dataset_sha256 == dataset]
    latest = {}
    for g in scoped:
        latest[g.task] = max(latest.get(g.task, g.task_version or 0), g.task_version or 0)
    return [g for g in scoped if (g.task_version or 0) == latest[g.task]]


def select_series(
    groups: list[Group], teachers: Sequence[str] | None = None, max_teachers: int = MAX_FIGURE_TEACHERS,
    registry: Any = None,
) -> list[tuple]:
    """The teachers the figures plot beside the humans, as ``Group.series`` tuples.

    ``teachers`` given: every series (version, decision, backend) of those names, in that order.
    Otherwise the learned teachers (all teachers when none is learned), best mean realism over the
    tasks first, at most ``max_teachers`` of them.
    """
    realism = default_registry(registry).headline("realism").column_name
    by_series: dict[tuple, list[Group]] = defaultdict(list)
    for g in groups:
        by_series[g.series].append(g)

    def order(series: tuple) -> tuple:
        values = [g.row[realism] for g in by_series[series] if g.row and g.row.get(realism) is not None]
        return (-sum(values) / len(values) if values else math.inf, str(series))

    if teachers:
        wanted = list(dict.fromkeys(teachers))
        return sorted((s for s in by_series if s[0] in wanted), key=lambda s: (wanted.index(s[0]), order(s)))
    pool = [s for s in by_series if by_series[s][0].family == "learned"] or list(by_series)
    return sorted(pool, key=order)[:max_teachers]


def _label(series: tuple, all_series: list[tuple]) -> str:
    name, version, decision, backend, learner = series
    label = f"{name} v{version}"
    if decision not in ("", "argmax", "scripted", None):
        label += f" ({decision})"
    if len({s[3] for s in all_series}) > 1:
        label += f" [{backend}]"
    if learner is not None:
        label += f" → {learner}"
    return label


def _savefig(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    atomic_write_bytes(path, buf.getvalue())


_HUMAN_COLOR = "#404040"


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def plot_fig4(groups: list[Group], series: list[tuple], path: str | Path, registry: Any = None) -> Path:
    """The paper's Fig. 4: one panel per metric that declares a ``figure`` (the built-ins: (a) success
    Done/Time, (b) time to completion (Done), (c) demonstrations, (d) feedback per session); each
    selected teacher beside the humans, per task, error bars = CI."""
    from matplotlib.figure import Figure

    path = Path(path)
    metrics = [m for m in default_registry(registry).metrics_of("downstream") if m.figure]
    tasks = sorted({g.task for g in groups})
    teacher_rows = {(g.task, g.series): g.row for g in groups}
    humans: dict[str, dict | None] = {}
    for g in sorted(groups, key=section_order):
        humans.setdefault(g.task, g.human_row)

    entries = [(HUMAN, "human", _HUMAN_COLOR)] + [
        (s, _label(s, series), c) for s, c in zip(series, _colors(len(series)))
    ]
    n_rows = max(1, math.ceil(len(metrics) / 2))
    fig = Figure(figsize=(max(8.0, 2.2 * len(tasks) + 4.0), 3.75 * n_rows), layout="constrained")
    axes = list(fig.subplots(n_rows, 2, squeeze=False).flat)
    panels = [
        (ax, m.column_name, f"({chr(ord('a') + i)}) {_PANEL_LETTER.sub('', m.figure[0], count=1)}", m.figure[1], m.binary)
        for i, (ax, m) in enumerate(zip(axes, metrics))
    ]
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    width = 0.8 / len(entries)
    x = np.arange(len(tasks))
    for ax, column, title, ylabel, binary in panels:
        for k, (key, label, color) in enumerate(entries):
            pos = x - 0.4 + width * (k + 0.5)
            cells = [humans.get(t) if key == HUMAN else teacher_rows.get((t, key)) for t in tasks]
            est, lo, hi = (np.array([_get(c, column + suffix) for c in cells], dtype=float)
                           for suffix in ("", "_ci_low", "_ci_high"))
            yerr = np.vstack([np.clip(est - lo, 0, None), np.clip(hi - est, 0, None)])
            yerr = np.where(np.isnan(yerr), 0.0, yerr)
            ax.bar(pos, est, width, color=color, label=label, yerr=yerr, capsize=2, ecolor="black")
            if binary:  # a share of sessions: the rest (Time) stacked above
                ax.bar(pos, 1.0 - est, width, bottom=est, color=color, alpha=0.3, hatch="//", edgecolor="white")
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_ylabel(ylabel)
        ax.set_xticks(x, tasks)
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        if binary:
            ax.set_ylim(0, 1.05)
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=l) for _, l, c in entries]
    handles += [Patch(facecolor="grey", label="Done"), Patch(facecolor="grey", alpha=0.3, hatch="//", label="Time")]
    fig.legend(handles=handles, loc="outside lower center", ncols=legend_columns([h.get_label() for h in handles],
               fig.get_figwidth()), fontsize=8, frameon=False)
    fig.suptitle("Simulated teachers vs human teachers (error bars: 95 % bootstrap CI)", fontsize=11)
    _savefig(fig, path)
    return path


#: a panel letter a metric's own figure title may start with ("(e) ..."): the figure numbers panels itself
_PANEL_LETTER = re.compile(r"^\s*\([a-z]\)\s*")


def legend_columns(labels: Sequence[str], width_in: float, fontsize: float = 8.0) -> int:
    """Legend columns that fit ``width_in`` inches: each as wide as the longest label plus its patch.

    (About 0.6 em per character; a column also holds the patch, its gap and the column spacing.)
    """
    longest = max((len(label) for label in labels), default=1)
    column_in = (0.6 * longest + 4.5) * fontsize / 72.0
    return max(1, min(len(labels), int(width_in // column_in)))


def _get(row: dict | None, column: str) -> float:
    value = None if row is None else row.get(column)
    return math.nan if value is None else float(value)


def cumulative_interventions(sessions: Sequence[dict], grid: np.ndarray) -> np.ndarray:
    """(sessions, grid) array: interventions (demonstration starts + feedback) up to each progress value."""
    out = np.zeros((len(sessions), grid.size))
    for i, s in enumerate(sessions):
        trace = s.get("trace") or {}
        events = np.sort(np.asarray(list(trace.get("demo_progress") or []) + list(trace.get("feedback_progress") or []), dtype=float))
        out[i] = np.searchsorted(events, grid, side="right")
    return out


def plot_fig5(groups: list[Group], series: list[tuple], path: str | Path, grid_points: int = FIG5_GRID) -> Path:
    """The paper's Fig. 5: cumulative mean interventions over normalised progress, mean ± sd, per task."""
    from matplotlib.figure import Figure

    path = Path(path)
    tasks = sorted({g.task for g in groups})
    grid = np.linspace(0.0, 1.0, grid_points)
    fig = Figure(figsize=(max(5.0, 4.2 * max(len(tasks), 1)), 3.9), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(len(tasks), 1), squeeze=False)[0])
    colors = dict(zip(series, _colors(len(series))))
    for ax, task in zip(axes, tasks):
        members = [g for g in groups if g.task == task]
        lines = [("human", _HUMAN_COLOR, members[0].human)] if members and members[0].human else []
        by_series = {g.series: g for g in members}
        lines += [(_label(s, series), colors[s], by_series[s].sessions) for s in series if s in by_series]
        for label, color, sessions in lines:
            curves = cumulative_interventions(sessions, grid)
            mean, sd = curves.mean(axis=0), curves.std(axis=0)
            ax.plot(grid, mean, color=color, label=f"{label} (n={len(sessions)})", linewidth=1.6)
            ax.fill_between(grid, mean - sd, mean + sd, color=color, alpha=0.15, linewidth=0)
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("normalised session progress")
        ax.set_xlim(0, 1)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        if lines:
            ax.legend(fontsize=7, frameon=False, loc="upper left")
        else:
            ax.text(0.5, 0.5, "no sessions", ha="center", va="center", transform=ax.transAxes)
    axes[0].set_ylabel("cumulative interventions")
    fig.suptitle("Cumulative mean interventions over normalised progress (shaded: ± 1 sd)", fontsize=11)
    _savefig(fig, path)
    return path
