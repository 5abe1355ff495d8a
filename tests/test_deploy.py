"""Deployment: the content policy's sources, budgets, decision modes, human_rate."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from hirlbench import Demonstration, Feedback
from hirlbench.fit.deploy import ContentPolicy, DeployedTeacher, answer
from hirlbench_teachers.human_rate import HumanRateTeacher
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig, run_session
from hirlbench.sim.teaching import DEMONSTRATION, FEEDBACK, NONE

REG = get_registry()


def _rows(records):
    cols = ["session_id", "episode", "step", "state_key", "action", "label", "feedback_value", "demo_id"]
    frame = pd.DataFrame.from_records(records, columns=cols)
    frame["feedback_value"] = frame["feedback_value"].astype("Int64")
    frame.insert(0, "participant_id", "P01")
    return frame


#: s1: feedback on (s1, 0) twice good, (s1, 1) once bad; s2: only state-level feedback (net good);
#: a demonstration [2, 2, 3] starting in s3; a tie (+1 -1) on (s4, 5).
FRAME = _rows([
    ("a", 1, 1, "s1", 0, "feedback", 1, None),
    ("a", 1, 2, "s1", 0, "feedback", 1, None),
    ("a", 1, 3, "s1", 1, "feedback", -1, None),
    ("a", 1, 4, "s2", 4, "feedback", 1, None),
    ("a", 1, 5, "s2", 3, "feedback", 1, None),
    ("a", 1, 6, "s2", 2, "feedback", -1, None),
    ("a", 1, 7, "s3", 2, "demonstration", None, "a-d1"),
    ("a", 1, 8, "x", 2, "demonstration", None, "a-d1"),
    ("a", 1, 9, "y", 3, "demonstration", None, "a-d1"),
    ("a", 1, 10, "s4", 5, "feedback", 1, None),
    ("a", 1, 11, "s4", 5, "feedback", -1, None),
    ("a", 1, 12, "s5", 0, "none", None, None),
])


class FakeEnv:
    def optimal_actions(self):
        return [4]

    def expert_path(self, n):
        return [4] * n

    def expert_action(self):
        return 4


def test_feedback_comes_from_state_action_then_state_then_progress():
    policy = ContentPolicy.from_frame(FRAME)
    env = FakeEnv()
    assert policy.feedback(env, "s1", 0) == (1, "state_action")
    assert policy.feedback(env, "s1", 1) == (-1, "state_action")
    assert policy.feedback(env, "s2", 5) == (1, "state")  # net +1 over s2
    # no recorded label for this state: the progress rule (good iff on a shortest path)
    assert policy.feedback(env, "s9", 4) == (1, "progress")
    assert policy.feedback(env, "s9", 0) == (-1, "progress")
    # a tie is no majority: (s4, 5) has +1 -1, and so does s4 overall -> the progress rule
    assert policy.feedback(env, "s4", 5) == (-1, "progress")


def test_demonstrations_are_replayed_by_start_state_else_drawn_from_the_recorded_moves():
    policy = ContentPolicy.from_frame(FRAME)
    rng = np.random.default_rng(0)
    assert policy.demonstration(FakeEnv(), "s3", rng, 150) == ([2, 2, 3], "replay")
    assert policy.demonstration(FakeEnv(), "s3", rng, 2) == ([2, 2], "replay")  # budget cuts it
    actions, source = policy.demonstration(FakeEnv(), "s9", rng, 150)  # keys are not cells here
    assert source == "random" and set(actions) <= {2, 3} and 1 <= len(actions) <= 12
    assert policy.demo_length_mean == 3.0


def test_label_share_counts_decision_points_not_demonstration_rows():
    share = ContentPolicy.from_frame(FRAME).label_share
    # 12 rows, 2 of them continue a demonstration: 10 decision points, 1 demonstration start
    assert share["demonstration"] == pytest.approx(1 / 10)
    assert share["feedback"] == pytest.approx(8 / 10)


class _Ctx:
    def __init__(self, demo_left=5, fb_left=5):
        self.env = FakeEnv()
        self.state_key = "s1"
        self.learner_action = 0
        self.demo_budget_left = demo_left
        self.feedback_budget_left = fb_left
        self.features = np.zeros(6)


def test_answers_respect_the_budgets_and_count_their_sources():
    policy = ContentPolicy.from_frame(FRAME)
    rng, sources = np.random.default_rng(0), Counter()
    assert answer(FEEDBACK, _Ctx(), policy, rng, sources) == Feedback(1)
    assert answer(FEEDBACK, _Ctx(fb_left=0), policy, rng, sources) is None
    assert isinstance(answer(DEMONSTRATION, _Ctx(), policy, rng, sources), Demonstration)
    assert answer(DEMONSTRATION, _Ctx(demo_left=0), policy, rng, sources) is None
    assert answer(NONE, _Ctx(), policy, rng, sources) is None
    assert sources == {"feedback_state_action": 1, "demo_random": 1}


class _Fixed:
    """A predictor with fixed probabilities (the deployed-model interface)."""

    def __init__(self, proba):
        self.proba = np.asarray([proba], dtype=float)

    def predict_proba(self, X):
        return self.proba

    def predict_label(self, proba, x):
        return int(np.argmax(proba[0]))


def _session(teacher, seed=0):
    env = REG.task("reach").make(backend="kinematic")
    return run_session(env, teacher, seed=seed, config=SessionConfig(time_limit_s=200))


def test_argmax_follows_the_model_and_sample_draws_from_it():
    from hirlbench.fit.deploy import ValenceModel

    policy = ContentPolicy.from_frame(FRAME)  # FRAME has no feature columns: give it a valence model
    policy.valence = ValenceModel.fit(None, np.zeros((1, 6)), np.array([1]))
    quiet = _session(DeployedTeacher(_Fixed([0.6, 0.1, 0.3]), policy, "argmax")).outcome
    assert quiet["demo_steps"] == 0 and quiet["feedback"] == 0
    sampled = _session(DeployedTeacher(_Fixed([0.6, 0.1, 0.3]), policy, "sample")).outcome
    assert sampled["feedback"] > 10 and sampled["demonstrations"] > 2
    with pytest.raises(ValueError, match="decision"):
        DeployedTeacher(_Fixed([1, 0, 0]), policy, "greedy")


def test_human_rate_intervenes_at_the_datasets_decision_point_rates():
    frame = REG.dataset("hirl-synth-v1")
    from hirlbench.data.catalog import open_dataset

    policy = ContentPolicy.from_frame(open_dataset(frame.name).frame)
    env = REG.task("reach").make(backend="kinematic")
    res = run_session(env, HumanRateTeacher(), seed=1, config=SessionConfig(time_limit_s=600, feedback_budget=10_000),
                      extra={"content_policy": policy})
    rows = res.rows
    from hirlbench.data.structure import decision_points

    decided = rows[decision_points(rows)]
    assert abs((decided["label"] == "feedback").mean() - policy.label_share["feedback"]) < 0.04
    with pytest.raises(ValueError, match="needs a dataset"):
        run_session(env, HumanRateTeacher(), seed=1)


# -- the learned content model (issue 23) --------------------------------------------------------


def _feedback_frame(n=200, seed=0):
    """Feedback rows whose sign is +1 on good moves 85 % of the time, -1 on bad ones 85 %."""
    rng = np.random.default_rng(seed)
    good = rng.random(n) < 0.5
    value = np.where(rng.random(n) < 0.85, np.where(good, 1, -1), np.where(good, -1, 1))
    frame = pd.DataFrame({
        "participant_id": "P01", "session_id": "a", "episode": 1, "step": np.arange(1, n + 1),
        "state_key": [f"c{i % 7}" for i in range(n)], "action": np.where(good, 4, 0), "label": "feedback",
        "feedback_value": pd.array(value, dtype="Int64"), "demo_id": None,
        "cum_demo_steps": 0, "demo_budget": 150, "cum_feedback": np.arange(n), "feedback_budget": 300,
        "t_episode": rng.random(n) * 30, "t_session": np.arange(n, dtype=float), "distance_to_goal": rng.random(n),
        "cum_reward": -rng.random(n) * 10,
    })
    optimal = {f"c{i}": frozenset({4}) for i in range(7)}
    return frame, optimal


def test_the_valence_model_says_good_moves_are_good():
    frame, optimal = _feedback_frame()
    policy = ContentPolicy.from_frame(frame, optimal)
    assert policy.valence is not None and policy.valence.uses_good
    x = np.zeros(6)
    assert policy.learned_feedback("model", True, "c9", 4, x) == (1, "valence_model")
    assert policy.learned_feedback("model", False, "c9", 0, x) == (-1, "valence_model")


def test_lookup_content_answers_from_the_record_then_the_valence_model_never_a_coin_flip():
    frame, optimal = _feedback_frame()
    policy = ContentPolicy.from_frame(frame, optimal)
    state, action = next(iter(policy.feedback_by_state_action))
    want = policy.feedback_by_state_action[(state, action)]
    assert policy.learned_feedback("lookup", action == 4, state, action, np.zeros(6)) == (want, "state_action")
    # an unrecorded (state, move): the valence model, whatever the state's own majority says
    assert policy.learned_feedback("lookup", True, "c9", 4, np.zeros(6)) == (1, "valence_model")


def test_feedback_of_one_sign_only_gives_a_constant_valence_model():
    frame, optimal = _feedback_frame()
    frame["feedback_value"] = pd.array([1] * len(frame), dtype="Int64")
    policy = ContentPolicy.from_frame(frame, optimal)
    assert policy.valence.constant == 1
    assert policy.learned_feedback("model", False, "c1", 0, np.zeros(6)) == (1, "valence_model")


def test_a_learned_teacher_answers_feedback_with_the_valence_model_and_counts_it():
    frame, optimal = _feedback_frame()
    policy = ContentPolicy.from_frame(frame, optimal)
    sources = Counter()
    ctx = _Ctx()
    ctx.learner_action = 4  # FakeEnv's good move
    assert answer(FEEDBACK, ctx, policy, np.random.default_rng(0), sources, "model") == Feedback(1)
    assert sources == {"feedback_valence_model": 1}
    with pytest.raises(ValueError, match="content"):
        DeployedTeacher(_Content(_Fixed([1, 0, 0]), "coin"), policy, "argmax")


class _Content:
    """A predictor carrying a content option."""

    def __init__(self, inner, content):
        self.inner, self.content = inner, content

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_valence_agreement_with_held_out_people_is_cross_fitted_and_beats_the_lookup():
    from hirlbench.data.catalog import open_dataset
    from hirlbench.fit.deploy import valence_agreement
    from hirlbench.fit.evaluate import participant_folds

    frame = open_dataset("hirl-synth-v2").frame
    folds = participant_folds(frame, 5, 0)
    model = valence_agreement(frame, folds, "model")
    lookup = valence_agreement(frame, folds, "lookup")
    assert model["n"] == lookup["n"] == int((frame["label"] == "feedback").sum())
    assert set(model["by_source"]) == {"valence_model"}
    assert set(lookup["by_source"]) == {"state_action", "valence_model"}
    assert model["agreement"] >= 0.75
    with pytest.raises(ValueError, match="content"):
        valence_agreement(frame, folds, "coin")


class _Personal(_Fixed):
    """A personalised predictor: population probabilities and two people's effects."""

    person_effects = np.array([[-3.0, 0.0], [3.0, 0.0]])
    rule = None

    def population_proba(self, X):
        return np.repeat(self.proba, len(X), axis=0)


