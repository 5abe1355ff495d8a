"""``--resume`` keeps one setting per teacher and learner: records made with other parameters are refused.

Session keys carry a digest of the teacher's parameters, so resuming with different ones would
run new sessions beside the old and the leaderboard would show both settings; refusing is the
only way a folder keeps one setting per teacher (docs/records.md). Checked before anything is
written, in one sentence naming the folder, the teacher (or learner) and both settings.
"""

from __future__ import annotations

import json
from typing import Any, Iterable, Sequence

from hirlbench.errors import HirlbenchError


class ResumeParamsError(HirlbenchError, ValueError):
    """``--resume`` into a folder whose records used other parameters for a teacher or learner of this run."""


def _show(params: Any) -> str:
    return json.dumps(params, sort_keys=True, default=str)


def check_resume_params(folder: str, records: Iterable[dict], teachers: Sequence[Any], learners: Sequence[Any]) -> None:
    """Refuse when a session record of ``folder`` has a teacher (name, version) of ``teachers`` (plans with
    ``params``) or a learner of ``learners`` (plans with ``resolved``) with other parameters."""
    want_t = {(p.name, p.version): json.loads(_show(p.params)) for p in teachers}
    want_l = {(p.name, p.version): json.loads(_show(p.resolved)) for p in learners}
    for rec in records:
        if rec.get("kind") != "session":
            continue
        for what, want, part in (("teacher", want_t, rec.get("teacher") or {}), ("learner", want_l, rec.get("learner") or {})):
            key = (part.get("name"), part.get("version"))
            if key in want and json.loads(_show(part.get("params") or {})) != want[key]:
                raise ResumeParamsError(
                    f"--resume: the records in {folder!r} ran {what} {key[0]!r} with parameters "
                    f"{_show(part.get('params') or {})}, this run gives it {_show(want[key])}; resume with the same "
                    "parameters, or write to another --out")
