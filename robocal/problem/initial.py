"""Closed-form fits for the start of the set-up parameters: a cable anchor from ‖p − a‖ = L + o, a plane by SVD."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def fit_anchor_linear(p: FloatArray, L: FloatArray) -> tuple[FloatArray, float]:
    """Closed-form anchor and cable offset from ‖p − a‖ = L + o (linearised: ‖p‖² − L² = 2p·a + 2Lo + k)."""
    A = np.column_stack([2 * p, 2 * L, np.ones_like(L)])
    b = np.einsum("ij,ij->i", p, p) - L**2
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    return sol[:3], float(sol[3])


def fit_plane_svd(pts: FloatArray, up_hint: FloatArray | None = None) -> tuple[FloatArray, float]:
    """Least-squares plane through points (N,3): unit normal (sign towards ``up_hint``) and offset c = n·x."""
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    n = vt[-1]
    if up_hint is not None and n @ up_hint < 0:
        n = -n
    return n, float(n @ centre)
