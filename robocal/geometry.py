"""Small geometric helpers shared by the problem, the simulator, pose planning and the recording layout."""

from __future__ import annotations

import numpy as np
from numpy.polynomial import legendre
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0])}


def tangent_basis(n: FloatArray, helper: FloatArray | None = None, *,
                  first: str = "x") -> tuple[FloatArray, FloatArray]:
    """An orthonormal basis (e1, e2) of the plane with unit normal ``n`` (3,): e1 = n × helper normalised, e2 = n × e1.

    ``helper`` defaults to the ``first`` axis (``x`` or ``y``), the other one when n is nearly along it
    (|component| ≥ 0.9)."""
    if helper is None:
        if first not in _AXES:
            raise ValueError(f"first must be 'x' or 'y', got {first!r}")
        k, other = (0, "y") if first == "x" else (1, "x")
        helper = _AXES[first] if abs(n[k]) < 0.9 else _AXES[other]
    e1 = np.cross(n, helper)
    e1 = e1 / np.linalg.norm(e1)
    return np.asarray(e1, dtype=float), np.asarray(np.cross(n, e1), dtype=float)


def scaled_order(order: FloatArray, lo: float, hi: float) -> FloatArray:
    """Sample order mapped to [-1, 1] over a recording's span [lo, hi]."""
    return np.asarray(2.0 * (np.asarray(order, dtype=float) - lo) / max(hi - lo, 1e-12) - 1.0, dtype=float)


def drift_basis(s: FloatArray, order: int) -> FloatArray:
    """Legendre polynomials P1..P_order of s in [-1, 1] (N, order): the drift basis (P0 is the cable offset)."""
    s = np.asarray(s, dtype=float)
    if order <= 0:
        return np.zeros((s.size, 0))
    return np.asarray(legendre.legvander(s, order)[:, 1:], dtype=float)
