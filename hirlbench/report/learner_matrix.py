"""The teacher × learner matrix: does evaluating with an oracle change which learner looks best?

For every section (task, task version, backend, dataset) of a leaderboard whose records name
their learners: each learner's success rate, time to completion (Done sessions) and greedy
success under each teacher (the leaderboard rows' values and 95 % intervals), and the learners'
ranking under the reference teacher (``oracle``) beside their ranking under the *realistic*
teachers (by default every learned teacher: models fitted on human teaching data).

The ranking score is what a learner *learned*: its mean **greedy success** after the session (the
success rate of its greedy policy with no teacher, ``metrics.greedy_success``; higher is better),
ties broken by its mean **greedy path ratio** (greedy path length / optimal over its successful
greedy episodes; lower is better) and then by its mean **time to success** (the time to completion
of a Done session, the whole session time of a Time session). Time to success is reported beside
it, not ranked on: under the oracle every learner finishes in 20-45 s because the demonstrations
do the teaching, while what the learners kept differs. Under the realistic teachers each measure
is averaged over them (each teacher × decision mode weighted equally). Agreement of the two
rankings is Kendall's τ-b over the learners' mean greedy success, with a 95 % percentile bootstrap
interval: every (teacher, learner) cell's sessions are resampled with replacement (stratified;
fixed seed), the scores and τ recomputed.
Computed from records alone, like the rest of the leaderboard.
"""

from __future__ import annotations

import html
import math
from collections import defaultdict
from typing import Any, Sequence

import numpy as np

REFERENCE_TEACHER = "oracle"
N_RESAMPLES = 1000
#: the cell values the matrix shows: (leaderboard column, header, digits)
CELL_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("success_rate", "success", 2),
    ("time_to_completion", "time to completion (s)", 1),
    ("greedy_success", "greedy success", 2),
)


def _teacher_label(g: Any) -> str:
    return g.teacher if g.decision in ("", "argmax", "scripted", None) else f"{g.teacher} ({g.decision})"


def _is_realistic(g: Any) -> bool:
    return g.family == "learned"


def time_to_success(metrics: dict) -> float:
    """Time to completion of a Done session, the session's whole time of a Time session."""
    if metrics.get("success") and metrics.get("time_to_completion") is not None:
        return float(metrics["time_to_completion"])
    return float(metrics.get("session_time") or 0.0)


#: the per-session measures the ranking reads: (name, higher is better)
MEASURES: tuple[tuple[str, bool], ...] = (("greedy_success", True), ("greedy_path_ratio", False),
                                          ("time_to_success", False))


def _measures(g: Any) -> np.ndarray:
    """(sessions, 3): greedy success, greedy path ratio (NaN: no greedy success), time to success."""
    rows = []
    for r in g.sessions:
        m = r.get("metrics") or {}
        ratio = m.get("greedy_path_ratio")
        rows.append((float(m.get("greedy_success") or 0.0), np.nan if ratio is None else float(ratio),
                     time_to_success(m)))
    return np.array(rows, dtype=float).reshape(-1, len(MEASURES))


