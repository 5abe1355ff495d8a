"""With the default learner (`advise`), records equal those the code wrote before the one-engine refactor.

The fixture (``tests/golden/records.json.gz``) was written by the two-loop code of main at d58991b
(scalar ``session.py`` on pybullet, ``vector_session.py`` on kinematic): every built-in teacher,
2 sessions, seed 3, both backends; scripted teachers on all three tasks, learned ones (both
decision modes) on ``reach_obstacle``. Compared: every field of every session record except
wall time, git commit, package versions, the key's format and the new ``learner`` field.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).with_name("golden")))
import golden_records as golden  # noqa: E402


def _check(got: dict, backend: str, teachers) -> None:
    want = {k: v for k, v in golden.load().items() if v["backend"] == backend and v["teacher"]["name"] in teachers}
    assert want, "the fixture has no records for this selection"
    assert sorted(got) == sorted(want)
    for key in want:
        assert got[key] == want[key], key


@pytest.mark.parametrize("backend", golden.BACKENDS)
def test_scripted_teachers_write_the_records_of_before_the_refactor(backend):
    _check(golden.run(backend, golden.SCRIPTED, golden.SCRIPTED_TASKS), backend, golden.SCRIPTED)


def test_a_learned_teacher_writes_the_records_of_before_the_refactor():
    _check(golden.run("kinematic", ["layered_rf"], golden.LEARNED_TASKS), "kinematic", ["layered_rf"])


@pytest.mark.slow
def test_every_learned_teacher_writes_the_records_of_before_the_refactor():
    # both backends in one test, one after the other: the second loads the first one's fold fits
    # from the fit cache (hirlbench.fit.cache) instead of fitting 15 teachers x 2 folds again
    names = golden.learned_teachers()
    for backend in golden.BACKENDS:
        _check(golden.run(backend, names, golden.LEARNED_TASKS), backend, names)
