"""The leaderboard's rows: each group scored by the registered metrics (bootstrap intervals,
tests against the people, the human ceiling, rank ranges), sections ranked by realism."""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from hirlbench.plugin.registry import resolve
from hirlbench.run.records import json_number
from hirlbench.run.reference import reference_label
from hirlbench.report.stats import bootstrap_ci, bootstrap_ci_two_sample, fisher_success, mann_whitney
from hirlbench.report.grouping import HUMAN, Group, default_registry, group_sessions
from hirlbench.report.steps import SessionInput, session_view
def _num(x: Any) -> float | None:
    """A leaderboard number: 6 significant digits, None where undefined."""
    return json_number(x, significant=6)




def _metric_fns(registry: Any, kind: str) -> dict[str, Callable[..., float]]:
    return {spec.name: SessionInput(resolve(spec.fn)) if getattr(spec, "inputs", "metrics") == "session" else resolve(spec.fn)
            for spec in registry.metrics_of(kind)}


def downstream_columns(registry: Any) -> list[tuple[str, str]]:
    """(metric name, column name) of every registered downstream metric, in registration order."""
    return [(m.name, m.column_name) for m in registry.metrics_of("downstream")]


def _human_tests(registry: Any) -> list[tuple[str, str, str]]:
    """(p-value column, metric name, test) of every metric that declares a teacher-vs-human test."""
    return [(f"p_{m.name}", m.name, m.human_test) for m in registry.metrics_of("downstream") if m.human_test]


def _values(fn: Callable[[dict], float], sessions: Sequence[dict]) -> np.ndarray:
    if getattr(fn, "session_input", False):  # MetricSpec(inputs="session"): the whole session, steps included
        return np.array([fn.fn(session_view(s)) for s in sessions], dtype=float)
    return np.array([fn(s.get("metrics") or {}) for s in sessions], dtype=float)


def _downstream(sessions: Sequence[dict], fns: dict, columns: list, seed: int, n_resamples: int) -> dict:
    out: dict[str, Any] = {}
    for metric, column in columns:
        ci = bootstrap_ci(_values(fns[metric], sessions), seed=seed, n_resamples=n_resamples)
        out[column] = _num(ci["estimate"])
        out[f"{column}_ci_low"] = _num(ci["low"])
        out[f"{column}_ci_high"] = _num(ci["high"])
    return out


def _tests(sim: Sequence[dict], human: Sequence[dict], fns: dict, tests: list[tuple[str, str, str]]) -> dict:
    out: dict[str, Any] = {}
    for column, metric, test in tests:
        if metric not in fns or not sim or not human:
            out[column] = None
            continue
        x, y = _values(fns[metric], sim), _values(fns[metric], human)
        if test == "fisher":
            res = fisher_success(int(np.nansum(x)), len(x), int(np.nansum(y)), len(y))
        else:
            res = mann_whitney(x, y)
        out[column] = _num(res["p_value"])
    return out








def _identity(ref: Group, teacher: Group | None, n_sessions: int) -> dict:
    """The identifying columns of a row: ``teacher``'s, or the human reference's of ``ref``'s section."""
    learner = {} if ref.learner is None else {
        "learner": teacher.learner if teacher else None,
        "learner_version": teacher.learner_version if teacher else None,
    }
    return {
        "section": ref.section,
        "rank": None,
        "rank_range": None,
        "p_rank": None,
        "reference": None,
        "teacher": teacher.teacher if teacher else HUMAN,
        "teacher_version": teacher.teacher_version if teacher else None,
        "family": teacher.family if teacher else HUMAN,
        "decision": teacher.decision if teacher else None,
        **learner,
        "task": ref.task,
        "task_version": ref.task_version,
        "backend": ref.backend,
        "dataset": ref.dataset,
        "n_sessions": n_sessions,
        "n_human": len(ref.human),
        "people": reference_label(ref.people) if ref.human else None,
    }


