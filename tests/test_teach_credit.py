"""The credit rule of "past" mode (hirlbench/teach/credit.py): the delay model, the credited move, the bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hirlbench.teach.credit import DEFAULT_MODEL, MIN_PRACTICE, credit_index, fit_delay, fixed_delay_bound


def test_fit_delay_is_the_log_normal_of_the_practice_and_the_default_when_too_few():
    delays = [0.6, 0.8, 1.0, 1.2, 1.5]
    m = fit_delay(delays)
    logs = np.log(delays)
    assert m["source"] == "practice" and m["n"] == 5
    assert m["median_s"] == pytest.approx(math.exp(logs.mean()), abs=1e-4)
    assert m["log_sd"] == pytest.approx(logs.std(ddof=1), abs=1e-4)
    few = fit_delay(delays[: MIN_PRACTICE - 1] + [9.0, 0.01])  # out-of-range presses are not reactions
    assert few["source"] == "default" and few["median_s"] == DEFAULT_MODEL["median_s"] and few["n"] == MIN_PRACTICE - 1
    assert fit_delay([1.0] * 6)["log_sd"] == 0.15  # never a zero spread


def test_credit_goes_to_the_move_whose_delay_is_most_likely():
    model = {"median_s": 1.0, "log_sd": 0.4}
    shown = [0.0, 1.0, 2.0, 3.0]
    assert credit_index(2.1, shown, model) == 1  # 1.1 s after move 1 beats 0.1 s after move 2
    assert credit_index(2.9, shown, model) == 2  # 0.9 s after move 2 beats 1.9 s after move 1
    assert credit_index(0.0, shown, model) is None and credit_index(10.0, shown, model) is None
    # with moves evenly spaced the credited window of delays is [a, a + interval) with f(a) = f(a + interval)
    hits = [credit_index(5.0 + d, [float(t) for t in range(0, 12)], model) for d in np.linspace(0.05, 0.95, 19)]
    assert set(hits) == {4, 5} and hits == sorted(hits)  # early presses: the move before


def test_the_fixed_delay_bound_is_the_best_single_delay():
    # presses 1.0 s after their move, moves 1.5 s apart: one delay credits all
    assert fixed_delay_bound([(t + 1.0, t, t + 1.5) for t in (0.0, 1.5, 3.0)]) == 1.0
    # delays 0.2 and 1.2 with moves 0.5 s apart: no single delay credits both
    assert fixed_delay_bound([(0.2, 0.0, 0.5), (11.2, 10.0, 10.5)]) == 0.5
    # the judged move still on screen (no next move): any delay up to the press's own
    assert fixed_delay_bound([(5.0, 4.0, None), (9.0, 8.5, None)]) == 1.0
    assert fixed_delay_bound([]) is None
    # brute force over delays agrees
    rng = np.random.default_rng(0)
    presses = []
    for k in range(40):
        t0 = k * 1.2
        presses.append((t0 + float(rng.lognormal(0, 0.5)), t0, t0 + 1.2))
    grid = np.linspace(0.0, 6.0, 6001)
    brute = max(np.mean([(t - t1 < d <= t - t0) for t, t0, t1 in presses]) for d in grid)
    assert fixed_delay_bound(presses) == pytest.approx(brute, abs=1 / 40 + 1e-9)
