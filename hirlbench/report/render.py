"""The leaderboard's tables as text: Markdown, CSV, JSON, sortable HTML, and the terminal's."""

from __future__ import annotations

import csv
import html
import io
import json
from typing import Any, Sequence


from hirlbench.report.grouping import HUMAN, default_registry
from hirlbench.run.coverage import no_human_reference
# (header, column, how, digits): how is text | int | ci | num | p
IDENTITY_COLUMNS: tuple[tuple[str, str, str, int], ...] = (
    ("#", "rank_range", "text", 0),
    ("teacher", "teacher", "teacher", 0),
    ("family", "family", "text", 0),
    ("decision", "decision", "text", 0),
    ("n", "n_sessions", "int", 0),
)
RANK_COLUMNS: tuple[tuple[str, str, str, int], ...] = (
    ("of ceiling", "realism_share_of_ceiling", "num", 2),
    ("p rank", "p_rank", "num", 2),
)
#: the held-out likelihood of people's decisions (hirlbench.run.likelihood), after the realism columns
LIKELIHOOD_COLUMNS: tuple[tuple[str, str, str, int], ...] = (("decision NLL", "decision_nll", "num", 3),
                                                              ("valence NLL", "valence_nll", "num", 3))
DASH = "—"
LEARNER_COLUMN = ("learner", "learner", "text", 0)
#: the identifying columns the terminal table keeps
_TERMINAL_IDENTITY = ("rank_range", "teacher", "learner", "n_sessions")


def _metric_column(m: Any, how: str) -> tuple[str, str, str, int]:
    return (m.label, m.column_name, how, m.digits)


def display_columns(rows: Sequence[dict], registry: Any = None) -> tuple[tuple[str, str, str, int], ...]:
    """The tables' columns: identity, the realism score and its rank columns, then every metric with
    a ``label`` in registration order (downstream, predictive), then the teacher-vs-human p-values;
    the learner after the teacher when the records name learners."""
    registry = default_registry(registry)
    score = registry.headline("realism")
    down = [_metric_column(m, "ci") for m in registry.metrics_of("downstream") if m.label]
    pred = [_metric_column(m, "num") for m in registry.metrics_of("predictive") if m.label]
    tests = [(m.test_label or f"p {m.label or m.name}", f"p_{m.name}", "p", 3)
             for m in registry.metrics_of("downstream") if m.human_test]
    identity = IDENTITY_COLUMNS
    if any("learner" in row for row in rows):
        identity = identity[:2] + (LEARNER_COLUMN,) + identity[2:]
    real = [_metric_column(m, "num") for m in registry.metrics_of("realism") if m.label and m.name != score.name]
    return (*identity, _metric_column(score, "ci"), *RANK_COLUMNS, *real, *LIKELIHOOD_COLUMNS, *down, *pred, *tests)


def terminal_columns(rows: Sequence[dict], registry: Any = None) -> list[tuple[str, str, str, int]]:
    """The terminal table's columns: a few identifying ones and the metrics declared ``terminal``;
    an interval only for the headline (realism), to fit a 100-column terminal (leaderboard.md and
    .html show every interval)."""
    registry = default_registry(registry)
    shown = {m.column_name for m in registry.metrics_of("realism", "downstream", "predictive") if m.terminal}
    with_ci = {registry.headline("realism").column_name}
    return [
        (header, column, "num" if how == "ci" and column not in with_ci else how, digits)
        for header, column, how, digits in display_columns(rows, registry)
        if column in shown or column in _TERMINAL_IDENTITY
    ]




def _version(row: dict) -> str:
    """`` v2`` for a recorded teacher version, '' when the record has none."""
    version = row.get("teacher_version")
    params = f" {row['teacher_params']}" if row.get("teacher_params") else ""  # two settings of one teacher
    return (f" v{version}" if version is not None else "") + params


def format_cell(row: dict, column: str, how: str, digits: int, compact: bool = False) -> str:
    """One table cell as text: ``0.83 [0.70, 0.93]`` for intervals (``compact``, for terminals:
    ``0.83 [.70,.93]``), ``<0.001`` for small p, — if undefined."""
    value = row.get(column)
    if how == "teacher":
        name = HUMAN if row.get("family") == HUMAN else f"{value}{_version(row)}"
        return f"{name} ({row['reference']})" if row.get("reference") else name
    if value is None or value == "":
        return DASH
    if how in ("text", "int"):
        return str(value)
    if how == "p":
        return "<0.001" if value < 0.001 else f"{value:.{digits}f}"
    text = f"{value:.{digits}f}"
    low, high = row.get(f"{column}_ci_low"), row.get(f"{column}_ci_high")
    if how == "ci" and low is not None and high is not None:
        if compact:
            bounds = [f"{b:.{digits}f}" for b in (low, high)]
            text += " [" + ",".join(b[1:] if b.startswith("0.") else b.replace("-0.", "-.", 1) for b in bounds) + "]"
        else:
            text += f" [{low:.{digits}f}, {high:.{digits}f}]"
    return text