def leaderboard_rows(
    records: Iterable[dict],
    *,
    seed: int = 0,
    n_resamples: int = 2000,
    realism_resamples: int = 200,
    registry: Any = None,
) -> list[dict]:
    """The leaderboard's rows (JSON-ready dicts, None where undefined), sections in order, ranked."""
    return score_groups(group_sessions(records), seed=seed, n_resamples=n_resamples,
                        realism_resamples=realism_resamples, registry=registry)


def score_groups(
    groups: list[Group], *, seed: int = 0, n_resamples: int = 2000, realism_resamples: int = 200, registry: Any = None
) -> list[dict]:
    """The rows of ``groups`` (see :func:`leaderboard_rows`); also sets each group's ``row`` and ``human_row``."""
    registry = default_registry(registry)
    down_fns = _metric_fns(registry, "downstream")
    real_fns = _metric_fns(registry, "realism")
    columns = downstream_columns(registry)
    tests = _human_tests(registry)
    score = registry.headline("realism")
    realism, predictive_columns = score.column_name, [(m.name, m.column_name) for m in registry.metrics_of("predictive")]
    components = sorted(n for n in real_fns if n != score.name)
    rank_order = _rank_order(registry)
    recorded = {"bootstrap_seed": seed, "bootstrap_resamples": n_resamples, "realism_resamples": realism_resamples,
                "realism_ci_method": "centred percentile"}

    def teacher_row(g: Group) -> dict:
        row = _identity(g, g, len(g.sessions))
        ci = {"estimate": None, "low": None, "high": None}
        if g.human:
            ci = bootstrap_ci_two_sample(
                g.sessions, g.human, real_fns[score.name], n_resamples=realism_resamples, seed=seed,
                centred=True, bounds=(0.0, 1.0),
            )
        row.update(_ci_columns(realism, ci))
        row.update(_downstream(g.sessions, down_fns, columns, seed, n_resamples))
        predictive = g.predictive or {}
        row.update({column: _num(predictive.get(name)) for name, column in predictive_columns})
        row.update(_tests(g.sessions, g.human, down_fns, tests))
        likely = g.likelihood or {}
        row["decision_nll"] = _num(likely.get("decision_nll"))
        row["decision_nll_constant_rate"] = _num(likely.get("constant_rate_nll"))
        row["valence_nll"] = _num(likely.get("valence_nll"))
        row["valence_nll_constant"] = _num(likely.get("constant_valence_nll"))
        values = {name: _num(real_fns[name](g.sessions, g.human)) if g.human else None for name in components}
        row.update(values)
        row["realism_components"] = values
        row["reference"] = GENERATOR_REFERENCE if _is_generator(g, registry) else None
        return {**row, **recorded}

    def human_row(ref: Group, n_sim: int) -> dict:
        row = _identity(ref, None, len(ref.human))
        ceiling = {"estimate": None, "low": None, "high": None}
        if score.ceiling is not None:
            ceiling = resolve(score.ceiling)(ref.human, n_sim, n_splits=realism_resamples, seed=seed)
        row.update(_ci_columns(realism, ceiling))
        row.update(reference=CEILING_REFERENCE, ceiling_n_sim=n_sim, realism_components=None)
        row.update(_downstream(ref.human, down_fns, columns, seed, n_resamples))
        row.update({column: None for _, column in predictive_columns})
        row.update({name: None for name in (*(t[0] for t in tests), *components)})
        row.update(decision_nll=None, decision_nll_constant_rate=None, valence_nll=None, valence_nll_constant=None)
        return {**row, **recorded}

    sections: dict[tuple, list[Group]] = defaultdict(list)
    for g in groups:
        sections[section_order(g)].append(g)
    rows: list[dict] = []
    for key in sorted(sections):
        members = sections[key]
        for g in members:
            g.row = teacher_row(g)
        ranked_groups = sorted((g for g in members if not g.row["reference"]), key=lambda g: rank_order(g.row))
        for i, g in enumerate(ranked_groups, start=1):
            g.row["rank"] = i
        if ranked_groups and ranked_groups[0].human and realism_resamples and score.rank_confidence is not None:
            _rank_ranges(ranked_groups, resolve(score.rank_confidence), realism_resamples, seed)
        references = [g for g in members if g.row["reference"]]
        ordered = [g.row for g in ranked_groups] + [g.row for g in references]
        if members[0].human:
            reference = human_row(members[0], max(len(g.sessions) for g in members))
            ceiling = reference[realism]
            for row in ordered:
                row["realism_share_of_ceiling"] = (
                    round(row[realism] / ceiling, 4) if row.get(realism) is not None and ceiling else None
                )
            ordered.append(reference)
            for g in members:
                g.human_row = reference
        rows.extend(ordered)
    _show_params(groups, rows)
    return rows


