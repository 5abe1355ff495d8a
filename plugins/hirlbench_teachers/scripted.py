"""Scripted teachers: none, oracle strategies, a parametric feedback teacher and noisy critics.

* ``none``: never intervenes.
* ``oracle``, ``oracle_importance``, ``oracle_mistake``: Torrey & Taylor's (2013) early advising,
  importance advising and mistake correcting with a perfect expert; importance
  ``I(s) = max_a Q(s,a) - min_a Q(s,a)`` from the learner's Q-values.
* ``huang``: a perfect feedback oracle modified along Huang, Aronson & Short's (HRI 2024) five
  dimensions: frequency, delay, strictness, bias, accuracy.
* ``bpref_stoc``, ``bpref_mistake``, ``bpref_skip``, ``bpref_myopic``: B-Pref's (Lee et al. 2021)
  irrational teachers applied to evaluative feedback on the expert advantage of the judged action.
* ``persona``: human-like personas v2 (:mod:`hirlbench_teachers.persona`); ``persona_v1`` the
  first version (:mod:`hirlbench_teachers.persona_v1`), kept for ``hirl-synth-v1``.

One module per family: :mod:`~hirlbench_teachers.none`, :mod:`~hirlbench_teachers.oracles`,
:mod:`~hirlbench_teachers.huang`, :mod:`~hirlbench_teachers.bpref`, over the expert model of
:mod:`~hirlbench_teachers.expert`; this module holds their specs. Every formula, parameter and default is in ``docs/teachers-scripted.md``. All teachers draw
their randomness from the session's teacher stream (``session_context.rng``), so a session seed
fixes every answer.
"""

from __future__ import annotations

from typing import Any

from hirlbench import TeacherSpec
from hirlbench_teachers.bpref import _BPREF_CRITICS, _BPREF_DEFAULTS, BPrefTeacher
from hirlbench_teachers.huang import HuangTeacher
from hirlbench_teachers.none import NoTeacher
from hirlbench_teachers.oracles import EarlyAdvisingOracle, ImportanceAdvisingOracle, MistakeCorrectingOracle

_IMPORTANCE_DEFAULTS: dict[str, Any] = {"threshold": 0.25, "demo_length": 1, "q_source": "expert"}


def _scripted(name: str, factory: Any, description: str, params: dict[str, Any] | None = None, version: int = 1,
              ranges: dict[str, tuple] | None = None) -> TeacherSpec:
    """A built-in scripted teacher's spec (``params``: its factory's defaults, copied; ``ranges``: declared bounds)."""
    return TeacherSpec(name=name, factory=factory, family="scripted", description=description, version=version,
                       params=dict(params or {}), param_ranges=dict(ranges or {}))


SCRIPTED_TEACHERS: tuple[TeacherSpec, ...] = (
    _scripted("none", NoTeacher, "No teacher: the learner explores on its own (lower bound)."),
    _scripted("oracle", EarlyAdvisingOracle,
              "Perfect early-advising oracle (Torrey & Taylor 2013): expert demos and correct feedback until budgets run out.",
              {"demo_length": 3}, ranges={"demo_length": (1, None)}),
    _scripted("oracle_importance", ImportanceAdvisingOracle,
              "Importance advising (Torrey & Taylor 2013): the oracle's advice only where the learner's Q-range I(s) exceeds a threshold.",
              _IMPORTANCE_DEFAULTS),
    _scripted("oracle_mistake", MistakeCorrectingOracle,
              "Mistake correcting (Torrey & Taylor 2013): expert demo (else 'bad') where I(s) exceeds a threshold and the learner's move is not optimal.",
              _IMPORTANCE_DEFAULTS),
    _scripted("huang", HuangTeacher,
              "Perfect feedback oracle modified by frequency, delay, strictness, bias and accuracy (after Huang et al. 2024).",
              {"frequency": 0.5, "delay": 1, "strictness": 1.0, "bias": 0.2, "accuracy": 0.9},
              ranges={"frequency": (0.0, 1.0), "delay": (0, None), "bias": (0.0, 1.0), "accuracy": (0.0, 1.0)}),
    *(_scripted(name, BPrefTeacher, description, {**_BPREF_DEFAULTS, **changes}) for name, description, changes in _BPREF_CRITICS),
    _scripted("persona", "hirlbench_teachers.persona:PersonaTeacher",
              "Human-like persona v2 (generates hirl-synth-v2): a new person per session from the population, or one by participant_seed.",
              {"participant_seed": None}, version=2),
    _scripted("persona_v1", "hirlbench_teachers.persona_v1:PersonaTeacher",
              "Persona v1, kept to reproduce hirl-synth-v1: one person drawn by participant_seed.",
              {"participant_seed": 0}),
)