def _sections(rows: Sequence[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for row in rows:
        out.setdefault(row["section"], []).append(row)
    return out


def _caption(rows: Sequence[dict]) -> str:
    if not rows:
        return "No session records yet."
    first = rows[0]
    return (
        f"Intervals: 95 % percentile bootstrap (seed {first.get('bootstrap_seed')}, "
        f"{first.get('bootstrap_resamples')} resamples; realism: sessions resampled on both sides, "
        f"{first.get('realism_resamples')} resamples, interval centred on the estimate). Ranked by realism score within each table; "
        "# is the 95 % bootstrap range of the rank (p rank: how often the point rank holds). The human row is the "
        "reference; its realism is the ceiling: people against other people at a teacher's sample sizes. "
        "Of ceiling: realism / ceiling. A generator row (synthetic data only) is the data's own generating process, "
        "unranked. p: teacher vs human, Fisher's exact "
        "test (success) and two-sided Mann–Whitney U (time and attempts over Done sessions, "
        "interventions over all sessions)."
    )


def render_markdown(rows: Sequence[dict], registry: Any = None) -> str:
    """GitHub-readable Markdown: one table per section."""
    out = [
        "# hirlbench leaderboard",
        "",
        "Generated from run records by `hirlbench leaderboard`; do not edit by hand. "
        "Columns and ranking: docs/metrics-and-leaderboard.md.",
        "",
        _caption(rows),
    ]
    display = display_columns(rows, registry)
    for section, members in _sections(rows).items():
        out += ["", f"## {md_text(section)}", ""]
        if note := no_human_reference(members):
            out += [f"*{md_text(note)}*", ""]
        out.append("| " + " | ".join(h for h, *_ in display) + " |")
        out.append("|" + "|".join("---:" if how in ("int", "ci", "num", "p") else ":---" for _, _, how, _ in display) + "|")
        for row in members:
            cells = [format_cell(row, c, how, d) for _, c, how, d in display]
            if row.get("family") == HUMAN:
                cells[1] = "**human** (ceiling)"
            else:
                cells[1] = f"`{row['teacher']}`{_version(row)}"
                if row.get("reference"):
                    cells[1] += f" ({row['reference']})"
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def render_csv(rows: Sequence[dict]) -> str:
    """Every column of every row; empty where undefined."""
    if not rows:
        return ""
    buf = io.StringIO()
    columns = list(rows[0])
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if row.get(c) is None else row.get(c) for c in columns])
    return buf.getvalue()


