"""Small geometric helpers shared by the problem, the simulator, pose planning and the recording layout."""

from __future__ import annotations

import numpy as np
from numpy.polynomial import legendre
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def tangent_basis(n: FloatArray, helper: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """An orthonormal basis (e1, e2) of the plane with unit normal ``n`` (3,): e1 = n × helper normalised, e2 = n × e1.

    ``helper`` defaults to the x axis (the y axis when n is nearly along x)."""
    if helper is None:
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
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