def test_a_personalised_teacher_draws_a_person_per_session_and_decides_with_their_probabilities():
    from hirlbench.fit.deploy import decide_labels
    from hirlbench.fit.calibration import personalise

    policy = ContentPolicy.from_frame(FRAME)
    predictor = _Personal([0.7, 0.1, 0.2])
    people = set()
    for seed in range(12):
        teacher = DeployedTeacher(predictor, policy, "sample")
        teacher.reset(SimpleNamespace(rng=np.random.default_rng(seed)))
        people.add(teacher.person)
        np.testing.assert_array_equal(teacher.effect, predictor.person_effects[teacher.person])
    assert people == {0, 1}
    # argmax on the person's probabilities: the quiet person never intervenes, the active one does
    X = np.zeros((2, 6))
    labels = decide_labels(predictor, "argmax", X, None, predictor.person_effects)
    P = personalise(predictor.population_proba(X), predictor.person_effects)
    np.testing.assert_array_equal(labels, np.argmax(P, axis=1))
    assert labels.tolist() == [0, 2]


def test_the_fitted_reference_deploys_the_content_options_of_the_compiled_model():
    """``run --no-compile`` deploys a model's own content options (a ``paper_*`` teacher's valence
    lookup), not the defaults: FittedPredictor states them as CompiledModel does."""
    from types import SimpleNamespace

    from hirlbench.fit.compile import FittedPredictor

    model = SimpleNamespace(content="lookup", features="history", demo_content="model")
    fitted = FittedPredictor(model)
    assert (fitted.content, fitted.features, fitted.demo_content) == ("lookup", "history", "model")
    plain = FittedPredictor(SimpleNamespace())
    assert (plain.content, plain.features, plain.demo_content) == ("model", "paper", "lookup")
