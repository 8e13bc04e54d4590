"""robocal/ stays a pure numerical core; dependencies point inwards; one plotting module."""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN_IN_CORE = {"streamlit", "serial", "pymodbus", "rerun", "plotly", "drivers", "sessions", "app", "tqdm",
                     "robocal_plots", "matplotlib"}
# the I/O modules of the core: the only ones that may read tables with pandas / openpyxl
IO_PACKAGE = REPO / "robocal" / "io"
IO_MODULES = {REPO / "robocal" / "targets_io.py"}  # TARGETS.csv reader (robocal.compensate's I/O)
PLOTS = REPO / "robocal_plots"
SOURCES = ("robocal", "robocal_plots", "drivers", "sessions", "app", "benchmarks")


def _tree(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"))


def imports_of(path: Path) -> set[str]:
    """Top-level package names ``path`` imports: import statements (also inside functions) and
    ``importlib.import_module("x...")`` / ``__import__("x...")`` with a literal name."""
    out: set[str] = set()
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if name in ("import_module", "__import__"):
                out.add(node.args[0].value.split(".")[0])
    return out


def _py(*dirs: str) -> list[Path]:
    return sorted(p for d in dirs for p in (REPO / d).rglob("*.py"))


def _rel(p: Path) -> str:
    return str(p.relative_to(REPO))


@pytest.mark.parametrize("path", _py("robocal"), ids=_rel)
def test_core_imports_only_numerics(path: Path) -> None:
    bad = imports_of(path) & FORBIDDEN_IN_CORE
    assert not bad, f"{_rel(path)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", _py("robocal"), ids=_rel)
def test_pandas_only_in_the_io_modules(path: Path) -> None:
    if IO_PACKAGE in path.parents or path in IO_MODULES:
        return
    bad = imports_of(path) & {"pandas", "openpyxl"}
    assert not bad, f"{_rel(path)} imports {sorted(bad)}; table I/O belongs in robocal/io/"


@pytest.mark.parametrize("pkg", ["drivers", "sessions"])
def test_middle_layer_does_not_import_app(pkg: str) -> None:
    for path in (REPO / pkg).rglob("*.py"):
        assert "app" not in imports_of(path) and "streamlit" not in imports_of(path), path


@pytest.mark.parametrize("path", [p for p in _py("benchmarks") if p.name != "bench_app.py"], ids=_rel)
def test_benchmarks_do_not_import_app(path: Path) -> None:
    """The benchmarks use the core (robocal.bench) and the plotting module; only bench_app.py measures the app."""
    assert "app" not in imports_of(path), f"{_rel(path)} imports app/"


def test_plotting_module_depends_only_on_the_core() -> None:
    for path in _py("robocal_plots"):
        bad = imports_of(path) & {"app", "sessions", "drivers", "streamlit", "matplotlib"}
        assert not bad, f"{_rel(path)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", [p for p in _py(*SOURCES) if PLOTS not in p.parents], ids=_rel)
def test_figures_are_drawn_only_in_robocal_plots(path: Path) -> None:
    """No figure is built outside robocal_plots (no plotly trace or figure constructor, no make_subplots, no
    matplotlib), so every figure is drawn once."""
    assert "matplotlib" not in imports_of(path), f"{_rel(path)} imports matplotlib"
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Call):
            fn = node.func
            drawn = (isinstance(fn, ast.Attribute) and isinstance(fn.value, ast.Name) and fn.value.id == "go") or \
                (isinstance(fn, ast.Name) and fn.id == "make_subplots")
            assert not drawn, f"{_rel(path)}:{node.lineno} builds a plotly figure; draw it in robocal_plots"


@pytest.mark.parametrize("path", sorted(p for d in SOURCES for p in (REPO / d).rglob("*.py")),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_long_modules_state_why(path: Path) -> None:
    """Issue 12.6: no module over ~500 lines without the reason stated in its docstring."""
    text = path.read_text(encoding="utf-8")
    if text.count("\n") <= 520:
        return
    doc = ast.get_docstring(ast.parse(text)) or ""
    assert re.search(r"(over|longer than) ~?500 lines", doc, re.I), f"{path}: {text.count(chr(10))} lines, no reason"


GRAPH_PACKAGES = ("robocal", "robocal_plots", "drivers", "sessions", "app")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module → the project modules it imports (top level and inside functions; ``from pkg import name`` counts as
    the submodule ``pkg.name`` where one exists, else as ``pkg``)."""
    paths = _py(*GRAPH_PACKAGES)
    mods = {_module_name(p): p for p in paths}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(_tree(path)):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                while t and t not in mods:  # import a.b.c of a module a.b (attribute c)
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative): the strongly connected components of ``graph``."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    out.append(sorted(comp))
    return out


def test_strongly_connected_components_find_a_cycle() -> None:
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert sorted(strongly_connected(g)) == [["a", "b", "c"], ["d"], ["e"]]


def test_import_graph_sees_relative_and_lazy_imports() -> None:
    g = import_graph()
    assert {"robocal.glitches", "robocal.solvers.base"} <= g["robocal.calibrate"]  # from .x import / from .pkg.x
    assert "app.services.archive" in g["app.services"]  # a package re-exporting its submodule
    assert "app.services" in g["app.launch"]  # imported inside main() only


def test_no_import_cycles() -> None:
    """Issue 12.6: the project's modules import each other without cycles (lazy imports inside functions
    included: a cycle broken only by import order is still a cycle)."""
    cycles = [c for c in strongly_connected(import_graph()) if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def numbers_24(source: str) -> list[int]:
    """Lines of ``source`` with a number token 24 in code (strings, docstrings and comments not included)."""
    return [t.start[0] for t in tokenize.generate_tokens(io.StringIO(source).readline)
            if t.type == tokenize.NUMBER and t.string == "24"]


def test_numbers_24_sees_code_not_prose() -> None:
    assert numbers_24('"""The 24 DH parameters."""\nx = y[:24]  # all 24\nz = "24"\n') == [2]


@pytest.mark.parametrize("path", sorted([*(REPO / "robocal").rglob("*.py"), *(REPO / "benchmarks").rglob("*.py")]),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_dh_count_is_named(path: Path) -> None:
    """Issue 12.1: the DH parameter count is robocal.kinematics.N_DH (or a problem's ``is_dh`` mask), never a
    literal 24 in code."""
    lines = numbers_24(path.read_text(encoding="utf-8"))
    assert not lines, f"{path.relative_to(REPO)}: a literal 24 on line(s) {lines}: use N_DH"


def test_default_robot_is_named_once() -> None:
    """Issue 12.2: the default preset's name is a string in code only where DEFAULT_ROBOT is defined (benchmarks
    name the paper's robot on purpose); robocal.robots, which defines it, imports nothing."""
    from robocal.robots import DEFAULT_ROBOT

    found = sorted(str(p.relative_to(REPO)) for src in SOURCES if src != "benchmarks" for p in (REPO / src).rglob("*.py")
                   if any(isinstance(n, ast.Constant) and n.value == DEFAULT_ROBOT for n in ast.walk(_tree(p))))
    assert found == ["robocal/robots/__init__.py"]
    assert imports_of(REPO / "robocal" / "robots" / "__init__.py") == set()
