"""Which logged moves were good: the shortest-path moves of a registered task, per state.

Used to measure how informative a dataset's feedback is (``feedback_agrees_with_judged_move``).
A task's environment answers through the optional method ``optimal_actions_by_state()``
(``{state_key: actions on a shortest path}``); tasks without it are left out.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping


def optimal_moves(registry: Any, tasks: Iterable[str]) -> dict[str, Mapping[str, frozenset[int]]]:
    """``{task: {state_key: optimal actions}}`` for the registered ``tasks`` whose env can say."""
    out: dict[str, Mapping[str, frozenset[int]]] = {}
    known = set(registry.names("tasks"))
    for task in dict.fromkeys(str(t) for t in tasks):
        if task not in known:
            continue
        spec = registry.task(task)
        env = spec.make(backend=spec.fastest_backend)
        try:
            table = getattr(env, "optimal_actions_by_state", None)
            if table is not None:
                out[task] = {str(k): frozenset(int(a) for a in v) for k, v in table().items()}
        finally:
            env.close()
    return out


def expert_outcomes(registry: Any, tasks: Iterable[str]) -> dict[str, Mapping[str, tuple]]:
    """``{task: {state_key: (rewards, moves left after each move, moves left here)}}``: the expert's
    one-step model of every state, for the registered ``tasks`` whose batch env offers it.

    Read from the batch env's ``BatchExpertModel`` (``state_keys``, ``action_outcomes_by_state()``,
    ``shortest_path_length_by_state()``; docs/engine.md); a task without one is left out (a
    teacher that needs the expert's model of a recorded state then states no distribution).
    """
    out: dict[str, Mapping[str, tuple]] = {}
    known = set(registry.names("tasks"))
    for task in dict.fromkeys(str(t) for t in tasks):
        if task not in known:
            continue
        spec = registry.task(task)
        if spec.batch_factory is None:
            continue
        env = spec.make_batch(1)
        keys = getattr(env, "state_keys", None)
        outcomes = getattr(env, "action_outcomes_by_state", None)
        if keys is None or outcomes is None:
            continue
        lengths = env.shortest_path_length_by_state()
        out[task] = {str(k): (tuple(float(r) for r in rw), tuple(int(n) for n in ln), int(here))
                     for k, (rw, ln), here in zip(keys, outcomes(), lengths)}
    return out
