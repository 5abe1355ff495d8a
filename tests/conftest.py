"""Suite-wide collection order: the heavy tests first.

With ``pytest -n 2`` (the README's command) pytest-xdist hands tests to the two workers in
collection order; a several-minute test collected last would run alone at the end while the other
worker idles. Tests marked ``slow`` or ``browser`` are moved to the front (stable otherwise), so
the long ones overlap with each other and the many short ones fill the gaps at the end.
"""

from __future__ import annotations


def pytest_collection_modifyitems(session, config, items):
    heavy = {"slow", "browser"}
    items.sort(key=lambda item: 0 if any(m.name in heavy for m in item.iter_markers()) else 1)


import os  # noqa: E402

# Runs started by tests default to one worker process (hirlbench.run.config.default_jobs): the
# suite already runs two tests at once on two cores, and a pool per run only adds its workers'
# start (measured: a small run's leaderboard 10.5 s of CPU on one worker, 15.0 s on two). Tests of
# parallelism pass --jobs themselves.
os.environ.setdefault("HIRLBENCH_JOBS", "1")
