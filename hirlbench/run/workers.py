"""What a run's worker processes keep between jobs (a leaf module: the fold fits and the sessions import it)."""

from __future__ import annotations

#: growth of a worker's memory over its size after its first job that loky may take for a leak
WORKER_GROWTH_BYTES = 4 * 2**30


def keep_worker_caches() -> None:
    """In a loky worker: let it keep what it holds on purpose (an env per task, ``hirlbench.run.execute._ENV_CACHE``,
    ~100 MB of pybullet each; the loaded kernels and models) instead of being replaced.

    loky takes a worker whose memory has grown 300 MB past its size after its first job for a
    leaking one and replaces it; a worker that fitted a fold first and then ran sessions on three
    tasks crosses that, and its replacement imports, connects pybullet and loads the kernels again
    (measured on the main job: both workers replaced mid-sessions). The bound is loky's module
    constant ``_MAX_MEMORY_LEAK_SIZE``, read at every check of the worker's loop; this raises it to
    :data:`WORKER_GROWTH_BYTES` in this process. A no-op where loky has no such constant.
    """
    try:
        from joblib.externals.loky import process_executor
    except ImportError:
        return
    if getattr(process_executor, "_MAX_MEMORY_LEAK_SIZE", WORKER_GROWTH_BYTES) < WORKER_GROWTH_BYTES:
        process_executor._MAX_MEMORY_LEAK_SIZE = WORKER_GROWTH_BYTES
