"""``docs/contracts.md``, rendered from the code: every runtime Protocol of
:mod:`hirlbench.plugin.contracts` and the teaching contract's data (:mod:`hirlbench.sim.teaching`),
each member with its signature and the first paragraph of its docstring (or its ``#:`` comment).

``python -c "from hirlbench.tools.contracts_doc import write; write()"`` rewrites the page; ``tests/test_plugin_docs.py`` fails
when the page and the code differ, so a contributor reads the contracts without opening source.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import sys
from pathlib import Path
from typing import Any

PAGE = Path(__file__).resolve().parents[2] / "docs" / "contracts.md"
#: the teaching contract's classes, in the order the page shows them
TEACHING = ("StepContext", "SessionContext", "LearnerView", "Feedback", "Demonstration", "PastFeedback",
            "RecordedSession")

HEAD = """# The contracts, member by member

Generated from the code by `hirlbench.tools.contracts_doc.write()` (a test fails when the two
differ); the prose is in docs/plugin-hooks.md, docs/learners.md and docs/engine.md. A plugin's
objects need the members listed here; `hirlbench.testing`'s checkers (`check_teacher`,
`check_task`, `check_learner`, `check_metric`) test them.
"""


def _first_paragraph(doc: str | None) -> str:
    text = inspect.cleandoc(doc or "").split("\n\n")[0]
    return " ".join(text.split())


def _cell(text: str) -> str:
    return text.replace("|", "&#124;")


def _comments(cls: type) -> dict[str, str]:
    """``{attribute: its #: comment}`` from the class body (on the attribute's line or the line above)."""
    out: dict[str, str] = {}
    above = ""
    for line in inspect.getsource(cls).splitlines():
        m = re.match(r"\s+(\w+)\s*:.*?#:\s*(.*)$", line)
        if m:
            out[m.group(1)] = m.group(2).strip()
        else:
            bare = re.match(r"\s+(\w+)\s*:", line)
            if bare and above:
                out[bare.group(1)] = above
        comment = re.match(r"\s+#:\s*(.*)$", line)
        above = comment.group(1).strip() if comment else ""
    return out


def _signature(fn: Any) -> str:
    sig = inspect.signature(fn)
    params = [p for p in sig.parameters.values() if p.name != "self"]
    return str(sig.replace(parameters=params)).replace("'", "")


def _members(cls: type) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    comments = _comments(cls)
    if dataclasses.is_dataclass(cls):
        for f in dataclasses.fields(cls):
            typ = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
            rows.append((f"`{f.name}: {typ.strip(chr(34))}`", comments.get(f.name, "")))
    else:
        for name, typ in cls.__dict__.get("__annotations__", {}).items():
            rows.append((f"`{name}: {typ if isinstance(typ, str) else getattr(typ, '__name__', typ)}`",
                         comments.get(name, "")))
    for name, value in cls.__dict__.items():
        if name.startswith("_") and name != "__call__":
            continue
        if isinstance(value, property):
            rows.append((f"`{name}` (property)", _first_paragraph(value.__doc__)))
        elif inspect.isfunction(value) and not dataclasses.is_dataclass(cls):
            rows.append((f"`{name}{_signature(value)}`", _first_paragraph(value.__doc__)))
    return rows


def _section(cls: type, where: str) -> list[str]:
    out = [f"## `{cls.__name__}` ({where})", "", inspect.cleandoc(cls.__doc__ or ""), ""]
    rows = _members(cls)
    if rows:
        out += ["| member | what it is |", "|---|---|"]
        out += [f"| {_cell(a)} | {_cell(b)} |" for a, b in rows]
        out.append("")
    return out


def render() -> str:
    """The page's text."""
    from hirlbench.plugin import contracts
    from hirlbench.sim import teaching

    lines = [HEAD, "# Protocols (`hirlbench.contracts`)", ""]
    for name, obj in vars(contracts).items():
        if inspect.isclass(obj) and getattr(obj, "_is_protocol", False) and obj.__module__ == contracts.__name__:
            lines += _section(obj, "`hirlbench.contracts`")
    lines += ["# The teaching contract's data (`hirlbench`, `hirlbench.sim.teaching`)", ""]
    for name in TEACHING:
        lines += _section(getattr(teaching, name), "`hirlbench.sim.teaching`")
    return "\n".join(lines).rstrip("\n") + "\n"


def write() -> None:
    """Rewrite docs/contracts.md from the code."""
    PAGE.write_text(render(), encoding="utf-8")
    print(f"wrote {PAGE}", file=sys.stderr)
