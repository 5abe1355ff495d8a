"""An example external hirlbench plugin: one scripted teacher, registered through a hook."""

from hirlbench import Feedback, TeacherSpec, hookimpl


class PeriodicCritic:
    """Every ``every``-th step, says "good" if the learner's move is on a shortest path, else "bad"."""

    def __init__(self, every: int = 4):
        self.every = every

    def reset(self, session_context):
        self.count = 0

    def decide(self, step_context):
        self.count += 1
        if self.count % self.every or step_context.feedback_budget_left <= 0:
            return None
        good = step_context.learner_action in step_context.env.optimal_actions()
        return Feedback(+1 if good else -1)


PERIODIC_CRITIC = TeacherSpec(
    name="periodic_critic",
    factory=PeriodicCritic,
    family="scripted",
    description="Example plugin: correct good/bad feedback on every k-th move.",
    version=1,
    params={"every": 4},
)


@hookimpl
def register_teachers(register):
    register(PERIODIC_CRITIC)
