"""hirlbench: a benchmark for realistic simulated teachers in human-interactive robot learning."""

from hirlbench.errors import HirlbenchError, ParamsError, PluginError
from hirlbench.hookspecs import hookimpl
from hirlbench.registry import DatasetSpec, LearnerSpec, MetricSpec, TaskSpec, TeacherSpec
from hirlbench.teaching import (
    DEMONSTRATION,
    FEEDBACK,
    LABELS,
    NONE,
    Demonstration,
    Feedback,
    SessionContext,
    StepContext,
)

__version__ = "0.1.0"

__all__ = [
    "DEMONSTRATION",
    "DatasetSpec",
    "Demonstration",
    "FEEDBACK",
    "Feedback",
    "HirlbenchError",
    "LABELS",
    "LearnerSpec",
    "MetricSpec",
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
