"""Batched teachers and learners: the array path gives each session exactly the per-session numbers.

Every run below is made twice with the same seeds: batched (the kinematic batch env; the
teachers' ``decide_batch`` and the learners' batch implementation) and per session (each seed
alone on the single ``GridEnv``, where teachers decide with ``decide`` and the learner is the
scalar one). Rows, outcomes, traces and content sources must be equal.
"""

from __future__ import annotations

import numpy as np
import pytest

from hirlbench import LearnerSpec
from hirlbench.sim.rng import BlockUniforms
from hirlbench.sim.teaching import BatchAnswers
from hirlbench.plugin.manager import get_registry
from hirlbench.run.records import session_trace
from hirlbench.sim.session import SessionConfig, run_session, run_sessions
from hirlbench_panda.envs import GridEnv
from hirlbench_teachers.persona import PersonaTeacher
from hirlbench_teachers.bpref import BPrefTeacher
from hirlbench_teachers.huang import HuangTeacher

REG = get_registry()
TASKS = ("reach", "reach_obstacle", "sequential")
BATCHED_TEACHERS = ("oracle", "oracle_importance", "oracle_mistake", "huang", "bpref_stoc", "bpref_mistake",
                    "bpref_skip", "bpref_myopic", "persona")
LEARNERS = ("advise", "q_learning", "reward_shaping", "action_biasing", "control_sharing")


def _no_scalar_decide(monkeypatch, cls):
    def refuse(self, ctx):
        raise AssertionError(f"{cls.__name__}.decide called in a batched run")

    monkeypatch.setattr(cls, "decide", refuse)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("teacher", BATCHED_TEACHERS)
def test_a_batched_teacher_gives_the_per_session_records(task, teacher, monkeypatch):
    """Full-length sessions (budgets run out), batched vs one at a time through ``decide``."""
    seeds = list(range(6))
    config = SessionConfig(feedback_budget=40, demo_budget=30)
    spec = REG.teacher(teacher)
    cls = type(spec.build())
    with monkeypatch.context() as mp:
        _no_scalar_decide(mp, cls)
        batched = run_sessions(task, teacher, seeds, config, record_rows=True, batch_size=4)
    for seed, b in zip(seeds, batched):
        one = run_session(GridEnv(task), spec.build(), seed, config, task_name=task, session_id=b["session_id"])
        assert b["outcome"] == one.outcome
        assert b["trace"] == session_trace(one.rows)
        assert b["rows"].equals(one.rows)
    assert sum(r["outcome"]["feedback"] + r["outcome"]["demonstrations"] for r in batched) > 0


def test_sessions_with_different_parameters_in_one_batch():
    """One teacher object per session, each with its own parameters (delays, segments, ...)."""
    config = SessionConfig(time_limit_s=300)
    kinds = [
        lambda: [HuangTeacher(frequency=f, delay=d, strictness=st, bias=b, accuracy=a)
                 for f, d, st, b, a in [(0.5, 1, 1.0, 0.2, 0.9), (0.9, 0, 0.0, 0.0, 1.0), (1.0, 7, 1.0, 0.5, 0.6),
                                        (0.3, 3, -1.0, 0.1, 0.8)]],
        lambda: [BPrefTeacher(beta=b, eps_mistake=e, eps_skip=k, gamma=g, segment=s, frequency=f, discount=dc)
                 for b, e, k, g, s, f, dc in [(None, 0.0, 0.0, 1.0, 1, 1.0, None), (2.0, 0.1, 0.0, 0.9, 20, 0.7, None),
                                              (None, 0.0, 0.1, 0.8, 50, 1.0, 0.95), (0.5, 0.2, 0.05, 1.0, 3, 0.5, 0.5)]],
        lambda: [PersonaTeacher(participant_seed=k) for k in (0, 1, 2)] + [PersonaTeacher(None, budget_awareness=1.3)],
    ]
    for make in kinds:
        batched = run_sessions("sequential", make(), range(4), config, record_rows=True)
        for seed, (b, t) in enumerate(zip(batched, make())):
            one = run_session(GridEnv("sequential"), t, seed, config, session_id=b["session_id"])
            assert b["outcome"] == one.outcome and b["rows"].equals(one.rows)


