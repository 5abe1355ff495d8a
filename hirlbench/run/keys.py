"""The keys of a run's records and the seeds of its sessions: built in one place, typed.

A record's key names everything its numbers depend on, so two records that could differ never
share a key and ``--resume`` can tell finished work from missing work (docs/records.md):

- session: ``session|<teacher>@<version>#<params digest>|<task>@<version>|<backend>|<decision>|
  f<fold>of<folds>|learner#<setup>|seed<seed>|data<sha256[:12]>|<index:04d>``;
- predictive (a learned teacher's out-of-fold scores): ``predictive|<teacher>@<version>#<digest>|
  <protocol>|<folds>|seed<seed>|data<sha256[:12]>``;
- human (the dataset's sessions of a task): ``human|<sha256>|<task>@<version>|seed<seed>``.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np


def session_seed(root: int, task: str, index: int) -> np.random.SeedSequence:
    """The seed of session ``index`` of ``task``, the same for every teacher (common random numbers)."""
    return np.random.SeedSequence(root, spawn_key=(zlib.crc32(task.encode()), index))


def params_digest(params: dict[str, Any]) -> str:
    """Short digest of a teacher's parameters, so tuned and default runs never share a key."""
    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:8]


def setup_digest(session_config: Any) -> str:
    """Digest of the learner's params and the session budgets (``SessionConfig.as_dict()``)."""
    return params_digest(session_config.as_dict() if hasattr(session_config, "as_dict") else dict(session_config))


def run_tag(seed: int, dataset_sha256: str) -> str:
    """The part of every key that names the run's seed and dataset: ``seed0|data3f2a9c1e5b7d``."""
    return f"seed{seed}|data{(dataset_sha256 or 'none')[:12]}"


def teacher_tag(name: str, version: int, params: dict[str, Any]) -> str:
    """A teacher's part of a key: ``name@version#digest``."""
    return f"{name}@{version}#{params_digest(params)}"


@dataclass(frozen=True)
class SessionKey:
    """The key of one session record; ``str(key)`` is the text stored, :meth:`prefix` all of it
    but the session index (what ``--resume`` counts finished sessions by)."""

    teacher: str  #: :func:`teacher_tag`
    task: str
    task_version: int
    backend: str
    decision: str
    index: int
    folds: int
    setup: str  #: the learner's tag and the session budgets' digest
    seed: int
    dataset_sha256: str

    def prefix(self) -> str:
        """Every field but the index, ending where the index starts."""
        return (
            f"session|{self.teacher}|{self.task}@{self.task_version}|{self.backend}|{self.decision}|"
            f"f{self.index % self.folds}of{self.folds}|learner#{self.setup}|{run_tag(self.seed, self.dataset_sha256)}|"
        )

    def __str__(self) -> str:
        return f"{self.prefix()}{self.index:04d}"

    @staticmethod
    def index_of(key: str, prefix: str) -> int | None:
        """The session index of ``key`` if it starts with ``prefix``, else None."""
        if not key.startswith(prefix):
            return None
        try:
            return int(key[len(prefix):])
        except ValueError:
            return None


def predictive_key(teacher: str, version: int, params: dict[str, Any], protocol: str, folds: int, seed: int,
                   dataset_sha256: str) -> str:
    """The key of a learned teacher's predictive record (its out-of-fold scores)."""
    return f"predictive|{teacher_tag(teacher, version, params)}|{protocol}|{folds}|{run_tag(seed, dataset_sha256)}"


def human_key(dataset_sha256: str, task: str, task_version: int, seed: int) -> str:
    """The key of the record holding the dataset's sessions of ``task``."""
    return f"human|{dataset_sha256}|{task}@{task_version}|seed{seed}"
