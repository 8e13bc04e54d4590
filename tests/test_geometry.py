"""robocal.geometry: the one tangent basis the problem, the simulator, the plots and the recording layout use."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from robocal.geometry import tangent_basis


def _normals(seed: int) -> np.ndarray:
    """Random unit normals, a third of them within a few degrees of the x axis and a third of the y axis (both
    branches of the helper rule)."""
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(300, 3))
    n[:100] = [1.0, 0.0, 0.0] + 0.1 * n[:100]
    n[100:200] = [0.0, -1.0, 0.0] + 0.1 * n[100:200]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _old_x_first(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rule geometry.tangent_basis had (problem, pose planning, recording layout)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 = e1 / np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _old_y_first(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The copies the simulator's pose sampler and robocal_plots' plane map had."""
    e1 = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    e1 = e1 / np.linalg.norm(e1)
    return e1, np.cross(n, e1)


@pytest.mark.parametrize(("first", "old"), [("x", _old_x_first), ("y", _old_y_first)])
def test_tangent_basis_equals_the_formulas_it_replaced(
        first: str, old: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> None:
    n_near = {"x": 0, "y": 0}
    for n in _normals(7):
        e1, e2 = tangent_basis(n, first=first)
        o1, o2 = old(n)
        assert np.array_equal(e1, o1) and np.array_equal(e2, o2)
        np.testing.assert_allclose(np.array([e1, e2, n]) @ np.array([e1, e2, n]).T, np.eye(3), atol=1e-12)
        n_near["x"] += abs(n[0]) >= 0.9
        n_near["y"] += abs(n[1]) >= 0.9
    assert min(n_near.values()) > 50  # both branches taken
    if first == "x":
        n = _normals(7)[0]
        assert all(np.array_equal(a, b) for a, b in zip(tangent_basis(n), old(n), strict=True))  # the default


def test_tangent_basis_refuses_an_unknown_axis() -> None:
    with pytest.raises(ValueError, match="first must be 'x' or 'y'"):
        tangent_basis(np.array([0.0, 0.0, 1.0]), first="z")
