"""The teaching loop: one session = one teacher, one learner, one task, a sequence of episodes.

At each step the learner picks its action from its shaped policy; the teacher (unless it is
playing a demonstration) then decides from the current features: ``None`` lets the learner's
action run; :class:`~hirlbench.teaching.Feedback` lets it run and judges it;
:class:`~hirlbench.teaching.Demonstration` replaces it with the teacher's moves, one per step.
The session is *Done* at the first episode whose goal is reached by a learner-chosen action and
*Time* when the session's time limit is reached first. Afterwards the learner's greedy policy is
evaluated without a teacher.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import pandas as pd

from hirlbench.data.features import FEATURES, compute_features
from hirlbench.data.schema import REQUIRED_COLUMNS
from hirlbench.guard import validate_decision
from hirlbench.learner import AdviseQLearner, LearnerParams
from hirlbench.teaching import Demonstration, Feedback, SessionContext, StepContext

DEFAULT_DEMO_BUDGET = 150
DEFAULT_FEEDBACK_BUDGET = 75
DEFAULT_EVAL_EPISODES = 3


@dataclass(frozen=True)
class SessionConfig:
    """Per-session settings (recorded in every result)."""

    demo_budget: int = DEFAULT_DEMO_BUDGET
    feedback_budget: int = DEFAULT_FEEDBACK_BUDGET
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    learner: LearnerParams = field(default_factory=LearnerParams)
    time_limit_s: float | None = None  #: None: the task's own session time limit

    def as_dict(self) -> dict[str, Any]:
        return {
            "demo_budget": self.demo_budget,
            "feedback_budget": self.feedback_budget,
            "eval_episodes": self.eval_episodes,
            "learner": self.learner.as_dict(),
            "time_limit_s": self.time_limit_s,
        }


@dataclass
class SessionResult:
    """What one session produced: its outcome summary and (optionally) its rows in schema v1."""

    outcome: dict[str, Any]
    rows: pd.DataFrame | None


def session_seeds(seed: int | np.random.SeedSequence) -> dict[str, np.random.SeedSequence]:
    """Independent seed streams of one session (env, learner, teacher, evaluation)."""
    if isinstance(seed, np.random.SeedSequence):  # a copy: spawning must not use the caller's up
        ss = np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size,
                                    n_children_spawned=seed.n_children_spawned)
    else:
        ss = np.random.SeedSequence(seed)
    env_ss, learner_ss, teacher_ss, eval_ss = ss.spawn(4)
    return {"env": env_ss, "learner": learner_ss, "teacher": teacher_ss, "eval": eval_ss}


def _seed_int(ss: np.random.SeedSequence) -> int:
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def run_session(
    env: Any,
    teacher: Any,
    seed: int | np.random.SeedSequence,
    config: SessionConfig | None = None,
    *,
    task_name: str | None = None,
    session_id: str = "session",
    participant_id: str = "",
    record_rows: bool = True,
    extra: dict[str, Any] | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SessionResult:
    """Run one teaching session of ``teacher`` on ``env`` and return its outcome (and rows).

    ``on_row``, if given, is called with each schema v1 row (a dict keyed by column) as soon as
    its step has run, so a caller can write rows while the session goes on.
    """
    if on_row is not None and not record_rows:
        raise ValueError("on_row needs record_rows=True")
    config = config or SessionConfig()
    seeds = session_seeds(seed)
    env_seed = _seed_int(seeds["env"])
    learner = AdviseQLearner(config.learner, rng=np.random.default_rng(seeds["learner"]))
    sps = float(env.seconds_per_step)
    time_limit = config.time_limit_s if config.time_limit_s is not None else env.session_time_limit
    max_session_steps = int(round(time_limit / sps))
    task_name = task_name or getattr(env, "task_name", "task")

    ctx = SessionContext(
        task_name=task_name,
        env=env,
        learner=learner,
        demo_budget=config.demo_budget,
        feedback_budget=config.feedback_budget,
        seconds_per_step=sps,
        rng=np.random.default_rng(seeds["teacher"]),
        session_id=session_id,
        participant_id=participant_id,
        extra=dict(extra or {}),
    )
    teacher.reset(ctx)

    rows: list[tuple] = []
    cum_demo = cum_fb = 0
    session_step = 0
    episode = 0
    done = False
    total_reward = 0.0
    n_demos = 0
    ignored = {"demonstration": 0, "feedback": 0}
    n_feedback_pos = 0
    attempts = None
    time_to_completion = None

    while session_step < max_session_steps and not done:
        episode += 1
        env.reset(seed=env_seed + episode)
        step = 0
        cum_reward = 0.0
        last_action = -1
        demo_queue: list[int] = []
        demo_id = ""
        while session_step < max_session_steps:
            step += 1
            session_step += 1
            s = env.state_key
            dist = float(env.distance_to_goal())
            t_episode = (step - 1) * sps
            t_session = (session_step - 1) * sps
            feedback_value = 0
            if demo_queue:
                action = demo_queue.pop(0)
                label = "demonstration"
            else:
                learner_action = learner.act(s)
                fvals = {
                    "cum_demo_steps": cum_demo,
                    "demo_budget": config.demo_budget,
                    "cum_feedback": cum_fb,
                    "feedback_budget": config.feedback_budget,
                    "t_episode": t_episode,
                    "t_session": t_session,
                    "distance_to_goal": dist,
                    "cum_reward": cum_reward,
                }
                feats = compute_features(fvals)[0]
                decision = teacher.decide(
                    StepContext(
                        features=feats,
                        feature_values=dict(zip(FEATURES, feats.tolist())),
                        state_key=s,
                        learner_action=learner_action,
                        last_action=last_action,
                        episode=episode,
                        step=step,
                        session_step=session_step,
                        demo_budget_left=config.demo_budget - cum_demo,
                        feedback_budget_left=config.feedback_budget - cum_fb,
                        learner=learner,
                        env=env,
                        distance_to_goal=dist,
                        cum_reward=cum_reward,
                    )
                )
                decision = validate_decision(decision)  # the one rule, shared with the vectorised loop
                label = "none"
                action = learner_action
                if isinstance(decision, Demonstration):
                    left = config.demo_budget - cum_demo
                    if left > 0:
                        n_demos += 1
                        demo_id = f"{session_id}-d{n_demos}"
                        acts = list(decision.actions[:left])
                        action = acts[0]
                        demo_queue = acts[1:]
                        label = "demonstration"
                    else:
                        ignored["demonstration"] += 1
                elif isinstance(decision, Feedback):
                    if config.feedback_budget - cum_fb > 0:
                        label = "feedback"
                        feedback_value = decision.value
                    else:
                        ignored["feedback"] += 1
            _, reward, terminated, truncated, _info = env.step(action)
            s2 = env.state_key
            learner.observe(s, action, float(reward), s2, bool(terminated))
            cum_fb_before, cum_demo_before = cum_fb, cum_demo  # rows record counts before the step
            if label == "feedback":
                learner.receive_feedback(s, action, feedback_value)
                cum_fb += 1
                n_feedback_pos += feedback_value > 0
            elif label == "demonstration":
                cum_demo += 1
            ended = bool(terminated or truncated or session_step >= max_session_steps)
            success = bool(terminated)
            if record_rows:
                rows.append(
                    (
                        participant_id,
                        session_id,
                        task_name,
                        episode,
                        step,
                        t_episode,
                        t_session,
                        s,
                        int(action),
                        float(reward),
                        cum_reward,
                        dist,
                        label,
                        feedback_value if label == "feedback" else None,
                        demo_id if label == "demonstration" else None,
                        cum_demo_before,
                        cum_fb_before,
                        config.demo_budget,
                        config.feedback_budget,
                        success if ended else False,
                    )
                )
                if on_row is not None:
                    on_row(dict(zip(REQUIRED_COLUMNS, rows[-1])))
            cum_reward += float(reward)
            total_reward += float(reward)
            last_action = int(action)
            if terminated:
                if label != "demonstration":
                    done = True
                    attempts = episode
                    time_to_completion = session_step * sps
                break
            if truncated:
                break

    greedy = greedy_evaluation(env, learner, config.eval_episodes, seeds["eval"], env_seed)
    outcome = {
        "outcome": "Done" if done else "Time",
        "success": done,
        "attempts": attempts,
        "time_to_completion": time_to_completion,
        "episodes": episode,
        "steps": session_step,
        "session_time": session_step * sps,
        "total_reward": total_reward,
        "demo_steps": cum_demo,
        "demonstrations": n_demos,
        "feedback": cum_fb,
        "feedback_positive": n_feedback_pos,
        "ignored_over_budget": ignored,
        **greedy,
    }
    frame = None
    if record_rows:
        frame = pd.DataFrame.from_records(rows, columns=list(REQUIRED_COLUMNS))
        frame["feedback_value"] = frame["feedback_value"].astype("Int64")
        frame["demo_id"] = frame["demo_id"].astype("string")
    return SessionResult(outcome=outcome, rows=frame)


def greedy_evaluation(
    env: Any,
    learner: AdviseQLearner,
    episodes: int,
    seed: np.random.SeedSequence,
    env_seed: int,
) -> dict[str, Any]:
    """Run the learner's greedy policy without a teacher: success rate and path-length ratio."""
    rng = np.random.default_rng(seed)
    saved_rng = learner.rng
    learner.rng = rng  # ties broken from the evaluation stream, not the learning one
    successes = 0
    ratios: list[float] = []
    try:
        for k in range(episodes):
            env.reset(seed=env_seed - 1 - k)
            optimal = env.optimal_path_length()
            for n in range(1, env.max_episode_steps + 1):
                _, _, terminated, truncated, _ = env.step(learner.greedy_action(env.state_key))
                if terminated:
                    successes += 1
                    ratios.append(n / optimal)
                    break
                if truncated:
                    break
    finally:
        learner.rng = saved_rng
    return {
        "greedy_success": successes / episodes if episodes else float("nan"),
        "greedy_path_ratio": float(np.mean(ratios)) if ratios else None,
    }
