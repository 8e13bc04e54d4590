"""Section IV.A metrics on the cable-length residual: RMSE, mean absolute error, MAX (mm).

The paper's 'STD' column is, by its formula, the mean absolute error; we call it ``mean_mm``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

GLITCH_SIGMA = 5.0  # a gross glitch: a standardised cable residual beyond this many robust σ (the default threshold)


def robust_sigma(r: NDArray[np.float64]) -> float:
    """Robust standard deviation 1.4826·MAD of a residual vector (N,) — the scale every outlier test uses."""
    r = np.asarray(r, dtype=float)
    return 1.4826 * float(np.median(np.abs(r - np.median(r))))


def robust_deviation(z: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """|z − median| in robust σ (1.4826·MAD) of ``ref`` (default: z itself) — the scale every outlier test uses."""
    z = np.asarray(z, dtype=float)
    r = z if ref is None else np.asarray(ref, dtype=float)
    return np.asarray(np.abs(z - np.median(r)) / max(robust_sigma(r), 1e-12), dtype=float)


def within_robust(z: NDArray[np.float64], k: float, ref: NDArray[np.float64] | None = None) -> NDArray[np.bool_]:
    """The values within ``k`` robust σ of the median (of ``ref``, default z): what a screening keeps."""
    return np.asarray(robust_deviation(z, ref) <= k, dtype=bool)


def cable_kept_rms(block_rms: Mapping[str, float] | None) -> float:
    """The training cable RMS (mm) an iteration record's ``block_rms`` shows a user: without the gross glitches
    (``cable_kept``) where recorded, else over every sample (records written before it existed); NaN if neither."""
    b = block_rms or {}
    return float(b.get("cable_kept", b.get("cable", float("nan"))))


def cable_metrics(residual_mm: NDArray[np.float64]) -> dict[str, float]:
    """{rmse_mm, mean_mm, max_mm} of a residual vector (N,); NaN for an empty set."""
    r = np.asarray(residual_mm, dtype=float)
    if r.size == 0:
        return {"rmse_mm": float("nan"), "mean_mm": float("nan"), "max_mm": float("nan")}
    a = np.abs(r)
    return {"rmse_mm": float(np.sqrt(np.mean(r**2))), "mean_mm": float(np.mean(a)), "max_mm": float(np.max(a))}
