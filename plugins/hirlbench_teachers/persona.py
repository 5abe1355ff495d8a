"""Persona teachers, version 2: scripted human-like teachers grounded in published human statistics.

A persona is one participant's parameter set, drawn from a population (:func:`sample_persona`)
by its participant seed. Every parameter, its population distribution and its source (a paper, a
public dataset's statistic, or "assumption") is documented in ``docs/persona-teachers.md``.

What a persona does, in short (the formulas are in the docs):

- It watches the learner's chosen move and judges it (good = on a shortest path) correctly with
  its ``accuracy``; its feedback is about that move and is logged on that move's row (the study
  GUI credits a key press to the move the person reacted to). Its reaction delay in seconds is
  drawn per press around the person's median and recorded; while a slow reaction is still under
  way, the person cannot react to the next move(s).
- Its teaching style (Loftin et al.: reward-focused, punishment-focused, balanced, inactive; plus
  demonstration-leaning) is a per-person mixture; it sets how readily the person reacts to moves
  judged good versus bad, hence the share of positive feedback.
- Feedback thins out as the learner's recent moves improve (Knox & Stone), comes in bursts after
  a first reaction and after salient moves (a move away from the goal, into the obstacle, or the
  end of a run of good moves), and ramps up over a warm-up that is longer in the plain reaching
  task (the paper's Fig. 5: people watch first, then intervene more).
- Demonstrations follow stagnation (moves without getting closer) and repeated failure
  (episodes already lost in this session).
- Budgets: people who pace themselves scale their rates with the budget left; others spend until
  the budget binds.

:meth:`PersonaTeacher.decide` keeps the probabilities it decided with per session step
(``trace``), which the dataset generator writes as the optional columns ``p_none``,
``p_demonstration``, ``p_feedback`` (and ``reaction_delay_s`` on feedback rows).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hirlbench import Demonstration, Feedback, SessionContext, StepContext
from hirlbench.sim.rng import BlockUniforms
from hirlbench.sim.teaching import DEMONSTRATION, FEEDBACK, BatchAnswers
from hirlbench_teachers.persona_base import PersonaBase
from hirlbench_teachers.expert import decide_with_rows, move_improvements

#: Loftin et al.'s trainer strategies plus a demonstration-leaning style
STYLES: tuple[str, ...] = ("reward_focused", "punishment_focused", "balanced", "inactive", "demonstration_leaning")
#: style -> (positive share it aims at, feedback activity, demonstration activity)
STYLE_PROTOTYPES: dict[str, tuple[float, float, float]] = {
    "reward_focused": (0.84, 1.0, 0.8),
    "punishment_focused": (0.38, 1.0, 0.9),
    "balanced": (0.66, 1.0, 1.0),
    "inactive": (0.66, 0.3, 0.35),
    "demonstration_leaning": (0.66, 0.5, 2.2),
}
#: Dirichlet concentration of the per-person style mixture (small: one style usually dominates)
STYLE_ALPHA: dict[str, float] = {
    "reward_focused": 0.30,
    "punishment_focused": 0.10,
    "balanced": 0.40,
    "inactive": 0.12,
    "demonstration_leaning": 0.18,
}

#: share of the moves a person perceives as good that the style calibration assumes
Q_REF = 0.26
#: CHARM: median delay 1.13 s in a session's first half, 0.88 s in its second (log ratio / 0.5)
DELAY_PRACTICE = 2.0 * math.log(1.13 / 0.88)
#: within-person log-sd of the reaction delay (CHARM: event p10/p90 0.45/2.38 s around 1.01 s,
#: i.e. total log-sd ~0.65, of which ~0.35 between people)
DELAY_LOG_SD_WITHIN = 0.55
MAX_P_FEEDBACK = 0.9


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


@dataclass(frozen=True)
class Persona:
    """One participant's teaching parameters (see docs/persona-teachers.md)."""

    style: str  #: the dominant style of the mixture
    style_weights: tuple[float, ...]  #: mixture weights over :data:`STYLES`
    positive_share: float  #: share of feedback the person aims to give as "good" (CHARM spread)
    accuracy: float  #: probability the person judges a move correctly
    feedback_rate: float  #: base probability of reacting to a move, per decision point
    demo_rate: float  #: base probability of starting a demonstration, per decision point
    delay_median_s: float  #: the person's median reaction delay (CHARM per-person medians)
    burst_gain: float  #: feedback-rate multiplier right after a reaction (bursts)
    burst_decay: float  #: per-move decay of the burst multiplier's excess
    salience_gain: float  #: feedback-rate multiplier on a salient move
    thinning: float  #: feedback rate x (1 - thinning * recent share of good moves) (Knox & Stone)
    warmup_plain_s: float  #: warm-up in a task without obstacle or sub-goals (paper Fig. 5, task 1)
    warmup_structured_s: float  #: warm-up in a task with an obstacle or sub-goals
    stuck_gain: float  #: demonstration rate x (1 + stuck_gain * min(moves without progress / 5, 4))
    fail_gain: float  #: demonstration rate x (1 + fail_gain * min(episodes lost so far, 4))
    demo_mean: float  #: mean demonstration length (moves)
    demo_sd: float  #: sd of the demonstration length
    demo_noise: float  #: probability a demonstrated move is not a shortest-path move
    budget_awareness: float  #: rates x (budget left share) ** budget_awareness; 0 = spends freely
    value_drift: float  #: good/bad reaction ratio x exp(-value_drift * t / time limit) (CHARM drift)

    def as_dict(self) -> dict:
        return asdict(self)


