"""Issue 22: the scripted teachers' stated decision and valence distributions on recorded sessions
(``decision_distribution``, ``valence_distribution``), ``valence_nll`` and its constant baseline."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from hirlbench.fit.scores import valence_nll
from hirlbench.run.likelihood import LABEL_CODE, decision_points

EPS = 0.05
SCRIPTED = [
    ("oracle", {}), ("oracle_importance", {}), ("oracle_mistake", {}),
    ("huang", {}), ("huang", {"delay": 3}), ("huang", {"frequency": 1.0, "accuracy": 1.0, "bias": 0.0}),
    ("bpref_stoc", {}), ("bpref_mistake", {}), ("bpref_skip", {}), ("bpref_myopic", {}),
]
#: teachers whose decisions (label and sign) are deterministic with these params
DETERMINISTIC = {("oracle", ""), ("oracle_importance", ""), ("oracle_mistake", ""), ("bpref_skip", ""),
                 ("bpref_myopic", ""), ("huang", "frequency,accuracy,bias")}


def _recorded(rows, task="reach"):
    from hirlbench.data.judge import expert_outcomes, optimal_moves
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.teaching import RecordedSession

    reg = get_registry()
    return RecordedSession(task, optimal_moves(reg, [task])[task], int(rows["demo_budget"].iloc[0]),
                           int(rows["feedback_budget"].iloc[0]), expert=expert_outcomes(reg, [task])[task], gamma=0.9)


def _own_session(name, params, seed=3, task="reach"):
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import run_session

    reg = get_registry()
    env = reg.task(task).make(backend="kinematic")
    try:
        return run_session(env, reg.teacher(name).build(**params), seed=seed, task_name=task, session_id="S",
                           participant_id="P").rows
    finally:
        env.close()


def _person(task="reach", with_demo=True):
    from hirlbench.data.catalog import open_dataset

    frame = open_dataset(None).frame
    frame = frame[frame["task"] == task]
    for _, rows in frame.groupby("session_id", sort=True):
        if not with_demo or (rows["label"] == "demonstration").any():
            return rows.sort_values(["episode", "step"], kind="stable")
    raise AssertionError("no session with a demonstration")


@pytest.mark.parametrize("name,params", SCRIPTED, ids=[f"{n}-{','.join(p)}" for n, p in SCRIPTED])
def test_each_scripted_teacher_states_what_it_does_on_its_own_session(name, params):
    from hirlbench.plugin.manager import get_registry

    rows = _own_session(name, params)
    teacher = get_registry().teacher(name).build(**params)
    P = teacher.decision_distribution(rows, _recorded(rows))
    V = teacher.valence_distribution(rows, _recorded(rows))
    assert P.shape == (len(rows), 3) and V.shape == (len(rows),)
    assert np.allclose(P.sum(axis=1), 1.0) and P.min() >= EPS / 3 - 1e-12 and 0 <= V.min() <= V.max() <= 1
    at = decision_points(rows)
    y = rows["label"].astype(str).map(LABEL_CODE).to_numpy()
    seen = P[np.arange(len(y)), y][at]
    fb = (rows["label"] == "feedback").to_numpy()
    sign = rows["feedback_value"].to_numpy()[fb]
    p_sign = np.where(sign > 0, V[fb], 1.0 - V[fb])
    if (name, ",".join(params)) in DETERMINISTIC:
        assert (P.argmax(axis=1)[at] == y[at]).all()  # the most probable label is what decide did
        assert np.allclose(seen, 1 - EPS + EPS / 3)
        assert np.allclose(p_sign, 1 - EPS / 2)
    else:  # what it did had a positive probability under its own rule (not just the ε floor)
        assert (seen > EPS / 3 + 1e-9).all()
        assert (p_sign > EPS / 2 + 1e-9).all()


def test_huang_states_the_exact_probabilities_of_its_delayed_labels():
    """The queue of delayed labels followed exactly agrees with the rule replayed 4,000 times on a
    person's session with demonstrations (the teacher is not asked inside them)."""
    from hirlbench_teachers.huang import HuangTeacher
    from hirlbench_teachers.recorded import recorded_rows

    rows = _person()
    recorded = _recorded(rows)
    teacher = HuangTeacher(frequency=0.6, delay=2, strictness=1.0, bias=0.3, accuracy=0.8)
    P = teacher.decision_distribution(rows, recorded)
    V = teacher.valence_distribution(rows, recorded)
    view = recorded_rows(rows, recorded)
    good = view.improvement >= 1.0
    fb_left = (recorded.feedback_budget - rows["cum_feedback"].to_numpy())
    rng = np.random.default_rng(0)
    n, fb, pos = 4000, np.zeros(len(rows)), np.zeros(len(rows))
    for _ in range(n):
        teacher.reset(SimpleNamespace(rng=rng))
        teacher.intended_label = lambda env, i: 1 if good[i] else -1
        for i in np.flatnonzero(view.decision).tolist():
            ctx = SimpleNamespace(session_step=i + 1, feedback_budget_left=fb_left[i], env=None, learner_action=i)
            out = teacher.decide(ctx)
            if out is not None:
                fb[i] += 1
                pos[i] += out.value > 0
    p_fb = (P[:, 2] - EPS / 3) / (1 - EPS)
    assert np.abs(fb / n - p_fb).max() < 0.035
    some = fb > 400
    p_pos = (V - EPS / 2) / (1 - EPS)
    assert some.sum() > 10 and np.abs(pos[some] / fb[some] - p_pos[some]).max() < 0.06


