"""The core names no plugin: no registered task or metric name appears in ``hirlbench/`` code.

Read with ``ast``, so docstrings and comments (prose) are left out and what is checked is code:
string literals, names, attributes, keywords, arguments, function and class names. Task lists,
defaults, leaderboard columns and ranking come from the registry and the specs instead.

Several downstream metrics are named after the field of a session record that they read
(``success``, ``feedback``, ``attempts``, ...; docs/records.md): the engine writes those fields,
the dataset summary derives them from rows, and the label ``feedback`` is the dataset schema's.
Those words are the records' vocabulary, which the core owns, so the general check leaves them
out; the modules that lay out metrics (leaderboard, tuning, predictive evaluation) may not use
even those.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from hirlbench.plugin.manager import get_registry
from hirlbench.sim.teaching import LABELS

CORE = Path(__file__).resolve().parents[1] / "hirlbench"
#: modules that lay metrics out or optimise them: not even a record-field metric name
METRIC_LAYOUT_MODULES = ("report/leaderboard.py", "fit/tune.py", "fit/evaluate.py")
_NAME_LIST = re.compile(r"[a-z0-9_]+(,[a-z0-9_]+)+")  # "a,b,c": a default list of names in one string


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                out.add(id(first.value))
    return out


def words_in_code(source: str) -> list[tuple[int, str]]:
    """(line, word) of every string literal (docstrings excepted) and identifier in ``source``."""
    tree = ast.parse(source)
    docs = _docstrings(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            words = node.value.split(",") if _NAME_LIST.fullmatch(node.value) else [node.value]
            out += [(node.lineno, w) for w in words]
            continue
        elif isinstance(node, ast.Name):
            word = node.id
        elif isinstance(node, ast.Attribute):
            word = node.attr
        elif isinstance(node, (ast.keyword, ast.arg)):
            word = node.arg
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            word = node.name
        else:
            continue
        if word is not None:
            out.append((node.lineno, word))
    return out


def record_vocabulary() -> set[str]:
    """Field names of session records' ``metrics`` (both sides: a session run, a dataset's
    sessions), the dataset summary's session table, and the labels."""
    from hirlbench.data.io import read_table
    from hirlbench.data.summary import session_table
    from hirlbench.run.records import human_sessions
    from hirlbench.sim.session import SessionConfig, run_sessions

    reg = get_registry()
    task = reg.task(reg.default_tasks()[0])
    ran = run_sessions(task, "none", [0], SessionConfig(time_limit_s=5))[0]
    frame = read_table(reg.default_dataset().path)
    one = frame[frame["session_id"] == frame["session_id"].iloc[0]]
    return set(ran["outcome"]) | set(human_sessions(one)[0]["metrics"]) | set(session_table(one).columns) | set(LABELS)


def _core_files(cli: bool) -> list[Path]:
    return [p for p in sorted(CORE.rglob("*.py")) if (p.relative_to(CORE).parts[0] == "cli") == cli]


def _hits(names: set[str], files) -> list[str]:
    hits = []
    for path in files:
        for line, word in words_in_code(path.read_text(encoding="utf-8")):
            if word in names:
                hits.append(f"{path.relative_to(CORE.parent)}:{line}: {word!r}")
    return hits


def test_the_scanner_sees_code_and_skips_prose():
    source = ('"""reach the goal"""\n# reach\nx = "reach"\ndef f(reach_obstacle=1):\n    """sequential"""\n'
              '    return g(sequential=2, tasks="a,sequential", say="reach it, then stop")\n')
    assert sorted(w for _, w in words_in_code(source) if w in {"reach", "reach_obstacle", "sequential"}) == [
        "reach", "reach_obstacle", "sequential", "sequential",
    ]


def _plugin_names() -> set[str]:
    reg = get_registry()
    tasks, metrics = set(reg.names("tasks")), set(reg.names("metrics"))
    assert tasks and metrics
    names = tasks | (metrics - record_vocabulary())
    assert names - tasks, "every metric name is a record field: the check would check no metric"
    return names


def test_no_registered_task_or_metric_name_appears_in_the_core():
    hits = _hits(_plugin_names(), _core_files(cli=False))
    assert not hits, "the core names plugins (use the registry or the spec):\n" + "\n".join(hits)


def test_no_registered_task_or_metric_name_appears_in_the_cli():
    hits = _hits(_plugin_names(), _core_files(cli=True))
    assert not hits, "the CLI names plugins (use the registry or the spec):\n" + "\n".join(hits)


@pytest.mark.parametrize("module", METRIC_LAYOUT_MODULES)
def test_the_modules_that_lay_out_metrics_name_none_at_all(module):
    names = set(get_registry().names("metrics")) | set(get_registry().names("tasks"))
    hits = _hits(names, [CORE / module])
    assert not hits, "columns, ranking and objectives come from MetricSpec:\n" + "\n".join(hits)
