"""An outside learner written only against hirlbench's documented learner contract (docs/learners.md)."""

from dataclasses import dataclass

import numpy as np

from hirlbench import LearnerSpec, hookimpl

N_ACTIONS = 6  # the tasks' six grid moves


@dataclass(frozen=True)
class Params:
    alpha: float = 0.5
    gamma: float = 0.9
    epsilon: float = 0.1
    bonus: float = 0.5


class EpsilonGreedyCritic:
    """Epsilon-greedy tabular Q-learning; "good"/"bad" adds +/- bonus to Q[s, a]; demonstrated moves get a bonus too."""

    def __init__(self, rng, alpha=0.5, gamma=0.9, epsilon=0.1, bonus=0.5):
        self.rng = rng
        self.params = Params(alpha, gamma, epsilon, bonus)
        self.q = {}
        self.demonstrated = 0

    def _q(self, s):
        if s not in self.q:
            self.q[s] = np.zeros(N_ACTIONS)
        return self.q[s]

    def action_probabilities(self, s):
        q = self._q(s)
        best = q >= q.max() - 1e-12
        return (1 - self.params.epsilon) * best / best.sum() + self.params.epsilon / N_ACTIONS

    def act(self, s):
        return int(self.rng.choice(N_ACTIONS, p=self.action_probabilities(s)))

    def greedy_action(self, s):
        best = np.flatnonzero(self._q(s) >= self._q(s).max() - 1e-12)
        return int(best[0] if len(best) == 1 else self.rng.choice(best))

    def observe(self, s, a, r, s2, done):
        q = self._q(s)
        target = r if done else r + self.params.gamma * self._q(s2).max()
        q[a] += self.params.alpha * (target - q[a])

    def receive_feedback(self, s, a, value):
        self._q(s)[a] += self.params.bonus * value

    def receive_demonstration(self, s, a):
        self.demonstrated += 1
        self._q(s)[a] += self.params.bonus


@hookimpl
def register_learners(register):
    register(LearnerSpec(
        name="epsilon_critic", factory=EpsilonGreedyCritic, family="q_bonus",
        description="Epsilon-greedy Q-learning; feedback and demonstrated moves add a bonus to Q (example plugin).",
        version=1, params={"alpha": 0.5, "gamma": 0.9, "epsilon": 0.1, "bonus": 0.5},
    ))
