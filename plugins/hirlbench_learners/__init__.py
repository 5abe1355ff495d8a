"""Built-in learners, registered as a plugin: Advise (the default), Q-learning and Knox & Stone's combinations."""

from hirlbench import LearnerSpec, hookimpl

_Q = {"alpha": 0.5, "gamma": 0.9, "tau": 0.2, "q_init": None}
_H = {**_Q, "alpha_h": 0.5, "beta": 1.0, "beta_decay": 0.998}

LEARNERS = (
    LearnerSpec(
        name="advise",
        factory="hirlbench_learners.advise:make_advise",
        family="policy_shaping",
        description="Q-learning + Advise policy shaping (Griffith et al. 2013): feedback reshapes the acting policy.",
        version=1,
        params={**_Q, "consistency": 0.8},
        batch_factory="hirlbench_learners.advise:BatchAdvise",
    ),
    LearnerSpec(
        name="q_learning",
        factory="hirlbench_learners.human_reward:make_q_learning",
        family="reinforcement_learning",
        description="Q-learning from the task reward alone: feedback ignored, demonstrated moves observed.",
        version=1,
        params=dict(_Q),
        batch_factory="hirlbench_learners.human_reward:batch_q_learning",
    ),
    LearnerSpec(
        name="reward_shaping",
        factory="hirlbench_learners.human_reward:make_reward_shaping",
        family="reward_shaping",
        description="Knox & Stone 2012 reward shaping: Q learns from r + beta*H, H a tabular model of the feedback.",
        version=1,
        params=dict(_H),
        batch_factory="hirlbench_learners.human_reward:batch_reward_shaping",
    ),
    LearnerSpec(
        name="action_biasing",
        factory="hirlbench_learners.human_reward:make_action_biasing",
        family="action_biasing",
        description="Knox & Stone 2012 action biasing: acts on Q + beta*H at selection only.",
        version=1,
        params=dict(_H),
        batch_factory="hirlbench_learners.human_reward:batch_action_biasing",
    ),
    LearnerSpec(
        name="control_sharing",
        factory="hirlbench_learners.human_reward:make_control_sharing",
        family="control_sharing",
        description="Knox & Stone 2012 control sharing: takes argmax H with probability beta, else its Q policy.",
        version=1,
        params=dict(_H),
        batch_factory="hirlbench_learners.human_reward:batch_control_sharing",
    ),
)


@hookimpl
def register_learners(register):
    """Register the five built-in learners."""
    for spec in LEARNERS:
        register(spec)