def render_json(rows: Sequence[dict]) -> str:
    """The rows as a JSON list (null where undefined)."""
    return json.dumps(list(rows), indent=2, allow_nan=False, ensure_ascii=False) + "\n"


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2rem; color: #222; }
h1 { font-size: 1.5rem; } h2 { font-size: 1.15rem; margin-top: 2rem; }
p.note { max-width: 60rem; color: #555; font-size: 0.9rem; }
table { border-collapse: collapse; font-size: 0.85rem; }
th, td { padding: 0.3rem 0.55rem; border-bottom: 1px solid #ddd; white-space: nowrap; }
th { background: #f3f3f3; cursor: pointer; user-select: none; text-align: left; }
th[data-order="asc"]::after { content: " \\25B2"; } th[data-order="desc"]::after { content: " \\25BC"; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
tbody tr:hover { background: #f8f8ff; }
tfoot td { font-style: italic; background: #fafafa; border-top: 2px solid #bbb; }
"""

# Sorts a table's body by the clicked column (numbers numerically, blanks last); the human
# reference sits in <tfoot> and stays put.
_JS = """
document.querySelectorAll("table.lb").forEach(function (table) {
  var heads = table.querySelectorAll("thead th");
  heads.forEach(function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("data-order") !== "asc";
      heads.forEach(function (h) { h.removeAttribute("data-order"); });
      th.setAttribute("data-order", asc ? "asc" : "desc");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col].getAttribute("data-v"), y = b.cells[col].getAttribute("data-v");
        if (x === "" || y === "") { return (x === "") - (y === ""); }
        var nx = parseFloat(x), ny = parseFloat(y);
        var c = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _one_line(source: str) -> str:
    """``source`` (CSS, or JS whose statements all end in ``;`` or braces, no ``//`` comments) on one line.

    The page inlines its style and script; on one line, the published pages do not repeat this
    module's source (or each other) line for line, and they differ from each other only where
    their tables do.
    """
    return " ".join(line.strip() for line in source.strip().splitlines())


def _html_columns(rows: Sequence[dict], registry: Any = None) -> list[tuple[str, str, str, int]]:
    """The tables' columns, then every realism component (CSV and JSON have them too)."""
    registry = default_registry(registry)
    score = registry.headline("realism").name
    extra = sorted(m.name for m in registry.metrics_of("realism") if m.name != score and m.name in (rows[0] if rows else {}))
    return list(display_columns(rows, registry)) + [(c.replace("_", " "), c, "num", 3) for c in extra]


def render_html(rows: Sequence[dict], appendix: str = "", registry: Any = None) -> str:
    """A single static page (inline CSS and JS, nothing fetched): one sortable table per section, then ``appendix``."""
    columns = _html_columns(rows, registry)
    esc = html.escape
    out = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>hirlbench leaderboard</title>",
        f"<style>{_one_line(_CSS)}</style></head><body>",
        "<h1>hirlbench leaderboard</h1>",
        f'<p class="note">{esc(_caption(rows))} Click a column header to sort.</p>',
    ]
    for section, members in _sections(rows).items():
        out.append(f"<h2>{esc(section)}</h2>")
        if note := no_human_reference(members):
            out.append(f'<p class="note">{esc(note)}</p>')
        out.append('<table class="lb"><thead><tr>' + "".join(f"<th>{esc(h)}</th>" for h, *_ in columns) + "</tr></thead>")
        body, foot = [], []
        for row in members:
            cells = []
            for _, c, how, d in columns:
                value = row.get(c)
                sort_value = "" if value is None else str(value)
                cls = ' class="n"' if how in ("int", "ci", "num", "p") else ""
                cells.append(f'<td{cls} data-v="{esc(sort_value)}">{esc(format_cell(row, c, how, d))}</td>')
            (foot if row.get("family") == HUMAN else body).append("<tr>" + "".join(cells) + "</tr>")
        out.append("<tbody>" + "".join(body) + "</tbody>")
        if foot:
            out.append("<tfoot>" + "".join(foot) + "</tfoot>")
        out.append("</table>")
    if appendix:
        out.append(appendix.rstrip("\n"))
    out += [f"<script>{_one_line(_JS)}</script>", "</body></html>"]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- terminal

def print_tables(rows: Sequence[dict], console: Any, registry: Any = None) -> None:
    """Print the downstream table of every section as a rich table (intervals for the ranking
    metrics), compact enough for a 100-column terminal: numbers and intervals never wrap, the
    learner column is left out of a section taught to one learner (its title names it)."""
    from rich import box
    from rich.table import Table
    from rich.text import Text

    display = terminal_columns(rows, registry)
    for section, members in _sections(rows).items():
        learners = {r.get("learner") for r in members if r.get("family") != HUMAN}
        shown = [d for d in display if not (d[1] == "learner" and len(learners) <= 1)]
        title = f"{section}" + (f", learner {next(iter(learners))}" if len(learners) == 1 else "")
        note = no_human_reference(members)
        table = Table(title=f"{title}: {note}" if note else f"{title}: teachers ranked by realism (human = reference, realism = ceiling)",
                      title_justify="left", box=box.SIMPLE_HEAD, padding=(0, 0), pad_edge=False)
        numeric = [how in ("int", "ci", "num", "p") or column == "rank_range" for _, column, how, _ in shown]
        cells = [[format_cell(row, column, how, digits, compact=number)
                  for (_, column, how, digits), number in zip(shown, numeric)] for row in members]
        for k, ((header, _, _, _), number) in enumerate(zip(shown, numeric)):
            widest = max((len(r[k]) for r in cells), default=1)  # a number or interval is never broken
            word = min(max((len(w) for w in header.split()), default=1), 8)  # longer header words fold
            width = max(widest, word) if number else min(max(widest, word), 14)
            table.add_column(header, justify="right" if number else "left", overflow="fold",
                             min_width=width if number else None, max_width=width)
        for row, texts in zip(members, cells):
            table.add_row(*(Text(t, no_wrap=True) if number else t for t, number in zip(texts, numeric)),
                          style="italic dim" if row.get("family") == HUMAN else None)
        console.print(table)


def md_text(text: Any) -> str:
    """``text`` safe in Markdown prose: ``<``, ``>`` and ``&`` as entities (a dataset folder named
    ``<b>x</b>`` is shown, not rendered), as ``leaderboard.html`` escapes it."""
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def render_failed_markdown(failed: Sequence[dict]) -> str:
    """A Markdown section listing the failed teachers ('' when none failed)."""
    if not failed:
        return ""
    lines = ["", "## Failed teachers", "", "| teacher | task | plugin | failed sessions | reason |", "|:---|:---|:---|---:|:---|"]
    for f in failed:
        version = f" v{f['teacher_version']}" if f.get("teacher_version") is not None else ""
        reason = md_text(f.get("reason") or "").replace("|", "\\|")
        lines.append(f"| `{f['teacher']}`{version} | {f['task']} | {f['plugin']} | {f['n_failed_sessions']} | {reason} |")
    return "\n".join(lines) + "\n"
