"""Section IV.A metrics on the cable-length residual: RMSE, mean absolute error, MAX (mm).

The paper's 'STD' column is, by its formula, the mean absolute error; we call it ``mean_mm``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from statistics import NormalDist

import numpy as np
from numpy.typing import NDArray

GLITCH_SIGMA = 5.0  # a gross glitch: a standardised cable residual beyond this many robust σ (the default threshold)


def normal_quantile(p: float) -> float:
    """The standard normal quantile Φ⁻¹(p), 0 < p < 1 (the standard library's, Wichura's AS 241: scipy.special
    would cost 0.1 s of import in every fresh process for this one number)."""
    return NormalDist().inv_cdf(p)


def t_quantile(p: float, df: int) -> float:
    """Student's t quantile for ``df`` ≥ 1 (an integer) degrees of freedom, 0 < p < 1; NaN for df < 1.

    The CDF of an integer df is a finite sum (Abramowitz & Stegun 26.7.3-4, in θ = atan(t/√df)); it is inverted by
    bisection on θ to the last bit.
    """
    if df < 1:
        return float("nan")
    if int(df) != df:
        raise ValueError(f"t_quantile: df must be an integer, got {df!r}")
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile: p must be in (0, 1), got {p!r}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    target = 2.0 * p - 1.0  # P(|T| ≤ t)
    lo, hi = 0.0, math.pi / 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if _t_two_sided(mid, int(df)) < target:
            lo = mid
        else:
            hi = mid
    return math.sqrt(df) * math.tan(0.5 * (lo + hi))


def _t_two_sided(theta: float, df: int) -> float:
    """P(|T| ≤ √df·tan θ) for T ~ t(df), df ≥ 1 an integer (A&S 26.7.3 odd df, 26.7.4 even df)."""
    s, c2 = math.sin(theta), math.cos(theta) ** 2
    if df % 2:  # odd
        if df == 1:
            return 2.0 * theta / math.pi
        term, total = 1.0, 1.0
        for k in range(1, (df - 1) // 2):
            term *= c2 * (2 * k) / (2 * k + 1)
            total += term
        return 2.0 / math.pi * (theta + s * math.cos(theta) * total)
    term, total = 1.0, 1.0
    for k in range(1, df // 2):
        term *= c2 * (2 * k - 1) / (2 * k)
        total += term
    return s * total


def chi2_sf(x: float, df: float) -> float:
    """P(χ²_df > x), the upper tail of the χ² distribution with ``df`` > 0 (not necessarily integer) degrees of
    freedom: the regularised incomplete gamma Q(df/2, x/2), by its series below a+1 and Lentz's continued fraction
    above (Numerical Recipes 6.2), to ~1e-14 — scipy.special would cost 0.1 s of import for it. NaN for df ≤ 0."""
    if not df > 0 or x != x:
        return float("nan")
    if x <= 0:
        return 1.0
    a, y = 0.5 * df, 0.5 * x
    log_front = a * math.log(y) - y - math.lgamma(a)
    if y < a + 1.0:  # P by the series, Q = 1 − P
        term = total = 1.0 / a
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= y / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return float(min(max(1.0 - total * math.exp(log_front), 0.0), 1.0))
    tiny = 1e-300
    b = y + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        step = d * c
        h *= step
        if abs(step - 1.0) < 1e-16:
            break
    return float(min(max(math.exp(log_front) * h, 0.0), 1.0))


def chi2_quantile(p: float, df: float) -> float:
    """The χ² quantile x with P(χ²_df ≤ x) = p, 0 < p < 1, by bisection on :func:`chi2_sf`; NaN for df ≤ 0."""
    if not df > 0:
        return float("nan")
    if not 0.0 < p < 1.0:
        raise ValueError(f"chi2_quantile: p must be in (0, 1), got {p!r}")
    lo, hi = 0.0, max(1.0, df)
    while 1.0 - chi2_sf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if 1.0 - chi2_sf(mid, df) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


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
