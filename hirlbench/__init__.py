"""hirlbench: a benchmark for realistic simulated teachers in human-interactive robot learning."""

from hirlbench.errors import HirlbenchError, ParamsError, PluginError
from hirlbench.plugin.hookspecs import hookimpl
from hirlbench.plugin.registry import DatasetSpec, LearnerSpec, MetricSpec, TaskSpec, TeacherSpec
from hirlbench.sim.teaching import (
    DEMONSTRATION,
    FEEDBACK,
    LABELS,
    N_ACTIONS,
    NONE,
    BatchAnswers,
    Demonstration,
    Feedback,
    SessionContext,
    StepContext,
)

__version__ = "0.1.0"

__all__ = [
    "BatchAnswers",
    "DEMONSTRATION",
    "DatasetSpec",
    "Demonstration",
    "FEEDBACK",
    "Feedback",
    "HirlbenchError",
    "LABELS",
    "LearnerSpec",
    "MetricSpec",
    "N_ACTIONS",
    "NONE",
    "ParamsError",
    "PluginError",
    "SessionContext",
    "StepContext",
    "TaskSpec",
    "TeacherSpec",
    "__version__",
    "hookimpl",
]
