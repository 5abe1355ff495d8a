"""Built-in teachers: scripted strategies and learned decision models, registered as a plugin."""

from hirlbench import TeacherSpec, hookimpl

HUMAN_RATE = TeacherSpec(
    name="human_rate",
    factory="hirlbench_teachers.human_rate:HumanRateTeacher",
    family="scripted",
    description="Intervenes at random with the dataset's decision-point label rates, content policy answers (baseline).",
    version=2,
    needs_dataset=True,
)


@hookimpl
def register_teachers(register):
    from hirlbench_teachers.learned import LEARNED_TEACHERS
    from hirlbench_teachers.scripted import SCRIPTED_TEACHERS

    for spec in (*SCRIPTED_TEACHERS, HUMAN_RATE, *LEARNED_TEACHERS):
        register(spec)
