"""Built-in metrics (downstream, realism, predictive), registered as a plugin.

Functions are lazy ``"module:attr"`` strings, so scipy and scikit-learn load only when a metric is
computed. Definitions, directions and the realism formula: docs/metrics-and-leaderboard.md.
"""

from hirlbench import MetricSpec, hookimpl

_DOWN = "hirlbench_metrics.downstream:"
_REAL = "hirlbench_metrics.realism:"
_PRED = "hirlbench_metrics.predictive:"

# (name, higher_is_better, description)
_DOWNSTREAM = (
    ("success", True, "1 if the session ended Done (goal reached by the learner before the time limit), else 0"),
    ("time_to_completion", False, "simulated seconds until the learner first reached the goal (Done sessions only)"),
    ("attempts", False, "episode in which the session became Done (Done sessions only)"),
    ("total_reward", True, "task reward summed over the session"),
    ("demo_steps", False, "demonstrated steps in the session; a cost, compared with humans for realism"),
    ("demonstrations", False, "demonstrations started in the session; a cost, compared with humans for realism"),
    ("feedback", False, "feedback signals in the session; a cost, compared with humans for realism"),
    ("interventions", False, "demonstrations + feedback in the session; a cost, compared with humans for realism"),
    ("greedy_success", True, "success rate of the learner's greedy policy after the session, no teacher"),
    ("greedy_path_ratio", False, "greedy path length / optimal over successful greedy episodes (>= 1)"),
)
_REALISM = (
    ("realism_score", True, "1 - mean of the defined KS components (1 = indistinguishable from humans)"),
    ("ks_count_demonstration", False, "KS statistic, demonstrations per session, simulated vs human"),
    ("ks_count_feedback", False, "KS statistic, feedback signals per session, simulated vs human"),
    ("ks_timing_demonstration", False, "KS statistic, normalised progress of demonstration starts (pooled)"),
    ("ks_timing_feedback", False, "KS statistic, normalised progress of feedback signals (pooled)"),
    ("ks_time_to_completion", False, "KS statistic, time to completion of Done sessions"),
    ("ks_attempts", False, "KS statistic, attempts of Done sessions"),
    ("ks_feedback_gap", False, "KS statistic, seconds between consecutive feedback signals (pooled): bursts and silences"),
    ("ks_positive_share", False, "KS statistic, per-session share of positive feedback"),
)
_PREDICTIVE = (
    ("macro_f1", True, "unweighted mean of per-class F1 over none / demonstration / feedback"),
    ("balanced_accuracy", True, "mean per-class recall"),
)


@hookimpl
def register_metrics(register):
    for kind, prefix, table in (
        ("downstream", _DOWN, _DOWNSTREAM),
        ("realism", _REAL, _REALISM),
        ("predictive", _PRED, _PREDICTIVE),
    ):
        for name, higher, description in table:
            register(MetricSpec(name=name, fn=prefix + name, kind=kind, higher_is_better=higher, description=description))