def test_the_batched_persona_keeps_the_per_session_trace():
    config = SessionConfig(time_limit_s=400)
    teachers = [PersonaTeacher(None) for _ in range(5)]
    run_sessions("reach_obstacle", teachers, range(5), config)
    for seed, t in enumerate(teachers):
        alone = PersonaTeacher(None)
        run_session(GridEnv("reach_obstacle"), alone, seed, config, record_rows=False)
        assert t.trace == alone.trace and len(t.trace) > 100
    assert any(d is not None for t in teachers for *_, d in t.trace.values())  # reactions were drawn


@pytest.mark.parametrize("name", LEARNERS)
@pytest.mark.parametrize("teacher", ["oracle", "huang", "persona"])
def test_a_batched_learner_gives_the_scalar_learner_records(name, teacher):
    """The batch implementation vs the same learner spec without one, both in the engine on the batch env."""
    spec = REG.learner(name)
    assert spec.batch_factory is not None
    scalar_only = LearnerSpec(name=f"{name}_scalar", factory=spec.factory, family=spec.family, description="d",
                              params=spec.params, version=spec.version)
    seeds = list(range(5))
    a = run_sessions("sequential", teacher, seeds, SessionConfig(learner=name, time_limit_s=300), record_rows=True)
    b = run_sessions("sequential", teacher, seeds, SessionConfig(learner=scalar_only, time_limit_s=300),
                     record_rows=True)
    for x, y in zip(a, b):
        assert x["outcome"] == y["outcome"] and x["rows"].equals(y["rows"])


@pytest.mark.parametrize("name", ["reward_shaping", "control_sharing"])
def test_a_batched_learner_equals_the_scalar_learner_alone_on_the_single_env(name):
    config = SessionConfig(learner=name, time_limit_s=250, learner_params={"beta_decay": 0.99})
    batched = run_sessions("reach_obstacle", "bpref_stoc", range(3), config, record_rows=True)
    for seed, b in enumerate(batched):
        one = run_session(GridEnv("reach_obstacle"), REG.teacher("bpref_stoc").build(), seed, config,
                          session_id=b["session_id"])
        assert b["outcome"] == one.outcome and b["rows"].equals(one.rows)


def test_the_learner_view_reads_a_batched_learner_as_the_scalar_one():
    from hirlbench_learners.human_reward import BatchHumanReward, make_action_biasing

    index = {"s": 0, "t": 1}
    batch = BatchHumanReward(2, index, [np.random.default_rng(1), np.random.default_rng(2)], "action_biasing")
    scalar = make_action_biasing(rng=np.random.default_rng(1))
    for lr, i in ((scalar, None), (batch, 0)):
        if i is None:
            lr.observe("s", 2, -1.0, "t", False)
            lr.receive_feedback("s", 2, +1)
        else:
            lr.observe(np.array([0]), np.array([0]), np.array([2]), np.array([-1.0]), np.array([1]), np.array([False]))
            lr.receive_feedback(np.array([0]), np.array([0]), np.array([2]), np.array([1]))
    row = batch.source(0)
    np.testing.assert_array_equal(row.action_probabilities("s"), scalar.action_probabilities("s"))
    np.testing.assert_array_equal(row.q_values("s"), scalar.q_values("s"))
    np.testing.assert_array_equal(row.human_reward("s"), scalar.human_reward("s"))
    assert row.beta_now == scalar.beta_now


def test_block_uniforms_keep_the_stream_across_blocks_and_syncs():
    ref = np.random.default_rng(7)
    rng = np.random.default_rng(7)
    u = BlockUniforms([rng], block=10)
    got, want = [], []
    for step in range(40):
        got.extend(u.draw(np.array([0]), 3)[0].tolist())
        want.extend(ref.random(3).tolist())
        if step % 7 == 3:  # other kinds of draw in between, from the synced generator
            assert u.sync(0).normal() == ref.normal()
            assert u.sync(0).integers(6) == ref.integers(6)  # a 32-bit draw: half an output kept for the next
        if step % 7 == 5:
            assert u.sync(0).integers(6) == ref.integers(6)  # the kept half
    assert got == want


