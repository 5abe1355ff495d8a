"""Every hook has a section in docs/plugin-hooks.md (as datasette's meta-test does), and the
contract Protocols describe the built-in items."""

from __future__ import annotations

import re
from pathlib import Path

from hirlbench.plugin import hookspecs
from hirlbench.contracts import Task, Teacher
from hirlbench.plugin.manager import get_registry

DOCS = (Path(__file__).resolve().parents[1] / "docs" / "plugin-hooks.md").read_text()


def _hooks():
    return sorted(n for n in dir(hookspecs) if n.startswith("register_"))


def test_every_hook_has_a_docs_section():
    sections = set(re.findall(r"^## `?(register_\w+)", DOCS, flags=re.M))
    missing = [h for h in _hooks() if h not in sections]
    assert not missing, f"hooks without a section in docs/plugin-hooks.md: {missing}"


def test_built_in_tasks_and_teachers_satisfy_the_protocols():
    reg = get_registry()
    for spec in reg.items("tasks"):
        env = spec.make(backend="kinematic" if "kinematic" in spec.backends else None)
        try:
            assert isinstance(env, Task), spec.name
        finally:
            env.close()
    for spec in reg.items("teachers"):
        if spec.family == "scripted":
            assert isinstance(spec.build(), Teacher), spec.name


def test_the_contracts_page_is_the_code_rendered():
    """docs/contracts.md lists every Protocol and teaching-contract member; regenerate it with
    `python -c "from hirlbench.tools.contracts_doc import write; write()"` when the contracts change."""
    from hirlbench.tools.contracts_doc import PAGE, render

    assert PAGE.read_text(encoding="utf-8") == render(), "docs/contracts.md is stale: python -c 'from hirlbench.tools.contracts_doc import write; write()'"