def sample_persona(participant_seed: int) -> Persona:
    """Draw one participant's persona from the population, reproducibly from its seed."""
    rng = np.random.default_rng(np.random.SeedSequence([int(participant_seed), 0x9E76]))
    weights = rng.dirichlet([STYLE_ALPHA[s] for s in STYLES])
    weights = np.maximum(weights, 0.0)
    protos = np.array([STYLE_PROTOTYPES[s] for s in STYLES])
    logit_pos = float(weights @ np.array([_logit(p) for p in protos[:, 0]]))
    fb_activity = float(weights @ protos[:, 1])
    demo_activity = float(weights @ protos[:, 2])
    return Persona(
        style=STYLES[int(np.argmax(weights))],
        style_weights=tuple(round(float(w), 6) for w in weights),
        positive_share=_sigmoid(logit_pos + rng.normal(0.0, 0.35)),
        accuracy=float(np.clip(rng.beta(12.0, 1.8), 0.7, 0.99)),
        feedback_rate=float(0.11 * fb_activity * rng.lognormal(0.0, 0.85)),
        demo_rate=float(0.0037 * demo_activity * rng.lognormal(0.0, 0.5)),
        delay_median_s=float(np.clip(rng.lognormal(math.log(1.0), 0.35), 0.55, 2.4)),
        burst_gain=float(rng.uniform(2.0, 5.0)),
        burst_decay=float(rng.uniform(0.4, 0.75)),
        salience_gain=float(rng.uniform(1.5, 3.0)),
        thinning=float(rng.uniform(0.3, 0.8)),
        warmup_plain_s=float(rng.uniform(90.0, 300.0)),
        warmup_structured_s=float(rng.uniform(10.0, 80.0)),
        stuck_gain=float(rng.uniform(0.4, 1.5)),
        fail_gain=float(rng.uniform(0.2, 1.0)),
        demo_mean=float(rng.uniform(3.0, 7.0)),
        demo_sd=float(rng.uniform(0.5, 2.0)),
        demo_noise=float(rng.uniform(0.0, 0.1)),
        budget_awareness=0.0 if rng.random() < 0.5 else float(rng.uniform(0.5, 2.0)),
        value_drift=float(rng.uniform(0.0, 0.8)),
    )


def reaction_rates(positive_share: float) -> tuple[float, float]:
    """(rate multiplier for moves perceived good, for moves perceived bad), mean 1 at :data:`Q_REF`.

    The ratio rho = r_good / r_bad is set so that a person who perceives a share ``Q_REF`` of the
    moves as good gives a share ``positive_share`` of positive feedback.
    """
    rho = positive_share * (1.0 - Q_REF) / ((1.0 - positive_share) * Q_REF)
    return 2.0 * rho / (1.0 + rho), 2.0 / (1.0 + rho)


