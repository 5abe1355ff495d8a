"""run_session's on_row hook: each schema row is handed over while the session runs."""

from __future__ import annotations

import pandas as pd
import pytest

from hirlbench import Demonstration, Feedback
from hirlbench.data.schema import REQUIRED_COLUMNS
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig, run_session


class Scripted:
    """Feedback every 3rd decision, a two-move demonstration every 7th."""

    def reset(self, ctx):
        self.n = 0

    def decide(self, ctx):
        self.n += 1
        if self.n % 7 == 0:
            return Demonstration([ctx.env.expert_action() or 0, 1])
        if self.n % 3 == 0:
            return Feedback(+1 if self.n % 2 else -1)
        return None


def _env():
    return get_registry().task("reach").make(backend="kinematic")


def test_on_row_receives_every_row_in_order_equal_to_the_result_rows():
    seen: list[dict] = []
    result = run_session(_env(), Scripted(), seed=3, config=SessionConfig(time_limit_s=60),
                         session_id="s1", participant_id="p1", on_row=seen.append)
    assert [list(r) for r in seen] == [list(REQUIRED_COLUMNS)] * len(seen)
    got = pd.DataFrame(seen, columns=list(REQUIRED_COLUMNS))
    want = result.rows
    assert len(got) == len(want) == result.outcome["steps"]
    assert set(want["label"]) == {"none", "feedback", "demonstration"}
    for col in REQUIRED_COLUMNS:
        assert got[col].astype(object).where(got[col].notna(), None).tolist() == \
            want[col].astype(object).where(want[col].notna(), None).tolist(), col


def test_on_row_is_called_during_the_session_not_after_it():
    class Stop(Exception):
        pass

    calls = []

    def on_row(row):
        calls.append(row["step"])
        if len(calls) == 4:
            raise Stop

    with pytest.raises(Stop):
        run_session(_env(), Scripted(), seed=0, config=SessionConfig(time_limit_s=60), on_row=on_row)
    assert calls == [1, 2, 3, 4]


def test_on_row_without_record_rows_is_refused():
    with pytest.raises(ValueError, match="record_rows"):
        run_session(_env(), Scripted(), seed=0, record_rows=False, on_row=lambda row: None)
