"""The plugin's own tests: hirlbench's metric checker, and the step metric on hand-made steps."""

import math

import pandas as pd

from hirlbench.testing import check_metric
from hirlbench_example_metric import FEEDBACK_AGREEMENT, POSITIVE_SHARE, feedback_agreement


def test_both_metrics_keep_the_metric_contract():
    check_metric(POSITIVE_SHARE)
    check_metric(FEEDBACK_AGREEMENT)


def test_feedback_agreement_counts_same_state_pairs():
    steps = pd.DataFrame({"state_key": ["a", "a", "a", "b"], "label": ["feedback"] * 4,
                          "feedback_value": [1, 1, -1, 1]})
    assert feedback_agreement({"metrics": {}, "trace": {}, "steps": steps}) == 1 / 3
    assert math.isnan(feedback_agreement({"metrics": {}, "trace": {}, "steps": None}))