def test_the_importance_oracles_with_the_learners_q_values_state_nothing():
    from hirlbench_teachers.oracles import ImportanceAdvisingOracle, MistakeCorrectingOracle

    rows = _person()
    for cls in (ImportanceAdvisingOracle, MistakeCorrectingOracle):
        with pytest.raises(ValueError, match="Q-values"):
            cls(q_source="learner").decision_distribution(rows, _recorded(rows))
        with pytest.raises(ValueError, match="discount"):
            cls().decision_distribution(rows, SimpleNamespace(**{**vars(_recorded(rows)), "gamma": None}))


def test_valence_nll_is_the_mean_log_loss_of_the_observed_signs():
    assert valence_nll([0.8, 0.3], [1, -1]) == pytest.approx(-(math.log(0.8) + math.log(0.7)) / 2)
    assert math.isfinite(valence_nll([1.0], [-1])) and math.isnan(valence_nll([], []))
    with pytest.raises(ValueError, match="signs"):
        valence_nll([0.5], [0])


def test_check_teacher_checks_the_stated_valence():
    from hirlbench import TeacherSpec
    from hirlbench.plugin.testing import ContractError, check_teacher

    class Wrong:
        def reset(self, ctx):
            pass

        def decide(self, ctx):
            return None

        def valence_distribution(self, rows, recorded):
            return np.full((len(rows), 2), 0.5)

    with pytest.raises(ContractError, match="valence_distribution returned shape"):
        check_teacher(TeacherSpec(name="wrong_valence", factory=Wrong, family="scripted", description="x"), task="reach")


@pytest.fixture(scope="module")
def stated_run(tmp_path_factory):
    from hirlbench.report.leaderboard import gather_records, score_groups, stream_records
    from hirlbench.run.execute import RunConfig, run_benchmark

    out = tmp_path_factory.mktemp("stated") / "run"
    run_benchmark(RunConfig(teachers=["oracle_importance", "oracle_mistake", "huang", "bpref_stoc", "bpref_skip",
                                      "logistic", "none"], tasks=["reach"], sessions=2, backend="kinematic", out=out,
                            seed=0, steps=False))
    rows = score_groups(gather_records(stream_records(out)).groups, realism_resamples=10)
    return {r["teacher"]: r for r in rows}


def test_the_leaderboard_shows_the_scripted_teachers_decision_and_valence_nll(stated_run):
    for name in ("oracle_importance", "oracle_mistake", "huang", "bpref_stoc", "bpref_skip", "logistic"):
        row = stated_run[name]
        assert math.isfinite(row["decision_nll"]) and math.isfinite(row["valence_nll"]), name
        assert row["valence_nll_constant"] == pytest.approx(stated_run["logistic"]["valence_nll_constant"])
    assert stated_run["none"]["decision_nll"] is None and stated_run["none"]["valence_nll"] is None
    # the learned valence model beats the training folds' share of +1 on people's feedback
    assert stated_run["logistic"]["valence_nll"] < stated_run["logistic"]["valence_nll_constant"]
    # the oracles state +1 iff the move is on a shortest path, with 1 − ε/2: their valence_nll is that
    # of the share of people's feedback that agrees with the judged move
    from hirlbench.data.catalog import open_dataset
    from hirlbench.data.judge import optimal_moves
    from hirlbench.plugin.manager import get_registry

    frame = open_dataset(None).frame
    fb = frame[(frame["task"] == "reach") & (frame["label"] == "feedback")]
    optimal = optimal_moves(get_registry(), ["reach"])["reach"]
    agree = np.mean([(v > 0) == (int(a) in optimal[str(k)]) for k, a, v in zip(fb["state_key"], fb["action"], fb["feedback_value"])])
    expected = -(agree * math.log(1 - EPS / 2) + (1 - agree) * math.log(EPS / 2))
    for name in ("oracle_importance", "oracle_mistake", "bpref_skip"):
        assert stated_run[name]["valence_nll"] == pytest.approx(expected, abs=1e-6)


def test_a_sessions_view_is_built_once_for_its_tables_and_read_only():
    """Every scripted teacher reads the same session's view (decision_nll and valence_nll): it is
    built once per (rows, tables, budgets), equal to a fresh one, and cannot be changed in place."""
    from dataclasses import replace

    from hirlbench_teachers import recorded as rec

    rows = _person()
    recorded = _recorded(rows)
    view = rec.recorded_rows(rows, recorded)
    assert rec.recorded_rows(rows, replace(recorded, gamma=0.5)) is view  # the same tables: the same view
    fresh = rec._recorded_rows(rows, recorded)
    for name, value in vars(view).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, getattr(fresh, name)), name
            with pytest.raises(ValueError):
                value[...] = value
        else:
            assert value == getattr(fresh, name), name
    fewer = replace(recorded, feedback_budget=1)
    assert rec.recorded_rows(rows, fewer) is not view
    assert rec.recorded_rows(rows, fewer).fb_left.sum() < view.fb_left.sum()
    assert rec.recorded_rows(rows.copy(), recorded) is not view  # other rows (a copy too): built again
