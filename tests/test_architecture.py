"""robocal/ stays a pure numerical core; dependencies point inwards."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN_IN_CORE = {"streamlit", "serial", "pymodbus", "rerun", "plotly", "drivers", "sessions", "app", "tqdm"}


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("path", sorted((REPO / "robocal").rglob("*.py")), ids=lambda p: str(p.relative_to(REPO)))
def test_core_imports_only_numerics(path: Path) -> None:
    bad = imports_of(path) & FORBIDDEN_IN_CORE
    assert not bad, f"{path.relative_to(REPO)} imports {sorted(bad)}"


@pytest.mark.parametrize("pkg", ["drivers", "sessions"])
def test_middle_layer_does_not_import_app(pkg: str) -> None:
    for path in (REPO / pkg).rglob("*.py"):
        assert "app" not in imports_of(path) and "streamlit" not in imports_of(path), path
