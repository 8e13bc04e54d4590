"""robocal/ stays a pure numerical core; dependencies point inwards; one plotting module."""

from __future__ import annotations

import ast
import re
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
