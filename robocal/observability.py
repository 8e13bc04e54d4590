"""Observability indices O1–O6 of a stacked identification Jacobian (paper Sec. III.A, eq. (8)).

All functions work on plain arrays: a stacked Jacobian ``J2d`` (m, p) — m residual rows (all rows of all
selected configurations), p identifiable parameters, already column-scaled by the caller (see
:func:`scale_columns`) — or its singular values ``s`` (..., p), batch axes first.

Conventions
-----------
* There are always p singular values: σ1 ≥ … ≥ σp ≥ 0. When m < p the missing ones are 0 (the p parameters
  cannot be determined from fewer rows than parameters).
* Rank deficiency: singular values below ``max(m, p)·eps·σ1`` (NumPy's ``matrix_rank`` tolerance) are set to 0,
  and every index of a rank-deficient Jacobian is exactly 0 — never inf or nan.
* ``n_configs`` (N) is the number of configurations whose rows are stacked; only O1 uses it.

Indices (larger is better for all of them):

====  ==========================  =====================================================
O1    Borm–Menq                   (σ1·σ2···σp)^(1/p) / √N
O2    Driels–Pathre               σp / σ1  (inverse condition number)
O3    Nahvi (minimum s.v.)        σp
O4    Nahvi–Hollerbach            σp² / σ1  (noise amplification index)
O5    Sun–Hollerbach              1 / Σ_i (1/σ_i)
O6    Wang et al., eq. (8)        [ (1/N0) Σ_i (1/σ_i²)^(V/2) ]^(−1/V),  V = 2 by default
====  ==========================  =====================================================

Choice for O6: the paper writes the sum in (8) as running over i = 1..N0, where N0 is introduced as the number
of measuring configurations, while Σ in (7) holds m singular values σ1..σm; the text is ambiguous. Here the sum
runs over the singular values and **N0 is the number of singular values** (= p), which makes O6 a power mean
of the σ_i (of order −V) that is independent of how many configurations are stacked. With V = 2,
O6 = sqrt(p / trace((JᵀJ)⁻¹)), i.e. O6 is A-optimality. Scaling J by c scales O1, O3, O4, O5 and O6 by c;
O2 is scale invariant.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

INDEX_NAMES: tuple[str, ...] = ("O1", "O2", "O3", "O4", "O5", "O6")
#: Indices that never fall when rows are added to a design (every eigenvalue of JᵀJ grows with an added PSD term):
#: for these the best index over k configurations is non-decreasing in k.
MONOTONE_INDICES: tuple[str, ...] = ("O3", "O5", "O6")

__all__ = [
    "INDEX_NAMES",
    "all_indices",
    "check_index_name",
    "check_v",
    "from_singular_values",
    "index",
    "o1",
    "o2",
    "o3",
    "o4",
    "o5",
    "o6",
    "predicted_std",
    "scale_columns",
    "singular_values",
]


def check_index_name(name: str) -> str:
    """``name`` if it is one of O1..O6, else ValueError."""
    if name not in INDEX_NAMES:
        raise ValueError(f"unknown observability index {name!r}; expected one of {', '.join(INDEX_NAMES)}")
    return name


def check_v(V: float) -> float:
    """O6's power ``V`` as a float if it is positive and finite, else ValueError."""
    if not (math.isfinite(V) and V > 0):
        raise ValueError(f"V must be a positive finite number, got {V}")
    return float(V)


def _check_n_configs(n_configs: int) -> int:
    if int(n_configs) != n_configs or n_configs < 1:
        raise ValueError(f"n_configs must be a positive integer, got {n_configs}")
    return int(n_configs)


def _as_2d(J2d: ArrayLike) -> FloatArray:
    J = np.asarray(J2d, dtype=float)
    if J.ndim != 2:
        raise ValueError(f"J2d must have shape (m, p), got {J.shape}")
    if J.shape[1] == 0:
        raise ValueError("J2d must have at least one column (parameter)")
    if not np.all(np.isfinite(J)):
        raise ValueError("J2d must be finite")
    return J


def _as_sv(s: ArrayLike) -> FloatArray:
    a = np.asarray(s, dtype=float)
    if a.ndim < 1 or a.shape[-1] == 0:
        raise ValueError(f"singular values must have shape (..., p) with p >= 1, got {a.shape}")
    if np.any(a < 0) or not np.all(np.isfinite(a)):
        raise ValueError("singular values must be finite and >= 0")
    return a


def singular_values(J2d: ArrayLike) -> FloatArray:
    """Singular values (p,) of J2d (m, p), descending, zero-padded when m < p, zeroed below the rank tolerance."""
    J = _as_2d(J2d)
    m, p = J.shape
    s = np.zeros(p)
    if m > 0:
        sv = np.linalg.svd(J, compute_uv=False)
        s[: sv.size] = sv
    tol = s[0] * max(m, p) * np.finfo(float).eps if p else 0.0
    s[s <= tol] = 0.0
    return s