def kendall_tau(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Kendall's τ-b of two score vectors over the same items (None when undefined: < 2 items or all tied)."""
    from scipy.stats import kendalltau

    if len(x) < 2:
        return None
    tau = kendalltau(x, y).statistic
    return None if tau is None or math.isnan(tau) else float(tau)


def _mean(values: np.ndarray) -> float:
    """The mean of the defined values (NaN when none is)."""
    values = values[~np.isnan(values)]
    return float(values.mean()) if len(values) else math.nan


def _ranks(scores: dict[str, tuple[float, float, float]]) -> dict[str, int]:
    """1 = best: highest greedy success, then lowest path ratio (undefined last), then shortest time; ties share the better rank."""
    def order(v: tuple[float, float, float]) -> tuple[float, float, float]:
        return (-v[0], math.inf if math.isnan(v[1]) else v[1], v[2])

    ordered = sorted(order(v) for v in scores.values())
    return {k: 1 + ordered.index(order(v)) for k, v in scores.items()}


def _scores(cells: dict[tuple[str, str], np.ndarray], learners: list[str], oracle: str, realistic: list[str]):
    """Per learner, the three measures' means under the reference and (averaged over them) under the realistic teachers."""
    def means(cell: np.ndarray) -> np.ndarray:
        return np.array([_mean(cell[:, k]) for k in range(len(MEASURES))])

    ref = {lr: tuple(means(cells[(oracle, lr)]).tolist()) for lr in learners}
    real = {}
    for lr in learners:
        per = np.array([means(cells[(t, lr)]) for t in realistic])
        real[lr] = tuple(_mean(per[:, k]) for k in range(len(MEASURES)))
    return ref, real


def ranking(groups: Sequence[Any], *, seed: int = 0, n_resamples: int = N_RESAMPLES,
            reference: str = REFERENCE_TEACHER) -> dict[str, Any] | None:
    """The learners' ranking under ``reference`` vs under the realistic teachers of one section (None if it cannot be formed)."""
    cells: dict[tuple[str, str], np.ndarray] = {}
    for g in groups:
        if g.learner is not None and g.sessions:
            cells[(_teacher_label(g), g.learner)] = _measures(g)
    learners = sorted({lr for _, lr in cells})
    realistic = sorted({_teacher_label(g) for g in groups if _is_realistic(g)})
    realistic = [t for t in realistic if all((t, lr) in cells for lr in learners)]
    if len(learners) < 2 or not realistic or not all((reference, lr) in cells for lr in learners):
        return None
    ref, real = _scores(cells, learners, reference, realistic)

    def tau_of(a: dict, b: dict) -> float | None:
        return kendall_tau([a[lr][0] for lr in learners], [b[lr][0] for lr in learners])

    tau = tau_of(ref, real)
    rng = np.random.default_rng(seed)
    taus = []
    for _ in range(n_resamples):
        boot = {k: v[rng.integers(0, len(v), len(v))] for k, v in cells.items()}
        t = tau_of(*_scores(boot, learners, reference, realistic))
        if t is not None:
            taus.append(t)
    low, high = (float(np.percentile(taus, 2.5)), float(np.percentile(taus, 97.5))) if taus else (None, None)
    ref_rank, real_rank = _ranks(ref), _ranks(real)

    def column(scores: dict, k: int) -> dict[str, float | None]:
        return {lr: None if math.isnan(scores[lr][k]) else scores[lr][k] for lr in learners}

    out: dict[str, Any] = {
        "reference_teacher": reference,
        "realistic_teachers": realistic,
        "learners": learners,
        "score": "mean greedy success after the session (higher is better; ties: greedy path ratio, then time to success)",
    }
    for k, (name, _) in enumerate(MEASURES):
        out[f"reference_{name}"] = column(ref, k)
        out[f"realistic_{name}"] = column(real, k)
    out.update({
        "reference_rank": ref_rank,
        "realistic_rank": real_rank,
        "best_under_reference": min(learners, key=lambda lr: (ref_rank[lr], lr)),
        "best_under_realistic": min(learners, key=lambda lr: (real_rank[lr], lr)),
        "kendall_tau": tau,
        "tau_ci_low": low,
        "tau_ci_high": high,
        "bootstrap_seed": seed,
        "bootstrap_resamples": n_resamples,
        "resampled_tau_defined": len(taus),
    })
    return out


def learner_view(groups: Sequence[Any], *, seed: int = 0, n_resamples: int = N_RESAMPLES) -> list[dict[str, Any]]:
    """The matrix entries (``view="learner_matrix"``) and one ranking entry per section (``view="learner_ranking"``).

    ``groups`` are the leaderboard's groups with their rows scored (``Group.row``). Empty when no
    record names its learner.
    """
    sections: dict[str, list[Any]] = defaultdict(list)
    for g in groups:
        if g.learner is not None and g.row is not None:
            sections[g.section].append(g)
    out: list[dict[str, Any]] = []
    for section in sorted(sections):
        members = sorted(sections[section], key=lambda g: (_teacher_label(g), g.learner))
        for g in members:
            entry = {"view": "learner_matrix", "section": section, "task": g.task, "teacher": g.teacher,
                     "teacher_version": g.teacher_version, "decision": g.decision, "family": g.family,
                     "learner": g.learner, "learner_version": g.learner_version, "n_sessions": len(g.sessions)}
            for column, _, _ in CELL_COLUMNS:
                for suffix in ("", "_ci_low", "_ci_high"):
                    entry[column + suffix] = g.row.get(column + suffix)
            out.append(entry)
        rank = ranking(members, seed=seed, n_resamples=n_resamples)
        if rank is not None:
            out.append({"view": "learner_ranking", "section": section, "task": members[0].task, **rank})
    return out


def _fmt(value: Any, digits: int) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _cell(entry: dict | None) -> str:
    if entry is None:
        return "—"
    return " / ".join(_fmt(entry.get(c), d) for c, _, d in CELL_COLUMNS)


def _tables(view: Sequence[dict]) -> list[tuple[str, list[str], list[list[str]], dict | None]]:
    """(section, header, rows, ranking) per section: learners as rows, teachers as columns."""
    by_section: dict[str, list[dict]] = defaultdict(list)
    rankings: dict[str, dict] = {}
    for e in view:
        if e["view"] == "learner_matrix":
            by_section[e["section"]].append(e)
        else:
            rankings[e["section"]] = e
    out = []
    for section, entries in by_section.items():
        teachers = sorted({_label(e) for e in entries})
        learners = sorted({e["learner"] for e in entries})
        at = {(_label(e), e["learner"]): e for e in entries}
        rows = [[f"`{lr}`"] + [_cell(at.get((t, lr))) for t in teachers] for lr in learners]
        out.append((section, ["learner"] + teachers, rows, rankings.get(section)))
    return out


def _label(e: dict) -> str:
    d = e.get("decision")
    return e["teacher"] if d in ("", "argmax", "scripted", None) else f"{e['teacher']} ({d})"


def _ranking_lines(r: dict) -> list[str]:
    tau = "—" if r["kendall_tau"] is None else f"{r['kendall_tau']:.2f}"
    ci = "" if r["tau_ci_low"] is None else f" [{r['tau_ci_low']:.2f}, {r['tau_ci_high']:.2f}]"

    def cell(side: str, lr: str) -> str:
        ratio = r[f"{side}_greedy_path_ratio"][lr]
        return (f"{r[f'{side}_greedy_success'][lr]:.2f} ({r[f'{side}_rank'][lr]}) | "
                f"{'—' if ratio is None else f'{ratio:.2f}'} | {r[f'{side}_time_to_success'][lr]:.1f}")

    return [
        "| learner | greedy success under `" + r["reference_teacher"] + "` (rank) | path ratio | time to success, s "
        "| under realistic teachers (rank) | path ratio | time to success, s |",
        "|:---|---:|---:|---:|---:|---:|---:|",
        *[f"| `{lr}` | {cell('reference', lr)} | {cell('realistic', lr)} |" for lr in r["learners"]],
        "",
        f"Kendall's τ = {tau}{ci} (of greedy success; 95 % bootstrap, {r['bootstrap_resamples']} resamples); best under "
        f"`{r['reference_teacher']}`: `{r['best_under_reference']}`, under realistic teachers "
        f"({', '.join(r['realistic_teachers'])}): `{r['best_under_realistic']}`.",
    ]


def render_markdown(view: Sequence[dict]) -> str:
    """The learner view as Markdown sections (empty when there is none)."""
    if not view:
        return ""
    head = ", ".join(h for _, h, _ in CELL_COLUMNS)
    out = ["", "# Learners × teachers", "",
           f"Each cell: {head} (means; intervals in leaderboard.json). Rankings: docs/learners.md."]
    for section, header, rows, rank in _tables(view):
        out += ["", f"## {_md_text(section)} · learners", "", "| " + " | ".join(header) + " |",
                "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        if rank is not None:
            out += [""] + _ranking_lines(rank)
    return "\n".join(out) + "\n"


def render_html(view: Sequence[dict]) -> str:
    """The learner view as HTML tables (empty when there is none)."""
    if not view:
        return ""
    esc = html.escape
    out = ["<h1>Learners × teachers</h1>",
           f'<p class="note">Each cell: {esc(", ".join(h for _, h, _ in CELL_COLUMNS))} (means).</p>']
    for section, header, rows, rank in _tables(view):
        out.append(f"<h2>{esc(section)} · learners</h2>")
        out.append('<table class="lb"><thead><tr>' + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead><tbody>")
        for r in rows:
            out.append("<tr>" + "".join(f'<td data-v="{esc(c)}">{esc(c.strip("`"))}</td>' for c in r) + "</tr>")
        out.append("</tbody></table>")
        if rank is not None:
            text = _ranking_lines(rank)[-1].replace("`", "")
            out.append(f'<p class="note">{esc(text)}</p>')
    return "\n".join(out) + "\n"


def _md_text(text: object) -> str:
    """``text`` safe in a Markdown heading (``<``, ``>``, ``&`` as entities), as the HTML table escapes it."""
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
