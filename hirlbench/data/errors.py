"""The one exception a dataset problem raises."""

from __future__ import annotations

from hirlbench.errors import HirlbenchError


class DatasetError(HirlbenchError):
    """A dataset file that cannot be read as a table or breaks schema v1.

    ``str(error)`` is one readable sentence naming the file and, where it applies, the column
    and the first offending rows; the command line prints it as it is and exits non-zero.
    """
