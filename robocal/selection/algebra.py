"""The matrix algebra both optimisers share (numpy only; LAPACK from scipy where a build inverts M).

* Blocked products: :func:`_gemm` splits mid-size products into blocks below OpenBLAS's multithreading threshold
  unless BLAS runs one thread anyway (on the 2-core target machine, waking BLAS threads costs more than the
  products); :func:`_rows_times` is X·B for a stack of rows.
* Small batched matrices (…, r, r): :func:`_inv_small`, :func:`_logdet_small`, :func:`_mm`, :func:`_t`,
  :func:`_pair_dots`; :func:`_inv_spd` inverts a positive definite M (p, p) or says it is not.
* Adding a configuration: :func:`_add_gains`, the criterion gain of each candidate (rank-r Woodbury /
  determinant lemma), and :class:`_RegularisedInverse`, (M + εI)⁻¹ along a greedy build (ε from
  :func:`_regularisation`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping

import numpy as np

from .result import FloatArray


def _inv_spd(M: FloatArray) -> FloatArray | None:
    """M⁻¹ for a symmetric positive definite M (p, p), or None if M is not numerically PD."""
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None
    d = np.diag(L)
    if d.min() <= math.sqrt(10.0 * M.shape[0] * np.finfo(float).eps) * d.max():
        return None
    Li = np.linalg.inv(L)
    return np.asarray(Li.T @ Li, dtype=float)


_GEMM_BLOCK = 250_000  # m·n·k per block: OpenBLAS runs gemm single-threaded up to 65536·4 = 262144


def _blas_single_threaded(env: Mapping[str, str] | None = None) -> bool:
    """True when OpenBLAS was told to use one thread: the first of the variables it reads (OPENBLAS_NUM_THREADS,
    GOTO_NUM_THREADS, OMP_NUM_THREADS) that is set is 1 — as every robocal entry point sets it
    (:mod:`robocal.threads`) — or there is one CPU. Then :func:`_gemm` need not split its products."""
    e = os.environ if env is None else env
    for var in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"):
        v = e.get(var, "").strip()
        if v and v != "0":
            return v == "1"
    return (os.cpu_count() or 1) == 1


_SINGLE_THREADED = _blas_single_threaded()  # numpy (and its BLAS) is imported by now: the setting it started with


def _gemm(a: FloatArray, b: FloatArray) -> FloatArray:
    """a (m, q) @ b (q, n), split along the longer of m and n into blocks that stay single-threaded in OpenBLAS.

    For the mid-size products here, a multithreaded gemm costs far more than the single-threaded product
    (measured on the 2-core machine: (200×26)·(26×120) 2–10 ms instead of 0.1 ms inside the exchange loop;
    (160×160)·(160×900) 5–16 ms instead of 1–2 ms), worst when the other core is busy. Not split when BLAS runs
    one thread anyway (``_SINGLE_THREADED``): then the blocks only cost calls and a copy.
    """
    m, q = a.shape
    n = b.shape[1]
    if _SINGLE_THREADED or m * q * n <= _GEMM_BLOCK:
        return np.asarray(a @ b, dtype=float)
    if n > m:
        cols = max(1, _GEMM_BLOCK // max(1, m * q))
        return np.concatenate([a @ b[:, j : j + cols] for j in range(0, n, cols)], axis=1)
    rows = max(1, _GEMM_BLOCK // max(1, q * n))
    return np.concatenate([a[i : i + rows] @ b for i in range(0, m, rows)], axis=0)


def _rows_times(X: FloatArray, B: FloatArray) -> FloatArray:
    """X·B for rows X (..., p) and B (p, p): one :func:`_gemm` of the rows stacked, in X's shape."""
    return _gemm(X.reshape(-1, X.shape[-1]), B).reshape(X.shape)


def _inv_small(m: FloatArray) -> FloatArray:
    """Batched inverse of small r×r matrices m (..., r, r); explicit for r ≤ 2 (inf/nan where singular)."""
    r = m.shape[-1]
    with np.errstate(all="ignore"):
        if r == 1:
            return np.asarray(1.0 / m, dtype=float)
        if r == 2:
            det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
            out = np.empty_like(m)
            out[..., 0, 0] = m[..., 1, 1]
            out[..., 1, 1] = m[..., 0, 0]
            out[..., 0, 1] = -m[..., 0, 1]
            out[..., 1, 0] = -m[..., 1, 0]
            return np.asarray(out / det[..., None, None], dtype=float)
    flat = m.reshape(-1, r, r)
    out = np.full_like(flat, np.nan)
    ok = np.linalg.cond(flat) < 1.0 / np.finfo(float).eps
    out[ok] = np.linalg.inv(flat[ok])
    return out.reshape(m.shape)


