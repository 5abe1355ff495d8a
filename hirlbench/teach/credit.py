"""Which move a key press judges: a per-person reaction-delay model and the credit rule.

In the default mode of ``hirlbench teach`` (``credit = "past"``) the robot keeps moving and a
press judges a move already made. The page knows when it showed each move (the browser's own
clock) and when the key went down; a person's reaction delay ``d`` is modelled as log-normal,
``log d ~ N(log median_s, log_sd^2)``, fitted to the delays measured in the practice block
(:func:`fit_delay`; :data:`DEFAULT_MODEL` when the practice gave fewer than
:data:`MIN_PRACTICE` presses). A press at time ``T`` is credited to the shown move ``k`` most
likely to have caused it, every move being as likely to be judged: the one whose delay
``T - shown[k]`` has the highest density under the person's model (:func:`credit_index`;
``teach.js`` computes the same), among moves shown at most :data:`MAX_DELAY_S` before. With
moves evenly spaced ``interval`` apart this credits the window ``[a, a + interval)`` of delays
with ``f(a) = f(a + interval)``: for a unimodal density the fixed window holding the most of
the person's delay mass, the best any fixed delay can do if the model is right.

:func:`fixed_delay_bound` is the best share any single fixed delay per person could credit
correctly, given the true judged moves (what ``hirlbench teach pilot`` reports beside the
rule's accuracy).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

#: CHARM (the bundled human data): median reaction delay 1.01 s, total log-sd ~0.65
DEFAULT_MODEL: dict[str, Any] = {"median_s": 1.0, "log_sd": 0.65, "n": 0, "source": "default"}
#: the practice presses needed to fit a person's own model
MIN_PRACTICE = 5
#: the log-sd never goes below this (a handful of presses can look too regular)
MIN_LOG_SD = 0.15
#: presses slower than this after a practice move are not reactions to it
MAX_DELAY_S = 4.0


def fit_delay(delays: Sequence[float]) -> dict[str, Any]:
    """The log-normal delay model of one person from practice delays (s); the default if too few."""
    ds = [float(d) for d in delays if 0.05 <= float(d) <= MAX_DELAY_S]
    if len(ds) < MIN_PRACTICE:
        return {**DEFAULT_MODEL, "n": len(ds)}
    logs = [math.log(d) for d in ds]
    mu = sum(logs) / len(logs)
    sd = math.sqrt(sum((x - mu) ** 2 for x in logs) / (len(logs) - 1))
    return {"median_s": round(math.exp(mu), 4), "log_sd": round(max(sd, MIN_LOG_SD), 4), "n": len(ds),
            "source": "practice"}


def log_density(d: float, model: dict[str, Any]) -> float:
    """log f(d) of the log-normal delay model (up to a constant); -inf for d <= 0."""
    if d <= 0:
        return -math.inf
    z = (math.log(d) - math.log(model["median_s"])) / model["log_sd"]
    return -math.log(d) - 0.5 * z * z


def credit_index(press_t: float, shown: Sequence[float], model: dict[str, Any]) -> int | None:
    """Index into ``shown`` (times moves were shown, ascending) of the move a press at ``press_t`` judges
    (None: no move was shown in the :data:`MAX_DELAY_S` before it)."""
    best, best_ll = None, -math.inf
    for k, t0 in enumerate(shown):
        d = press_t - t0
        if d <= 0 or d > MAX_DELAY_S:
            continue
        ll = log_density(d, model)
        if ll > best_ll:
            best, best_ll = k, ll
    return best


def fixed_delay_bound(presses: Sequence[tuple[float, float, float | None]]) -> float | None:
    """The best share of ``presses`` one fixed delay can credit to the judged move.

    Each press is ``(press_t, judged_shown_t, next_shown_t)``: when the key went down, when the
    judged move was shown, when the next move replaced it (None: it was still on screen). A fixed
    delay ``d`` credits the move on screen at ``press_t - d``: right iff
    ``press_t - next_shown_t < d <= press_t - judged_shown_t``. The answer is the largest number
    of these intervals any ``d`` lies in, over the number of presses (None without presses).
    """
    if not presses:
        return None
    events: list[tuple[float, int]] = []
    for t, t0, t1 in presses:
        hi = t - t0
        lo = t - t1 if t1 is not None else -math.inf
        events.append((lo, 1))  # (lo, hi]: opens just after lo
        events.append((hi, -1))
    # at equal positions a closing end (hi, included) is counted before an opening one (lo, excluded)
    events.sort(key=lambda e: (e[0], e[1] == 1))
    best = depth = 0
    for _pos, step in events:
        depth += step
        best = max(best, depth)
    return best / len(presses)
