"""Built-in metrics (downstream, realism, predictive), registered as a plugin.

Functions are lazy ``"module:attr"`` strings, so scipy and scikit-learn load only when a metric is
computed. Definitions, directions and the realism formula: docs/metrics-and-leaderboard.md.
Each metric also declares how the leaderboard lays it out (``MetricSpec``'s rank, column, label,
digits, terminal, human_test, test_label, figure; the realism score's ceiling and rank
confidence): the core names none of them. Columns appear in
the order registered here.
"""

from hirlbench import MetricSpec, hookimpl

_PREFIX = {
    "downstream": "hirlbench_metrics.downstream:",
    "realism": "hirlbench_metrics.realism:",
    "c2st": "hirlbench_metrics.c2st:",
    "predictive": "hirlbench_metrics.predictive:",
}
_COST = "a cost, compared with humans for realism"

# (name, higher_is_better, description, leaderboard layout)
_DOWNSTREAM = (
    ("success", True, "1 if the session ended Done (goal reached by the learner before the time limit), else 0",
     dict(rank=2, column="success_rate", label="success", terminal=True, human_test="fisher", test_label="p success",
          figure=("success per session", "share of sessions"))),
    ("time_to_completion", False, "simulated seconds until the learner first reached the goal (Done sessions only)",
     dict(label="time to completion (s, Done)", digits=1, terminal=True, human_test="mann_whitney", test_label="p time",
          figure=("time to completion, Done sessions", "simulated seconds"))),
    ("attempts", False, "episode in which the session became Done (Done sessions only)",
     dict(label="attempts (Done)", digits=1, terminal=True, human_test="mann_whitney", test_label="p attempts")),
    ("interventions", False, f"demonstrations + feedback in the session; {_COST}",
     dict(label="interventions / session", digits=1, terminal=True, human_test="mann_whitney",
          test_label="p interventions")),
    ("demonstrations", False, f"demonstrations started in the session; {_COST}",
     dict(figure=("demonstrations per session", "mean per session"))),
    ("demo_steps", False, f"demonstrated steps in the session; {_COST}",
     dict(label="demo steps / session", digits=1, terminal=True)),
    ("feedback", False, f"feedback signals in the session; {_COST}",
     dict(label="feedback / session", digits=1, terminal=True, figure=("feedback per session", "mean per session"))),
    ("total_reward", True, "task reward summed over the session", {}),
    ("greedy_success", True, "success rate of the learner's greedy policy after the session, no teacher",
     dict(label="greedy success", terminal=True)),
    ("greedy_path_ratio", False, "greedy path length / optimal over successful greedy episodes (>= 1)",
     dict(label="greedy path ratio")),
)
_REALISM = (
    ("realism_score", True, "conditional realism: clip(2 (1 - c2st_auc), 0, 1); 1 = a classifier cannot tell the "
     "teacher's intervention events from people's", dict(
         fn=_PREFIX["c2st"] + "realism_score", rank=1, column="realism", label="realism", terminal=True,
         ceiling=_PREFIX["c2st"] + "human_ceiling", rank_confidence=_PREFIX["c2st"] + "rank_confidence")),
    ("c2st_auc", False, "classifier two-sample AUC, teacher's sessions vs people's of the same fold (0.5 = indistinguishable)",
     dict(fn=_PREFIX["c2st"] + "c2st_auc", label="c2st AUC", digits=3)),
    ("realism_marginal", True, "the marginal score: 1 - mean of the defined KS components",
     dict(fn=_PREFIX["realism"] + "realism_score", label="realism (marginal)")),
    ("ks_count_demonstration", False, "KS statistic, demonstrations per session, simulated vs human", {}),
    ("ks_count_feedback", False, "KS statistic, feedback signals per session, simulated vs human", {}),
    ("ks_timing_demonstration", False, "KS statistic, normalised progress of demonstration starts (pooled)", {}),
    ("ks_timing_feedback", False, "KS statistic, normalised progress of feedback signals (pooled)", {}),
    ("ks_time_to_completion", False, "KS statistic, time to completion of Done sessions", {}),
    ("ks_attempts", False, "KS statistic, attempts of Done sessions", {}),
    ("ks_feedback_gap", False, "KS statistic, seconds between consecutive feedback signals (pooled): bursts and silences", {}),
    ("ks_positive_share", False, "KS statistic, per-session share of positive feedback", {}),
)
_PREDICTIVE = (
    ("macro_f1", True, "unweighted mean of per-class F1 over none / demonstration / feedback (all three, 0 where undefined)",
     dict(rank=1, label="macro-F1 (cross-fitted)")),
    ("balanced_accuracy", True, "mean per-class recall", {}),
)


@hookimpl
def register_metrics(register):
    for kind, table in (("downstream", _DOWNSTREAM), ("realism", _REALISM), ("predictive", _PREDICTIVE)):
        for name, higher, description, layout in table:
            layout = dict(layout)
            fn = layout.pop("fn", _PREFIX[kind] + name)
            register(MetricSpec(name=name, fn=fn, kind=kind, higher_is_better=higher,
                                description=description, **layout))