def test_malformed_batch_answers_are_refused():
    from hirlbench.sim.teaching import InvalidDecision

    class Bad:
        def reset(self, ctx):
            pass

        @staticmethod
        def decide_batch(teachers, batch):
            return BatchAnswers(np.full(len(teachers), 2), np.full(len(teachers), 5))

    with pytest.raises(InvalidDecision, match="feedback values"):
        run_sessions("reach", [Bad(), Bad()], range(2), SessionConfig(time_limit_s=10))


def test_generators_seeded_in_a_batch_are_numpys_own():
    from hirlbench.sim.rng import batch_generators
    from hirlbench.sim.session import session_seeds

    parents = [np.random.SeedSequence(0, spawn_key=(2**32 - 5, i)) for i in range(50)]
    parents += [np.random.SeedSequence(7), np.random.SeedSequence(2**70, spawn_key=(2**40, 3)),
                np.random.SeedSequence([1, 2]), np.random.SeedSequence(3, pool_size=8)]
    made = batch_generators([(p.entropy, tuple(p.spawn_key), p.pool_size) for p in parents], [1, 2, 3])
    for k, p in enumerate(parents):
        ref = session_seeds(p)
        for gens, name in zip(made, ("learner", "teacher", "eval")):
            want = np.random.default_rng(ref[name])
            assert gens[k].bit_generator.state == want.bit_generator.state
            assert gens[k].integers(2**62, size=3).tolist() == want.integers(2**62, size=3).tolist()
    assert made[0][0].bit_generator.seed_seq.spawn(1)[0].entropy == 0  # the real SeedSequence behind it


@pytest.mark.parametrize("m", [1, 3, 400])
def test_the_advise_kernels_give_numpys_numbers_bit_for_bit(m):
    """The shaped draw and the Q-learning update in numba vs the NumPy formulas they replace, on
    tables of every kind of entry (ties, large and tiny Q gaps, deltas up to the table's edge)."""
    from hirlbench.sim.kernels import shaped_draws
    from hirlbench.sim.rng import inverse_cdf
    from hirlbench_learners.advise import BatchAdvise

    rng = np.random.default_rng(m)
    n_states = 7
    b = BatchAdvise(m, {str(k): k for k in range(n_states)}, [np.random.default_rng(k) for k in range(m)], tau=0.2)
    q = rng.normal(-5, 3, b.q.shape) * 10.0 ** rng.integers(-3, 2, b.q.shape)
    b.q[:] = np.where(rng.random(b.q.shape) < 0.5, np.round(q), q)  # ties too
    b.delta[:] = np.clip(rng.integers(-3, 4, b.delta.shape) * rng.choice([1, 1, 1, 50, 400], b.delta.shape),
                         -b.ADVISE_TABLE, b.ADVISE_TABLE)
    idx = np.arange(m)
    for step in range(30):
        s = rng.integers(0, n_states, m)
        b._uniforms = BlockUniforms([np.random.default_rng(k + 100 * step) for k in range(m)])
        ref = BlockUniforms([np.random.default_rng(k + 100 * step) for k in range(m)])
        p = b.policy(idx, s)
        np.testing.assert_array_equal(b.act(idx, s), inverse_cdf(p, ref.draw(idx)))
        cdf, rows = np.empty((m, 6)), idx * n_states + s
        want = np.cumsum(p, axis=1)
        want /= want[:, -1:]
        assert shaped_draws(b._boltzmann(rows), b._d2, rows, b._advise, b._offset, np.zeros(m), np.empty(m, np.int64), cdf) < 0
        assert cdf.tobytes() == want.tobytes()  # what the draw compares the uniform with, bit for bit
        a, r, s2 = rng.integers(0, 6, m), rng.normal(-1, 2, m), rng.integers(0, n_states, m)
        done = rng.random(m) < 0.2
        q = b.q.copy().reshape(m * n_states, 6)  # the NumPy update, on a copy
        rows = idx * n_states + s
        target = np.where(done, r, r + b.params.gamma * q[idx * n_states + s2].max(axis=1))
        q[rows, a] = q[rows, a] + b.params.alpha * (target - q[rows, a])
        b.observe(idx, s, a, r, s2, done)
        assert b.q.reshape(m * n_states, 6).tobytes() == q.tobytes()
    b.delta[0, 0] = b.ADVISE_TABLE + 1  # beyond the table: the NumPy formula
    s = np.zeros(m, np.int64)
    b._uniforms, ref = (BlockUniforms([np.random.default_rng(k) for k in range(m)]) for _ in range(2))
    with np.errstate(over="ignore"):
        np.testing.assert_array_equal(b.act(idx, s), inverse_cdf(b.policy(idx, s), ref.draw(idx)))


