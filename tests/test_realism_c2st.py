"""Issue 22: the conditional realism (classifier two-sample test), step records, decision_nll.

The regression test of the issue: the state-blind replay teacher (tests/replay_teacher.py), which
matches people's counts, timing and valence by construction, must score far below the data's
generator under the headline realism, while the marginal score cannot tell them apart as well.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import replay_teacher  # noqa: E402

from hirlbench.data.events import EVENT_FEATURES, event_table  # noqa: E402
from hirlbench.fit.scores import decision_nll  # noqa: E402


def _people(task="reach"):
    from hirlbench.data.catalog import open_dataset

    frame = open_dataset(None).frame
    return frame[frame["task"] == task]


def _optimal(task="reach"):
    from hirlbench.data.judge import optimal_moves
    from hirlbench.plugin.manager import get_registry

    return optimal_moves(get_registry(), [task])[task]


def test_decision_nll_is_the_mean_negative_log_likelihood_clipped_at_1e_12():
    P = np.array([[0.8, 0.1, 0.1], [0.0, 0.5, 0.5], [0.2, 0.3, 0.5]])
    y = np.array([0, 0, 2])
    want = -(np.log(0.8) + np.log(1e-12) + np.log(0.5)) / 3
    assert decision_nll(P, y) == pytest.approx(want)
    with pytest.raises(ValueError):
        decision_nll(P, [0, 1])
    with pytest.raises(ValueError):
        decision_nll(P, [0, 1, 3])


def test_event_table_has_one_row_per_event_and_one_for_a_silent_session():
    rows = _people().copy()
    sid = rows.loc[rows["label"] != "none", "session_id"].value_counts().index[0]  # the busiest session
    one = rows[rows["session_id"] == sid]
    ev = event_table(one, _optimal())
    n_fb = int((one["label"] == "feedback").sum())
    n_demo = one.loc[one["label"] == "demonstration", "demo_id"].nunique()
    assert n_fb and n_demo and len(ev) == n_fb + n_demo and list(ev.columns) == ["session_id", *EVENT_FEATURES]
    assert set(ev["label"]) <= {1.0, 2.0}
    assert ((ev["feedback_value"] != 0) == (ev["label"] == 2)).all()
    silent = one.assign(label="none", feedback_value=pd.NA, demo_id=None, session_id="silent")
    ev2 = event_table(pd.concat([one, silent]), _optimal())
    assert (ev2["session_id"] == "silent").sum() == 1
    assert ev2.loc[ev2["session_id"] == "silent", "label"].iloc[0] == 0


def test_a_run_writes_step_rows_in_schema_v1_for_every_session(tmp_path):
    from hirlbench.data.schema import REQUIRED_COLUMNS
    from hirlbench.run.execute import RunConfig, run_benchmark
    from hirlbench.run.records import RecordStore

    out = tmp_path / "run"
    run_benchmark(RunConfig(teachers=["oracle"], tasks=["reach"], sessions=3, backend="kinematic", out=out))
    records = [r for r in RecordStore(out).read() if r["kind"] == "session"]
    files = sorted((out / "steps").glob("*.parquet"))
    sim = pd.concat([pd.read_parquet(f) for f in files if not f.name.startswith("human-")])
    assert set(REQUIRED_COLUMNS) <= set(sim.columns)
    assert sorted(sim["record_key"].unique()) == sorted(r["key"] for r in records)
    for r in records:
        rows = sim[sim["record_key"] == r["key"]]
        assert len(rows) == r["metrics"]["steps"]
        assert int((rows["label"] == "feedback").sum()) == r["metrics"]["feedback"]
    human = [f for f in files if f.name.startswith("human-")]
    assert len(human) == 1 and len(pd.read_parquet(human[0])) == len(_people())


def test_no_steps_leaves_the_conditional_realism_undefined_and_the_marginal_defined(tmp_path):
    from hirlbench.report.leaderboard import gather_records, score_groups, stream_records
    from hirlbench.run.execute import RunConfig, run_benchmark

    out = tmp_path / "run"
    run_benchmark(RunConfig(teachers=["oracle"], tasks=["reach"], sessions=3, backend="kinematic", out=out, steps=False))
    assert not (out / "steps").exists()
    rows = score_groups(gather_records(stream_records(out), steps=out).groups)
    oracle = next(r for r in rows if r["teacher"] == "oracle")
    assert oracle["realism"] is None and oracle["c2st_auc"] is None and oracle["realism_marginal"] is not None


@pytest.fixture(scope="module")
def replay_run(tmp_path_factory):
    """persona, human_rate, oracle and the replay teacher, 30 kinematic sessions of reach."""
    from hirlbench.plugin import manager
    from hirlbench.report.leaderboard import gather_records, score_groups, stream_records
    from hirlbench.run.execute import RunConfig, run_benchmark

    registry = replay_teacher.registry_with_replay()
    mp = pytest.MonkeyPatch()
    mp.setattr(manager, "get_registry", lambda: registry)
    out = tmp_path_factory.mktemp("replay") / "run"
    try:
        run_benchmark(RunConfig(teachers=["persona", "human_rate", "oracle", "replay_schedule"], tasks=["reach"],
                                sessions=30, backend="kinematic", out=out, seed=0))
        rows = score_groups(gather_records(stream_records(out), steps=out).groups, realism_resamples=50,
                            registry=registry)
    finally:
        mp.undo()
    return {r["teacher"]: r for r in rows}


def test_the_replay_teacher_is_far_below_the_generator_and_the_ceiling(replay_run):
    persona, replay, oracle, human = (replay_run[t] for t in ("persona", "replay_schedule", "oracle", "human"))
    assert replay["realism_share_of_ceiling"] <= 0.6
    assert persona["realism"] > replay["realism"]
    assert human["realism_ci_low"] <= persona["realism"]
    assert oracle["c2st_auc"] > 0.9 and oracle["realism"] < human["realism_ci_low"]
    for row in (persona, replay, oracle):
        assert row["realism_marginal"] is not None and "ks_count_feedback" in row["realism_components"]


def test_decision_nll_is_lowest_for_the_generator_and_human_rate_is_the_constant_rate(replay_run):
    persona, rate, oracle = (replay_run[t] for t in ("persona", "human_rate", "oracle"))
    assert persona["decision_nll"] < rate["decision_nll"] < oracle["decision_nll"]
    assert replay_run["replay_schedule"]["decision_nll"] is None  # it states no distribution
    assert rate["decision_nll_constant_rate"] == pytest.approx(persona["decision_nll_constant_rate"])


def test_check_teacher_checks_the_stated_distribution():
    from hirlbench.plugin.testing import ContractError, check_teacher
    from hirlbench import TeacherSpec

    class Wrong:
        def reset(self, ctx):
            pass

        def decide(self, ctx):
            return None

        def decision_distribution(self, rows, recorded):
            return np.full((len(rows), 3), 0.5)

    with pytest.raises(ContractError, match="sum to 1"):
        check_teacher(TeacherSpec(name="wrong_dist", factory=Wrong, family="scripted", description="x"), task="reach")


def test_a_session_with_feedback_and_no_demonstration_has_one_event_per_feedback():
    """Regression: a feedback-only session (huang's) indexed an empty demonstration-run table."""
    from hirlbench.data.catalog import open_dataset
    from hirlbench.data.events import event_table

    frame = open_dataset(None).frame
    both = frame.groupby("session_id")["label"].agg(lambda x: {"feedback", "demonstration"} <= set(x))
    rows = frame[frame["session_id"] == both[both].index[0]].copy()
    rows.loc[rows["label"] == "demonstration", ["label", "demo_id"]] = ["none", None]
    n_fb = int((rows["label"] == "feedback").sum())
    assert n_fb > 0
    table = event_table(rows, None)
    assert len(table) == n_fb and set(table["label"]) == {2.0} and (table["demo_length"] == 0).all()


def test_the_classifier_test_gives_the_same_scores_on_two_workers_as_in_process(monkeypatch):
    """The leaderboard fits the folds on the run's workers (joblib.parallel_config): same numbers."""
    from joblib import parallel_config

    from hirlbench.data.events import EVENT_FEATURES
    from hirlbench_metrics import c2st

    monkeypatch.setenv("HIRLBENCH_CACHE", "off")  # every fit really made, on the workers too

    rng = np.random.default_rng(4)

    def sessions(n, shift):
        return [{"fold": i % 5, "events": rng.normal(shift, 1.0, size=(int(rng.integers(3, 9)), len(EVENT_FEATURES)))}
                for i in range(n)]

    people, sim = sessions(30, 0.0), sessions(30, 0.4)
    alone = c2st.c2st_scores(sim, people)
    c2st._CACHE.clear()
    ceiling = c2st.human_ceiling(people, 30)
    with parallel_config(n_jobs=2):
        pooled = c2st._fit(sim, people, 0)
        pooled_ceiling = c2st.human_ceiling(people, 30)
    for side in ("human", "sim"):
        for a, b in zip(alone[side], pooled[side]):
            np.testing.assert_array_equal(a, b)
    assert ceiling == pooled_ceiling and ceiling["n_splits"] > 0
    assert c2st.c2st_auc(sim, people) > 0.5


def test_the_ceiling_is_kept_between_leaderboards_and_read_back_to_the_same_numbers(tmp_path, monkeypatch):
    """The people-vs-people splits are the same for every leaderboard of the same people and seed:
    computed once, kept under HIRLBENCH_CACHE, read back exactly; HIRLBENCH_CACHE=off keeps none."""
    from hirlbench.data.events import EVENT_FEATURES
    from hirlbench_metrics import c2st

    rng = np.random.default_rng(5)
    people = [{"fold": i % 5, "events": rng.normal(0.0, 1.0, size=(int(rng.integers(3, 9)), len(EVENT_FEATURES)))}
              for i in range(30)]
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    first = c2st.human_ceiling(people, 30)
    assert len(list((tmp_path / "cache" / "c2st-ceiling").glob("*.json"))) == 1

    def no_fits(pairs):
        raise AssertionError("the cached ceiling was computed again")

    monkeypatch.setattr(c2st, "_fit_many", no_fits)
    assert c2st.human_ceiling(people, 30) == first
    assert c2st.human_ceiling(people, 60)["sigma_auc"] < first["sigma_auc"]  # rescaled to the sizes, not recomputed
    with pytest.raises(AssertionError, match="computed again"):
        c2st.human_ceiling(people, 30, seed=1)  # another seed: other splits
    monkeypatch.undo()
    monkeypatch.setenv("HIRLBENCH_CACHE", "off")
    assert c2st.human_ceiling(people, 30) == first
    assert len(list((tmp_path / "cache" / "c2st-ceiling").glob("*.json"))) == 1


def test_a_classifier_tests_fits_are_kept_and_read_back_to_the_same_scores(tmp_path, monkeypatch):
    """The same events, folds and seed: the fold fits loaded from the c2st/ cache, the same scores;
    another seed fits again; HIRLBENCH_CACHE=off keeps nothing."""
    from hirlbench.data.events import EVENT_FEATURES
    from hirlbench_metrics import c2st

    rng = np.random.default_rng(6)

    def sessions(n, shift):
        return [{"fold": i % 5, "events": rng.normal(shift, 1.0, size=(int(rng.integers(3, 9)), len(EVENT_FEATURES)))}
                for i in range(n)]

    people, sim = sessions(20, 0.0), sessions(20, 0.5)
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    first = c2st._fit(sim, people, 0)
    assert len(list((tmp_path / "cache" / "c2st").glob("*.pkl"))) == 1
    real = c2st._fold_logit

    def no_fit(*args):
        raise AssertionError("a kept test was fitted again")

    monkeypatch.setattr(c2st, "_fold_logit", no_fit)
    again = c2st._fit(sim, people, 0)
    for side in ("human", "sim"):
        for a, b in zip(first[side], again[side]):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(AssertionError, match="fitted again"):
        c2st._fit(sim, people, 1)
    monkeypatch.setattr(c2st, "_fold_logit", real)
    monkeypatch.setenv("HIRLBENCH_CACHE", "off")
    off = c2st._fit(sim, people, 0)
    for side in ("human", "sim"):
        for a, b in zip(first[side], off[side]):
            np.testing.assert_array_equal(a, b)
    assert len(list((tmp_path / "cache" / "c2st").glob("*.pkl"))) == 1


def _binning_columns():
    rng = np.random.default_rng(11)
    n = 6000
    yield rng.normal(size=n), rng.random(n) ** 3  # continuous, uneven weights
    tied = np.round(rng.normal(size=n) * 40) / 7  # ~300 distinct values: percentiles land on ties
    yield tied, rng.random(n)
    holes = rng.normal(size=n)
    holes[rng.random(n) < 0.1] = np.nan  # missing values
    w = rng.random(n)
    w[rng.random(n) < 0.05] = 0.0  # zero weights
    yield holes, w
    yield rng.integers(0, 20, n).astype(float), rng.random(n)  # few values: midpoints
    yield rng.normal(size=n), None  # unweighted


@pytest.mark.skipif(not __import__("hirlbench_metrics.binning").binning.supported(),
                    reason="this scikit-learn bins without weights")
def test_the_fast_bin_edges_are_scikit_learns():
    from sklearn.ensemble._hist_gradient_boosting import binning as skl

    from hirlbench_metrics import binning

    for col, w in _binning_columns():
        want = skl._find_binning_thresholds(col, 255, w)
        got = binning.find_thresholds(col, 255, w)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
        with binning.weighted_binning():
            assert skl._find_binning_thresholds is binning.find_thresholds
        assert skl._find_binning_thresholds is not binning.find_thresholds  # put back


@pytest.mark.skipif(not __import__("hirlbench_metrics.binning").binning.supported(),
                    reason="this scikit-learn has no averaged weighted percentile")
def test_the_vectorised_percentiles_are_scikit_learns_bit_for_bit():
    from sklearn.utils.stats import _weighted_percentile

    from hirlbench_metrics.binning import averaged_percentiles

    rng = np.random.default_rng(13)
    ranks = np.linspace(0, 100, num=256)[1:-1]
    for trial in range(60):
        n = int(rng.integers(2, 3000))
        values = [rng.normal(size=n), np.round(rng.normal(size=n) * 9) / 7,  # continuous, tied
                  rng.integers(0, 3, n).astype(float), np.sort(rng.normal(size=n))][trial % 4]  # 3 values, sorted
        weights = [rng.random(n) ** 3 + 1e-9, np.ones(n), np.round(rng.random(n) * 4) + 1][trial % 3]
        want = _weighted_percentile(values, weights, ranks, average=True)
        got = averaged_percentiles(values, weights, ranks)
        assert got.tobytes() == want.tobytes(), trial
    with pytest.raises(ValueError, match="without NaN or zero weights"):
        averaged_percentiles(np.array([1.0, np.nan]), np.ones(2), ranks)
    with pytest.raises(ValueError, match="without NaN or zero weights"):
        averaged_percentiles(np.array([1.0, 2.0]), np.array([1.0, 0.0]), ranks)


def test_a_classifier_fitted_with_the_fast_edges_is_scikit_learns():
    from sklearn.ensemble import HistGradientBoostingClassifier

    from hirlbench_metrics.binning import weighted_binning

    rng = np.random.default_rng(12)
    X = np.column_stack([c for c, _ in _binning_columns()])
    y = (np.nan_to_num(X[:, 0]) + rng.normal(size=len(X)) > 0.3).astype(int)
    w = rng.random(len(X)) + 0.1
    params = dict(max_iter=20, max_leaf_nodes=15, random_state=0)
    want = HistGradientBoostingClassifier(**params).fit(X, y, sample_weight=w).predict_proba(X)
    with weighted_binning():
        got = HistGradientBoostingClassifier(**params).fit(X, y, sample_weight=w).predict_proba(X)
    assert got.tobytes() == want.tobytes()