def _show_params(groups: list[Group], rows: list[dict]) -> None:
    """Where one section holds a teacher under two parameter settings, every row gets
    ``teacher_params`` (its JSON, None for the human rows) so the tables tell the rows apart."""
    import json

    settings: dict[tuple, set[str]] = defaultdict(set)
    for g in groups:
        settings[(g.section, g.teacher, g.teacher_version, g.decision, g.learner)].add(json.dumps(g.params, sort_keys=True))
    if all(len(s) <= 1 for s in settings.values()):
        return
    for row in rows:
        row["teacher_params"] = None
    for g in groups:
        if g.row is not None:
            g.row["teacher_params"] = json.dumps(g.params, sort_keys=True)


def _rank_ranges(ranked: list[Group], rank_confidence: Callable[..., list], n_resamples: int, seed: int) -> None:
    """Fill ``rank_range`` and ``p_rank`` of a section's ranked rows from the realism score's rank confidence.

    A lone ranked teacher is rank 1 in every resample, so its range is ``1`` and ``p_rank`` 1.0
    without resampling (what ``rank_confidence`` returns for one teacher, at none of the cost: at
    100,000 sessions that bootstrap was half of the leaderboard's time).
    """
    if len(ranked) == 1:
        conf = [{"rank_low": 1, "rank_high": 1, "p_rank": 1.0}]
    else:
        conf = rank_confidence([g.sessions for g in ranked], ranked[0].human, n_resamples=n_resamples, seed=seed)
    for g, c in zip(ranked, conf):
        low, high = c["rank_low"], c["rank_high"]
        g.row["rank_range"] = f"{low}" if low == high else f"{low}–{high}"
        g.row["p_rank"] = round(c["p_rank"], 3)


GENERATOR_REFERENCE = "generator (synthetic data only)"
CEILING_REFERENCE = "ceiling: people vs other people"


def _is_generator(g: Group, registry: Any) -> bool:
    """True when ``g``'s teacher is the registered generator of ``g``'s dataset, drawn per session."""
    for spec in registry.items("datasets"):
        if spec.name == g.dataset and getattr(spec, "generator", None) == g.teacher:
            return True
    return False


def section_order(g: Group) -> tuple:
    return (g.task, g.task_version or 0, g.backend, g.dataset, g.dataset_sha256)


def _rank_order(registry: Any) -> Callable[[dict], tuple]:
    """The sort key of a section's rows: the ranking metrics in rank order (each in its direction,
    undefined last), then the teacher's identity."""
    ranking = registry.ranking("realism", "downstream")
    if not ranking or ranking[0].kind != "realism":
        raise ValueError("the leaderboard's rank-1 metric must be a realism metric (MetricSpec.rank)")
    keys = [(m.column_name, -1.0 if m.higher_is_better else 1.0) for m in ranking]

    def order(row: dict) -> tuple:
        key: list[Any] = []
        for column, sign in keys:
            value = row.get(column)
            key += [value is None, sign * (value or 0.0)]
        return (*key, row["teacher"], row["teacher_version"] or 0, row["decision"] or "", row.get("learner") or "")

    return order


def _ci_columns(column: str, ci: dict) -> dict:
    """``column`` and its ``_ci_low`` / ``_ci_high`` from an interval estimate."""
    return {column: _num(ci["estimate"]), f"{column}_ci_low": _num(ci["low"]), f"{column}_ci_high": _num(ci["high"])}