def test_tie_breaks_replayed_in_numba_are_numpys_integers():
    """The evaluation's tie-breaks from fresh streams' seed words (numba PCG64 + Lemire) vs ``Generator.integers``
    one call at a time: small k, k whose draws are often rejected, the kept half of a 64-bit output."""
    from hirlbench.sim.rng import GreedyCache, TieBreaker
    from hirlbench.sim.session import _LazyRngs, _SessionStreams, _seed_batch, session_seeds

    seeds = [np.random.SeedSequence(5, spawn_key=(2**32 - 5, i)) for i in range(6)] + [np.random.SeedSequence(2**70)]

    def lazy():
        streams = [_SessionStreams(s) for s in seeds]
        _seed_batch(streams)
        return _LazyRngs(streams, "eval")

    rngs = lazy()
    ties = TieBreaker(rngs)
    assert ties.pcg is not None and rngs._made == [None] * len(seeds)  # replayed without making a generator
    ref = [np.random.default_rng(session_seeds(s)["eval"]) for s in seeds]
    rng = np.random.default_rng(0)
    for step in range(300):
        idx = np.flatnonzero(rng.random(len(seeds)) < 0.6)
        k = rng.choice([2, 3, 5, 6, 2**31 + 1, 2**32 - 1], len(idx))
        assert ties.integers(idx, k).tolist() == [ref[i].integers(0, n) for i, n in zip(idx.tolist(), k.tolist())]
    # the greedy cache's fused draw, against the same cache on generators (the random_raw blocks)
    best = lambda idx, s: (np.arange(6) * (s[:, None] + 1)) % 3 == 0  # noqa: E731 - sets of 1 to 3 actions
    fast, slow = (GreedyCache(len(seeds), 4, TieBreaker(r), best) for r in (lazy(), [np.random.default_rng(session_seeds(s)["eval"]) for s in seeds]))
    assert fast.ties.pcg is not None and slow.ties.pcg is None
    for step in range(200):
        idx = np.flatnonzero(rng.random(len(seeds)) < 0.7)
        s = rng.integers(0, 4, len(idx))
        assert fast.greedy(idx, s).tolist() == slow.greedy(idx, s).tolist()
    used = lazy()
    used[3].random()  # a stream drawn from: no replay from the seed words
    assert used.fresh_seed_words() is None and TieBreaker(used).pcg is None


def test_the_greedy_evaluations_best_sets_are_numpys():
    """BatchAdvise's best-action rows in one kernel call vs the NumPy rule on its policy (ties within GREEDY_TIE)."""
    from hirlbench.sim.learner import GREEDY_TIE
    from hirlbench_learners.advise import BatchAdvise, BatchTabular

    rng = np.random.default_rng(3)
    m, n_states = 300, 5
    b = BatchAdvise(m, {str(k): k for k in range(n_states)}, [np.random.default_rng(k) for k in range(m)])
    b.q[:] = np.round(rng.normal(-5, 2, b.q.shape), 1)  # ties, and near-ties at every scale
    b.q[:, :, 1] = b.q[:, :, 0] + rng.choice([0.0, 1e-12, 1e-9, 1e-6], (m, n_states))
    b.delta[:] = rng.integers(-2, 3, b.delta.shape)
    idx, s = np.arange(m), rng.integers(0, n_states, m)
    p = b.policy(idx, s)
    want = p >= p.max(axis=1, keepdims=True) - GREEDY_TIE
    assert (want.sum(axis=1) > 1).any()  # some rows tie
    np.testing.assert_array_equal(b._best(idx, s), want)
    np.testing.assert_array_equal(BatchTabular._best(b, idx, s), want)