def _smin_smax(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    return np.min(s, axis=-1), np.max(s, axis=-1)


def o1(s: ArrayLike, n_configs: int) -> FloatArray:
    """Borm–Menq O1 = (Π σ_i)^(1/p) / √N for singular values s (..., p); 0 if any σ_i = 0."""
    a = _as_sv(s)
    n = _check_n_configs(n_configs)
    pos = np.all(a > 0, axis=-1)
    logs = np.log(np.where(a > 0, a, 1.0))
    return np.asarray(np.where(pos, np.exp(np.mean(logs, axis=-1)), 0.0) / math.sqrt(n), dtype=float)


def o2(s: ArrayLike) -> FloatArray:
    """Driels–Pathre O2 = σ_min / σ_max for s (..., p); 0 when σ_max = 0."""
    smin, smax = _smin_smax(_as_sv(s))
    return np.asarray(np.where(smax > 0, smin / np.where(smax > 0, smax, 1.0), 0.0), dtype=float)


def o3(s: ArrayLike) -> FloatArray:
    """Nahvi O3 = σ_min for s (..., p)."""
    smin, _ = _smin_smax(_as_sv(s))
    return np.asarray(smin, dtype=float)


def o4(s: ArrayLike) -> FloatArray:
    """Nahvi–Hollerbach noise amplification index O4 = σ_min² / σ_max for s (..., p); 0 when σ_max = 0."""
    smin, smax = _smin_smax(_as_sv(s))
    return np.asarray(np.where(smax > 0, smin**2 / np.where(smax > 0, smax, 1.0), 0.0), dtype=float)


def o5(s: ArrayLike) -> FloatArray:
    """Sun–Hollerbach O5 = 1 / Σ_i (1/σ_i) for s (..., p); 0 if any σ_i = 0."""
    a = _as_sv(s)
    pos = np.all(a > 0, axis=-1)
    inv = np.sum(1.0 / np.where(a > 0, a, 1.0), axis=-1)
    return np.asarray(np.where(pos, 1.0 / inv, 0.0), dtype=float)


def o6(s: ArrayLike, V: float = 2.0) -> FloatArray:
    """Eq. (8): O6 = [ (1/N0) Σ_i σ_i^(−V) ]^(−1/V) for s (..., p), N0 = p (number of singular values).

    0 if any σ_i = 0. Evaluated as σ_min·[(1/N0) Σ (σ_min/σ_i)^V]^(−1/V) so large V does not overflow.
    The paper's N0 is ambiguous (configurations vs singular values); see the module docstring.
    """
    a = _as_sv(s)
    v = check_v(V)
    smin, _ = _smin_smax(a)
    pos = smin > 0
    safe_min = np.where(pos, smin, 1.0)
    ratio = safe_min[..., None] / np.where(a > 0, a, 1.0)
    mean = np.mean(ratio**v, axis=-1)
    return np.asarray(np.where(pos, safe_min * mean ** (-1.0 / v), 0.0), dtype=float)


def from_singular_values(s: ArrayLike, name: str, n_configs: int, V: float = 2.0) -> FloatArray:
    """Index ``name`` (O1..O6) of singular values s (..., p), shape (...). Zeros in s mean rank deficiency."""
    check_index_name(name)
    if name == "O1":
        return o1(s, n_configs)
    if name == "O2":
        return o2(s)
    if name == "O3":
        return o3(s)
    if name == "O4":
        return o4(s)
    if name == "O5":
        return o5(s)
    return o6(s, V)


def index(J2d: ArrayLike, name: str, n_configs: int, V: float = 2.0) -> float:
    """Observability index ``name`` ("O1".."O6") of the stacked Jacobian J2d (m, p) of ``n_configs`` configurations.

    0.0 for a rank-deficient J2d (including m < p).
    """
    check_index_name(name)
    _check_n_configs(n_configs)
    check_v(V)
    return float(from_singular_values(singular_values(J2d), name, n_configs, V))


def all_indices(J2d: ArrayLike, n_configs: int, V: float = 2.0) -> dict[str, float]:
    """All six indices {"O1": …, …, "O6": …} of J2d (m, p), from one SVD."""
    _check_n_configs(n_configs)
    check_v(V)
    s = singular_values(J2d)
    return {name: float(from_singular_values(s, name, n_configs, V)) for name in INDEX_NAMES}


def predicted_std(J2d: ArrayLike, sigma: float = 1.0) -> FloatArray:
    """Predicted parameter standard deviations (p,) = sqrt(diag((JᵀJ)⁻¹))·sigma for J2d (m, p).

    ``sigma`` is the residual (measurement) standard deviation in residual units; the result is in the
    (scaled) parameter units of J's columns. Computed by SVD (pseudo-inverse safe): a parameter whose unit
    vector has a component above 1e-8 in the numerical null space of J is not determined and gets ``inf``;
    the others get the pseudo-inverse value.
    """
    J = _as_2d(J2d)
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma}")
    m, p = J.shape
    if m == 0:
        return np.full(p, np.inf)
    _, sv, vt = np.linalg.svd(J, full_matrices=True)
    s = np.zeros(p)
    s[: sv.size] = sv
    tol = s[0] * max(m, p) * np.finfo(float).eps
    keep = s > tol
    v = vt.T  # (p, p), columns = right singular vectors
    var = np.sum(v[:, keep] ** 2 / s[keep] ** 2, axis=1)
    null_weight = np.sqrt(np.sum(v[:, ~keep] ** 2, axis=1))
    std = np.sqrt(var) * sigma
    return np.asarray(np.where(null_weight > 1e-8, np.inf, std), dtype=float)


def scale_columns(J: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Scale each column (last axis) of J (m, p) — or a stack (N, r, p) — to unit 2-norm.

    Returns ``(Js, scale)`` with ``Js = J / scale`` and ``scale`` (p,) the column norms over all other axes;
    zero columns keep scale 1 (left alone). A parameter step x in J's units is ``x = xs / scale`` for a step
    xs in the scaled units.
    """
    a = np.asarray(J, dtype=float)
    if a.ndim < 2:
        raise ValueError(f"J must have shape (m, p) or (N, r, p), got {a.shape}")
    norms = np.sqrt(np.sum(a.reshape(-1, a.shape[-1]) ** 2, axis=0))
    scale = np.where(norms > 0, norms, 1.0)
    return np.asarray(a / scale, dtype=float), np.asarray(scale, dtype=float)
