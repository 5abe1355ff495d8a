"""The learner view of the leaderboard: Kendall's tau of the learners' rankings, oracle vs realistic teachers."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from hirlbench.report.learner_matrix import kendall_tau, learner_view, ranking, render_markdown, time_to_success


@dataclass
class G:
    """The parts of a leaderboard Group the learner view reads."""

    teacher: str
    family: str
    learner: str
    times: list  # time to success per session; None = a Time session (600 s)
    greedy: list | None = None  # greedy success per session (None: 0.0 each)
    ratios: list | None = None  # greedy path ratio per session (None: undefined each)
    decision: str = "scripted"
    teacher_version: int = 1
    learner_version: int = 1
    task: str = "reach"
    section: str = "reach v1 · kinematic · d"
    row: dict = field(default_factory=lambda: {"success_rate": 1.0})

    @property
    def sessions(self):
        greedy = self.greedy or [0.0] * len(self.times)
        ratios = self.ratios or [None] * len(self.times)
        return [{"metrics": {"success": t is not None, "time_to_completion": t, "session_time": 600.0,
                             "greedy_success": q, "greedy_path_ratio": p}}
                for t, q, p in zip(self.times, greedy, ratios)]


def test_time_to_success_counts_a_time_session_at_its_whole_length():
    assert time_to_success({"success": True, "time_to_completion": 30.0, "session_time": 30.0}) == 30.0
    assert time_to_success({"success": False, "time_to_completion": None, "session_time": 600.0}) == 600.0


def test_kendall_tau_by_hand():
    assert kendall_tau([1, 2, 3], [1, 2, 3]) == pytest.approx(1.0)
    assert kendall_tau([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    # pairs (a,b) concordant, (a,c) discordant, (b,c) discordant: (1 - 2) / 3
    assert kendall_tau([1, 2, 3], [1, 3, 2]) == pytest.approx(1 / 3)
    assert kendall_tau([1, 1, 1], [1, 2, 3]) is None  # all tied on one side: undefined
    assert kendall_tau([1], [1]) is None


def _groups(real_a, real_b, real_c, times=((600,) * 4, (600,) * 4, (600,) * 4)):
    """Greedy success per session under the realistic teacher for learners a, b, c; under the
    oracle a learns most (0.9), then b (0.5), then c (0.1)."""
    oracle = [G("oracle", "scripted", lr, [20.0] * 4, greedy=[q] * 4) for lr, q in (("a", 0.9), ("b", 0.5), ("c", 0.1))]
    learned = [G("rf", "learned", lr, list(ts), greedy=list(q), decision="argmax")
               for lr, q, ts in zip("abc", (real_a, real_b, real_c), times)]
    return oracle + learned


def test_the_ranking_under_the_oracle_against_the_realistic_teachers():
    r = ranking(_groups([0.1, 0.0, 0.0, 0.0], [0.8, 0.8, 0.8, 0.8], [0.4, 0.4, 0.4, 0.4]), n_resamples=200)
    assert r["realistic_teachers"] == ["rf"] and r["learners"] == ["a", "b", "c"]
    assert r["reference_rank"] == {"a": 1, "b": 2, "c": 3}
    assert r["realistic_rank"] == {"a": 3, "b": 1, "c": 2}
    assert r["best_under_reference"] == "a" and r["best_under_realistic"] == "b"
    assert r["realistic_greedy_success"]["a"] == pytest.approx(0.025)
    assert r["realistic_time_to_success"]["a"] == pytest.approx(600.0)  # reported beside, not ranked on
    assert r["kendall_tau"] == pytest.approx(-1 / 3)  # (a,b) and (a,c) discordant, (b,c) concordant
    assert -1 <= r["tau_ci_low"] <= r["kendall_tau"] <= r["tau_ci_high"] <= 1


def test_greedy_ties_are_broken_by_path_ratio_then_time_to_success():
    oracle = [G("oracle", "scripted", lr, [t] * 2, greedy=[1.0] * 2, ratios=[p] * 2)
              for lr, p, t in (("a", 1.5, 20.0), ("b", 1.1, 40.0), ("c", 1.1, 30.0))]
    learned = [G("rf", "learned", lr, [100.0] * 2, greedy=[0.5] * 2, decision="sample") for lr in "abc"]
    r = ranking(oracle + learned, n_resamples=20)
    assert r["reference_rank"] == {"b": 2, "c": 1, "a": 3}
    assert r["reference_greedy_path_ratio"] == {"a": 1.5, "b": 1.1, "c": 1.1}
    assert r["realistic_rank"] == {"a": 1, "b": 1, "c": 1} and r["realistic_greedy_path_ratio"]["a"] is None
    assert r["kendall_tau"] is None  # all tied under the realistic teachers: τ undefined


def test_identical_rankings_give_tau_one_with_a_tight_interval():
    r = ranking(_groups([0.9] * 4, [0.5] * 4, [0.1] * 4), n_resamples=100)
    assert r["kendall_tau"] == 1.0 and r["tau_ci_low"] == 1.0 and r["tau_ci_high"] == 1.0


def test_no_ranking_without_an_oracle_or_a_realistic_teacher():
    groups = _groups([0.1] * 4, [0.2] * 4, [0.3] * 4)
    assert ranking([g for g in groups if g.teacher != "oracle"]) is None
    assert ranking([g for g in groups if g.family != "learned"]) is None


def test_the_view_has_a_cell_per_teacher_and_learner_and_renders():
    view = learner_view(_groups([0.9] * 4, [0.5] * 4, [0.1] * 4), n_resamples=50)
    cells = [e for e in view if e["view"] == "learner_matrix"]
    assert len(cells) == 6 and {c["learner"] for c in cells} == {"a", "b", "c"}
    assert [e["kendall_tau"] for e in view if e["view"] == "learner_ranking"] == [1.0]
    md = render_markdown(view)
    assert "| learner | oracle | rf |" in md and "Kendall's τ = 1.00" in md
