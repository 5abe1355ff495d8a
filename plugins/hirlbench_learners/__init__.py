"""Built-in learners, registered as a plugin: Advise (the default), Q-learning and Knox & Stone's combinations."""

from hirlbench import LearnerSpec, hookimpl

_Q = {"alpha": 0.5, "gamma": 0.9, "tau": 0.2, "q_init": None}
_H = {**_Q, "alpha_h": 0.5, "beta": 1.0, "beta_decay": 0.998}


def _builtin(name: str, module: str, params: dict, description: str, family: str | None = None,
             batch: str | None = None) -> LearnerSpec:
    """A built-in learner's spec, version 1: the factory ``hirlbench_learners.<module>:make_<name>``, the
    batch factory ``batch`` (default ``batch_<name>``) of the same module; ``family`` defaults to ``name``."""
    return LearnerSpec(
        name=name,
        factory=f"hirlbench_learners.{module}:make_{name}",
        family=family or name,
        description=description,
        version=1,
        params=dict(params),
        batch_factory=f"hirlbench_learners.{module}:{batch or 'batch_' + name}",
    )


LEARNERS = (
    _builtin("advise", "advise", {**_Q, "consistency": 0.8},
             "Q-learning + Advise policy shaping (Griffith et al. 2013): feedback reshapes the acting policy.",
             family="policy_shaping", batch="BatchAdvise"),
    _builtin("q_learning", "human_reward", _Q,
             "Q-learning from the task reward alone: feedback ignored, demonstrated moves observed.",
             family="reinforcement_learning"),
    _builtin("reward_shaping", "human_reward", _H,
             "Knox & Stone 2012 reward shaping: Q learns from r + beta*H, H a tabular model of the feedback."),
    _builtin("action_biasing", "human_reward", _H,
             "Knox & Stone 2012 action biasing: acts on Q + beta*H at selection only."),
    _builtin("control_sharing", "human_reward", _H,
             "Knox & Stone 2012 control sharing: takes argmax H with probability beta, else its Q policy."),
)


@hookimpl
def register_learners(register):
    """Register the five built-in learners."""
    for spec in LEARNERS:
        register(spec)