class PersonaTeacher(PersonaBase):
    """A human-like scripted teacher (persona v2).

    ``participant_seed`` draws one person from the population; ``None`` (the default) draws a
    new person for every session from the session's teacher stream, i.e. the population itself —
    the bundled data's generating process. Any :class:`Persona` field passed as a keyword
    overrides the drawn value (handy for tests).
    """

    def __init__(self, participant_seed: int | None = None, **overrides):
        self.participant_seed = participant_seed
        unknown = set(overrides) - set(Persona.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown persona parameters: {sorted(unknown)}")
        self.overrides = overrides
        self.persona = self._draw(participant_seed) if participant_seed is not None else None

    def _draw(self, seed: int) -> Persona:
        return Persona(**{**sample_persona(seed).as_dict(), **self.overrides})

    def reset(self, session_context: SessionContext) -> None:
        self.rng = session_context.rng
        if self.participant_seed is None:
            self.persona = self._draw(int(self.rng.integers(2**63)))
        p = self.persona
        self.env = session_context.env
        self.demo_budget = session_context.demo_budget
        self.feedback_budget = session_context.feedback_budget
        self.sps = float(session_context.seconds_per_step)
        self.time_limit = float(getattr(self.env, "session_time_limit", 600.0))
        geometry = self.env.geometry() if hasattr(self.env, "geometry") else {}
        structured = bool(geometry.get("obstacle")) or len(geometry.get("targets", ())) > 1
        self.warmup_s = p.warmup_structured_s if structured else p.warmup_plain_s
        self.r_good, self.r_bad = reaction_rates(p.positive_share)
        self.episode = -1
        self.recent_good = 0.5  # running share of the learner's moves on a shortest path
        self.good_run = 0
        self.burst = 0.0  # excess of the burst multiplier over 1
        self.busy_until = 0  # first session step at which the person can react again
        self._trace: dict[int, tuple[float, float, float, float | None]] = {}
        self._batch = None  # the run's _PersonaRows once the engine decides in batches

    @property
    def trace(self) -> dict[int, tuple[float, float, float, float | None]]:
        """Session step -> (p_none, p_demonstration, p_feedback, reaction delay or None)."""
        if self._batch is not None and self._batch.chunks:
            self._batch.flush()
        return self._trace

    def _new_episode(self, ctx: StepContext) -> None:
        super()._new_episode(ctx)
        self.good_run = 0

    # -- the decision ---------------------------------------------------------------------
    def probabilities(self, ctx: StepContext, good: bool, salient: bool) -> tuple[float, float]:
        """(P(start a demonstration), P(give feedback)) at this decision point."""
        p = self.persona
        t = ctx.feature_values["t_session"]
        activity = 0.2 + 0.8 * min(1.0, t / self.warmup_s)
        # feedback
        p_fb = 0.0
        if ctx.feedback_budget_left > 0 and ctx.session_step >= self.busy_until:
            r_true, r_other = self._rates(good, t)
            react = p.accuracy * r_true + (1.0 - p.accuracy) * r_other
            p_fb = p.feedback_rate * activity * (1.0 - p.thinning * self.recent_good) * react
            p_fb *= (p.salience_gain if salient else 1.0) * (1.0 + self.burst)
            p_fb *= (ctx.feedback_budget_left / max(self.feedback_budget, 1)) ** p.budget_awareness
            p_fb = min(p_fb, MAX_P_FEEDBACK)
        # demonstration
        p_demo = 0.0
        if ctx.demo_budget_left > 0:
            remaining = self.env.shortest_path_length()
            far = min(remaining / max(self.env.optimal_path_length(), 1), 2.0)
            stuck = min(self.since_progress / 5.0, 4.0)
            lost = min(ctx.episode - 1, 4)
            p_demo = p.demo_rate * (0.4 + 0.6 * activity) * (1.0 + p.stuck_gain * stuck)
            p_demo *= (1.0 + p.fail_gain * lost) * (0.5 + 0.5 * far)
            p_demo *= (ctx.demo_budget_left / max(self.demo_budget, 1)) ** p.budget_awareness
            p_demo = min(p_demo, 0.5)
        p_fb = min(p_fb, 1.0 - p_demo)
        return p_demo, p_fb

    def decide(self, ctx: StepContext):
        p = self.persona
        self._watch_progress(ctx)
        improvement = float(move_improvements(self.env)[ctx.learner_action])
        good = improvement > 0
        ended_run = not good and self.good_run >= 3
        salient = improvement < 0 or ended_run
        self.good_run = self.good_run + 1 if good else 0
        self.recent_good += 0.15 * (float(good) - self.recent_good)

        p_demo, p_fb = self.probabilities(ctx, good, salient)
        self.burst *= p.burst_decay
        u = self.rng.random()
        delay = None
        answer = None
        if u < p_demo:
            answer = Demonstration(self._demonstration(ctx.demo_budget_left))
        elif u < p_demo + p_fb:
            answer = Feedback(self._valence(good, ctx.feature_values["t_session"]))
            delay = self._delay(ctx.feature_values["t_session"])
            # a press that lands k moves later: the person could not judge those k moves
            self.busy_until = ctx.session_step + 1 + int(delay // self.sps)
            self.burst = p.burst_gain - 1.0
        self._trace[ctx.session_step] = (1.0 - p_demo - p_fb, p_demo, p_fb, delay)
        return answer

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The generator's own probabilities at each recorded row: the ``p_none``, ``p_demonstration``,
        ``p_feedback`` columns of the synthetic data it generated, i.e. the recorded person's own
        persona (a per-person ceiling of ``decision_nll``, unranked). Data without those columns
        (people's data) cannot be scored: a ``ValueError`` says so."""
        cols = ("p_none", "p_demonstration", "p_feedback")
        missing = [c for c in cols if c not in rows]
        if missing:
            raise ValueError(f"persona states its decision distribution only on rows it generated: the rows have no {missing[0]!r} column")
        return rows[list(cols)].to_numpy(dtype=float)

    # No valence_distribution: the generator's P(+1 | feedback) depends on the recorded person's
    # persona (accuracy, positive share, drift), which the rows do not carry (only its label
    # probabilities are written, as p_none / p_demonstration / p_feedback), so valence_nll is —.

    @staticmethod
    def decide_batch(teachers: "list[PersonaTeacher]", batch: Any) -> Any:
        """:meth:`decide` for many sessions in array operations (per session on a non-grid env).

        The teacher objects' own state fields (``burst``, ``recent_good``, ...) stay at their reset
        values meanwhile; ``trace`` is complete.
        """
        return decide_with_rows(teachers, batch, PersonaTeacher, _PersonaRows)

    def _rates(self, good: bool, t: float) -> tuple[float, float]:
        """(reaction multiplier of the move's true valence, of the other), the valence drifting down."""
        p = self.persona
        aim = _sigmoid(_logit(p.positive_share) - p.value_drift * t / self.time_limit)
        r_good, r_bad = reaction_rates(aim)
        return (r_good, r_bad) if good else (r_bad, r_good)

    def _valence(self, good: bool, t: float) -> int:
        """The perceived judgement of the move, given that the person reacts to it."""
        p = self.persona
        r_true, r_other = self._rates(good, t)
        right = p.accuracy * r_true / (p.accuracy * r_true + (1.0 - p.accuracy) * r_other)
        correct = 1 if good else -1
        return correct if self.rng.random() < right else -correct

    def _delay(self, t: float) -> float:
        """One reaction delay (s): log-normal around the person's median, shorter with practice."""
        practice = math.exp(-DELAY_PRACTICE * (t / self.time_limit - 0.25))
        return float(self.persona.delay_median_s * practice * math.exp(self.rng.normal(0.0, DELAY_LOG_SD_WITHIN)))


# --- batched decisions (docs/engine.md) -------------------------------------------------------


class _PersonaRows:
    """The run's :class:`PersonaTeacher` s as arrays: every formula of :meth:`PersonaTeacher.decide`
    applied to rows in the scalar order of operations (IEEE-identical), the transcendental
    functions (``math.exp``, ``**``) called per element as the scalar code calls them. The one
    uniform of each decision comes from a block buffer of the session's stream; the rare draws
    after it (a reaction's valence and delay, a demonstration) are the teacher's own methods on
    its generator, put back where one draw at a time would have left it (``BlockUniforms.sync``).
    """

    FIELDS = ("accuracy", "feedback_rate", "demo_rate", "burst_gain", "burst_decay", "salience_gain", "thinning",
              "stuck_gain", "fail_gain", "budget_awareness", "value_drift")

    def __init__(self, n: int):
        self.n = n
        self.ready = np.zeros(n, bool)
        self.rngs: list = [None] * n
        self.uniforms = BlockUniforms(self.rngs)
        self.teachers: list = [None] * n
        for name in self.FIELDS + ("logit_pos", "warmup_s", "time_limit", "sps", "recent_good", "burst"):
            setattr(self, name, np.zeros(n))
        for name in ("demo_budget", "feedback_budget", "optimal", "episode", "best", "since_progress", "good_run",
                     "busy_until"):
            setattr(self, name, np.zeros(n, np.int64))
        self.chunks: list[tuple] = []

    def admit(self, teachers: list, rows: np.ndarray) -> None:
        for w in np.flatnonzero(~self.ready[rows]).tolist():
            i, t = int(rows[w]), teachers[w]
            p = t.persona
            self.teachers[i], self.rngs[i] = t, t.rng
            for name in self.FIELDS:
                getattr(self, name)[i] = getattr(p, name)
            self.logit_pos[i] = _logit(p.positive_share)
            self.warmup_s[i], self.time_limit[i], self.sps[i] = t.warmup_s, t.time_limit, t.sps
            self.demo_budget[i], self.feedback_budget[i] = max(t.demo_budget, 1), max(t.feedback_budget, 1)
            self.optimal[i] = max(t.env.optimal_path_length(), 1)
            self.episode[i], self.recent_good[i], self.good_run[i] = t.episode, t.recent_good, t.good_run
            self.burst[i], self.busy_until[i] = t.burst, t.busy_until
            t._batch = self
            self.ready[i] = True

    def decide(self, batch: Any, tables: Any, rows: np.ndarray) -> Any:
        m = len(rows)
        s, a = batch.state, batch.learner_action
        remaining = tables.value[s]
        ep = batch.episode
        fresh = ep != self.episode[rows]
        if fresh.any():  # _new_episode
            f = rows[fresh]
            self.episode[f], self.best[f] = ep[fresh], remaining[fresh]
            self.since_progress[f] = 0
            self.good_run[f] = 0
        progress = remaining < self.best[rows]
        self.best[rows] = np.where(progress, remaining, self.best[rows])
        self.since_progress[rows] = np.where(progress, 0, self.since_progress[rows] + 1)
        improvement = tables.improvement[s, a]
        good = improvement > 0
        good_run = self.good_run[rows]
        salient = (improvement < 0) | (~good & (good_run >= 3))
        self.good_run[rows] = np.where(good, good_run + 1, 0)
        recent = self.recent_good[rows]
        recent = recent + 0.15 * (good.astype(float) - recent)
        self.recent_good[rows] = recent
        t = batch.t_session
        p_demo, p_fb = self._probabilities(batch, rows, t, good, salient, recent, remaining)
        burst = self.burst[rows]
        self.burst[rows] = burst * self.burst_decay[rows]
        u = self.uniforms.draw(rows)
        kind = np.zeros(m, np.int8)
        value = np.ones(m, np.int64)
        delay = np.full(m, np.nan)
        demo = u < p_demo
        react = ~demo & (u < p_demo + p_fb)
        moves = lengths = None
        if react.any():
            for w in np.flatnonzero(react).tolist():
                i = int(rows[w])
                teacher, _ = self.teachers[i], self.uniforms.sync(i)
                tw = float(t[w])
                value[w] = teacher._valence(bool(good[w]), tw)
                delay[w] = d = teacher._delay(tw)
                self.busy_until[i] = int(batch.session_step[w]) + 1 + int(d // teacher.sps)
                self.burst[i] = teacher.persona.burst_gain - 1.0
            kind[react] = FEEDBACK
        if demo.any():
            plans = []
            for w in np.flatnonzero(demo).tolist():
                i = int(rows[w])
                teacher, _ = self.teachers[i], self.uniforms.sync(i)
                plans.append(teacher._demonstration(int(batch.demo_budget_left[w])))
            kind[demo] = DEMONSTRATION
            lengths = np.array([len(p) for p in plans], dtype=np.int64)
            moves = np.zeros((len(plans), int(lengths.max())), dtype=np.int64)
            for r, plan in enumerate(plans):
                moves[r, : len(plan)] = plan
        self.chunks.append((rows, batch.session_step, 1.0 - p_demo - p_fb, p_demo, p_fb, delay))
        return BatchAnswers(kind, value, moves, lengths)

    def _probabilities(self, batch, rows, t, good, salient, recent, remaining) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`PersonaTeacher.probabilities` for every row."""
        m = len(rows)
        activity = 0.2 + 0.8 * np.minimum(1.0, t / self.warmup_s[rows])
        aware = self.budget_awareness[rows]
        p_fb = np.zeros(m)
        fb_left = batch.feedback_budget_left
        w = np.flatnonzero((fb_left > 0) & (batch.session_step >= self.busy_until[rows]))
        if w.size:
            i = rows[w]
            x = self.logit_pos[i] - self.value_drift[i] * t[w] / self.time_limit[i]
            aim = np.array([1.0 / (1.0 + math.exp(-v)) for v in x.tolist()])  # _sigmoid
            rho = aim * (1.0 - Q_REF) / ((1.0 - aim) * Q_REF)  # reaction_rates
            r_good, r_bad = 2.0 * rho / (1.0 + rho), 2.0 / (1.0 + rho)
            g = good[w]
            r_true, r_other = np.where(g, r_good, r_bad), np.where(g, r_bad, r_good)
            acc = self.accuracy[i]
            react = acc * r_true + (1.0 - acc) * r_other
            p = self.feedback_rate[i] * activity[w] * (1.0 - self.thinning[i] * recent[w]) * react
            p = p * (np.where(salient[w], self.salience_gain[i], 1.0) * (1.0 + self.burst[i]))
            p = p * _powers(fb_left[w] / self.feedback_budget[i], aware[w])
            p_fb[w] = np.minimum(p, MAX_P_FEEDBACK)
        p_demo = np.zeros(m)
        demo_left = batch.demo_budget_left
        w = np.flatnonzero(demo_left > 0)
        if w.size:
            i = rows[w]
            far = np.minimum(remaining[w] / self.optimal[i], 2.0)
            stuck = np.minimum(self.since_progress[i] / 5.0, 4.0)
            lost = np.minimum(batch.episode[w] - 1, 4)
            p = self.demo_rate[i] * (0.4 + 0.6 * activity[w]) * (1.0 + self.stuck_gain[i] * stuck)
            p = p * ((1.0 + self.fail_gain[i] * lost) * (0.5 + 0.5 * far))
            p = p * _powers(demo_left[w] / self.demo_budget[i], aware[w])
            p_demo[w] = np.minimum(p, 0.5)
        return p_demo, np.minimum(p_fb, 1.0 - p_demo)

    def flush(self) -> None:
        """Write the recorded probabilities into each teacher's ``trace`` (when someone reads it)."""
        chunks, self.chunks = self.chunks, []
        for rows, steps, p_none, p_demo, p_fb, delay in chunks:
            for i, k, pn, pd, pf, d in zip(rows.tolist(), steps.tolist(), p_none.tolist(), p_demo.tolist(),
                                           p_fb.tolist(), delay.tolist()):
                self.teachers[i]._trace[k] = (pn, pd, pf, None if d != d else d)


def _powers(base: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    """``base ** exponent`` per element as Python computes it (``x ** 0.0`` is 1.0 without a call)."""
    out = np.ones(len(base))
    k = np.flatnonzero(exponent != 0.0)
    if k.size:
        out[k] = [b ** e for b, e in zip(base[k].tolist(), exponent[k].tolist())]
    return out