def _logdet_small(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(sign, log|det|) of small matrices m (..., r, r); explicit for r ≤ 2."""
    r = m.shape[-1]
    if r <= 2:
        det = m[..., 0, 0] if r == 1 else m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
        with np.errstate(divide="ignore"):
            return np.sign(det), np.log(np.abs(det))
    sign, logdet = np.linalg.slogdet(m)
    return np.asarray(sign, dtype=float), np.asarray(logdet, dtype=float)


def _mm(a: FloatArray, b: FloatArray) -> FloatArray:
    """Batched product of small matrices a (..., r, s) @ b (..., s, t) by broadcasting (no per-matrix BLAS call)."""
    out = a[..., :, 0:1] * b[..., 0:1, :]
    for j in range(1, a.shape[-1]):
        out = out + a[..., :, j : j + 1] * b[..., j : j + 1, :]
    return np.asarray(out, dtype=float)


def _t(a: FloatArray) -> FloatArray:
    return np.asarray(np.swapaxes(a, -1, -2), dtype=float)


def _pair_dots(a: FloatArray, b: FloatArray) -> FloatArray:
    """(N, r, r) of a_n b_nᵀ for a, b given row-major as (r, N, p): r² row-wise dot products (r is 1 or 2 here:
    cheaper than N tiny matrix products)."""
    r, n, _ = a.shape
    out = np.empty((n, r, r))
    for i in range(r):  # loop over residual rows (≤ 2), not configurations
        for j in range(r):
            out[:, i, j] = np.einsum("np,np->n", a[i], b[j])
    return out


def _add_gains(Xt: FloatArray, XBt: FloatArray, crit: str) -> FloatArray:
    """Criterion gain (N,) of adding each configuration to M (B = M⁻¹), with G = I + X B Xᵀ: tr(G⁻¹ X B² Xᵀ) (A) or
    log det G (D, −inf where det G ≤ 0); X and X·B given as (r, N, p) (the residual row first, so each row block
    is contiguous). For r ≤ 2 from the entries of the symmetric r×r matrices (six row-wise dot products for r = 2,
    instead of r² per matrix and batched r×r algebra)."""
    r = Xt.shape[0]
    if r > 2:
        G = np.eye(r) + _pair_dots(XBt, Xt)
        if crit == "A":
            return np.asarray(np.sum(_inv_small(G) * _pair_dots(XBt, XBt), axis=(1, 2)), dtype=float)
        sign, logdet = _logdet_small(G)
        return np.asarray(np.where(sign > 0, logdet, -np.inf), dtype=float)

    def dot(u: FloatArray, v: FloatArray) -> FloatArray:
        return np.asarray(np.einsum("np,np->n", u, v), dtype=float)

    with np.errstate(all="ignore"):
        if r == 1:
            g = 1.0 + dot(XBt[0], Xt[0])
            if crit == "A":
                return np.asarray(dot(XBt[0], XBt[0]) / g, dtype=float)
            return np.asarray(np.where(g > 0, np.log(g), -np.inf), dtype=float)
        g00, g01, g11 = 1.0 + dot(XBt[0], Xt[0]), dot(XBt[0], Xt[1]), 1.0 + dot(XBt[1], Xt[1])
        det = g00 * g11 - g01 * g01
        if crit == "A":
            h00, h01, h11 = dot(XBt[0], XBt[0]), dot(XBt[0], XBt[1]), dot(XBt[1], XBt[1])
            return np.asarray((g11 * h00 + g00 * h11 - 2.0 * (g01 * h01)) / det, dtype=float)
        return np.asarray(np.where(det > 0, np.log(det), -np.inf), dtype=float)


def _regularisation(X: FloatArray) -> float:
    """ε of a greedy build on M + εI for candidate rows X (N, r, p): 1e-6 × the average per-configuration
    information (trace X_iᵀX_i / p), 1 where X is 0."""
    n, _, p = X.shape
    scale = float(np.einsum("nrp,nrp->", X, X)) / (n * p)
    return 1e-6 * scale if scale > 0 else 1.0


FRESH_AFTER = 1e3  # B is inverted afresh once the smallest eigenvalue of M exceeds this many ε


class _RegularisedInverse:
    """B = (M + εI)⁻¹ (p, p) along a greedy build; M = Σ X_cᵀX_c of the configurations added so far (:meth:`add`).

    While M is singular, B has components of size 1/ε and the candidates' gains differ only in their ~10th digit:
    B then follows the rank-r update B' = B − (X_c B)ᵀ G_c⁻¹ (X_c B), G_c = I + X_c B X_cᵀ, from B = I/ε, which keeps
    that part exact (symmetrised: the plain update drifts). Once the smallest eigenvalue of M exceeds FRESH_AFTER·ε,
    B is inverted afresh after each addition: the update would carry its error from the singular phase (~1e-6 of
    the gains' spread, enough to swap two near-equal candidates) through the rest of the build.
    """

    def __init__(self, p: int, eps: float) -> None:
        from scipy.linalg import lapack  # here, not at import: keeps scipy off robocal's start-up

        self._potrf, self._potri = lapack.dpotrf, lapack.dpotri
        self.eps = float(eps)
        self.M = self.eps * np.eye(p)
        self.B = np.eye(p) / self.eps
        self.fresh = False
        self._upper = np.triu_indices(p, 1)

    def _inverse(self) -> FloatArray | None:
        """(M + εI)⁻¹ from its Cholesky factor (LAPACK potrf/potri: a fifth of numpy's inv for p ≈ 24), None if M
        is not numerically positive definite."""
        c, info = self._potrf(self.M, lower=1)
        if info != 0:
            return None
        ci, info = self._potri(c, lower=1)
        if info != 0:
            return None
        B = np.asarray(ci, dtype=float)
        B[self._upper] = B.T[self._upper]  # potri fills the lower triangle only
        return B

    def add(self, Xc: FloatArray, XBc: FloatArray) -> None:
        """Add configuration rows Xc (r, p), given XBc = Xc·B (r, p) at the current B."""
        self.M = self.M + Xc.T @ Xc
        if not self.fresh:  # M only grows: once well determined, it stays so
            self.fresh = bool(np.linalg.eigvalsh(self.M)[0] > (1.0 + FRESH_AFTER) * self.eps)
        if self.fresh:
            B = self._inverse()
            if B is not None:
                self.B = B
                return
        Gi = _inv_small(np.eye(Xc.shape[0]) + XBc @ Xc.T)
        if np.all(np.isfinite(Gi)):
            B = self.B - XBc.T @ (Gi @ XBc)
            self.B = 0.5 * (B + B.T)
