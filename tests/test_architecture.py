"""The package's shape: no import cycle among ``hirlbench`` modules, a short top level, one
folder per stage of the pipeline (docs/architecture.md).

Imports are read with ``ast``: module-level and function-level ones alike, leaving out only those
under ``if TYPE_CHECKING:`` (never executed). ``from hirlbench.x import y`` is an import of the
module ``hirlbench.x.y`` when that is a module, else of ``hirlbench.x``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "hirlbench"
#: the shims that keep old public import paths working (each only re-binds its module)
SHIMS = {"hirlbench.testing", "hirlbench.contracts"}


def module_name(path: Path) -> str:
    """``hirlbench/sim/engine.py`` -> ``hirlbench.sim.engine``; a package's ``__init__`` is the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def core_modules() -> dict[str, Path]:
    """Every module of the ``hirlbench`` package, by dotted name."""
    return {module_name(p): p for p in sorted(CORE.rglob("*.py"))}


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                for child in node.body:
                    skip |= {id(n) for n in ast.walk(child)}
    return skip


def imports_of(path: Path, modules: dict[str, Path]) -> set[str]:
    """The ``hirlbench`` modules that ``path`` imports (executed imports only)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_nodes(tree)
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            if base not in modules:
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.add(sub if sub in modules else base)
    out.discard(here)
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules it imports, over the whole ``hirlbench`` package."""
    modules = core_modules()
    return {name: imports_of(path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle_and_skips_type_checking(tmp_path):
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    src = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import hirlbench.x\ndef f():\n    import hirlbench.y\n"
    (tmp_path / "hirlbench").mkdir()
    mod = tmp_path / "hirlbench" / "m.py"
    mod.write_text(src)
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        assert imports_of(mod, {"hirlbench.x": mod, "hirlbench.y": mod, "hirlbench.m": mod}) == {"hirlbench.y"}
    finally:
        ROOT = saved


def test_no_import_cycle_among_hirlbench_modules():
    found = cycles(import_graph())
    assert not found, "import cycles (function-level imports included):\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_top_of_the_package_is_short_and_cli_is_a_package():
    top = sorted(p.name for p in CORE.glob("*.py"))
    assert len(top) <= 15, top
    assert (CORE / "cli" / "__init__.py").is_file() and (CORE / "cli" / "__main__.py").is_file()
    assert not [p for p in top if p.startswith("cli_")], top


def test_the_shims_only_rebind_their_module():
    import hirlbench.contracts
    import hirlbench.plugin.contracts
    import hirlbench.plugin.testing
    import hirlbench.testing

    assert hirlbench.testing is hirlbench.plugin.testing
    assert hirlbench.contracts is hirlbench.plugin.contracts
    for name in SHIMS:
        assert core_modules()[name].stat().st_size < 400, name


def test_the_bundled_datasets_live_at_the_top_of_the_repository():
    from hirlbench_datasets import BUNDLED, DATASETS_DIR

    assert DATASETS_DIR == (ROOT / "datasets").resolve()
    for spec in BUNDLED:
        folder = Path(spec.path).parent
        assert folder.parent == DATASETS_DIR
        assert {"sessions.parquet", "datacard.json", "datacard.md", "SHA256SUMS"} <= {p.name for p in folder.iterdir()}


def test_no_import_cycle_among_the_built_in_plugins_modules():
    global ROOT
    plugins = ROOT / "plugins"
    modules = {}
    for path in sorted(plugins.glob("hirlbench_*/**/*.py")):
        parts = list(path.relative_to(plugins).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    saved, ROOT = ROOT, plugins
    try:
        graph = {name: imports_of(path, modules) for name, path in modules.items()}
    finally:
        ROOT = saved
    found = cycles(graph)
    assert not found, "import cycles in the built-in plugins:\n" + "\n".join(" <-> ".join(c) for c in found)
