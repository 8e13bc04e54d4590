"""The exchange's swap scores: the criterion gain of every (chosen, candidate) swap at once, for M⁻¹ = B.

Swapping configuration j out and c in is a rank-2r update of M; its gain follows from the Schur complement of the
2r×2r capacitance matrix, so all k·(N−k) swaps cost a few batched r×r products and M is never refactorised
(:func:`_swap_gains`). For r ≤ 2 (the rigs: cable and plane rows) :func:`_swap_gains_small` evaluates the same
gains on the entries of the r×r matrices, with fewer operations per pair (:func:`_pair_gains`).
"""

from __future__ import annotations

import numpy as np

from .algebra import _gemm, _inv_small, _logdet_small, _mm, _rows_times, _t
from .result import FloatArray, IntArray


def _swap_gains(X: FloatArray, B: FloatArray, S: IntArray, C: IntArray, crit: str) -> FloatArray:
    """Criterion gain (len(S), len(C)) of swapping chosen S[j] out and candidate C[c] in, for M⁻¹ = B.

    M' = M + Uᵀ D U with U = [X_j; X_c] (2r×p), D = diag(−I, I). With the capacitance C4 = D + U B Uᵀ =
    [[P, Q], [Qᵀ, R]] (P = −I + X_j B X_jᵀ, Q = X_j B X_cᵀ, R = I + X_c B X_cᵀ) and its Schur complement
    Σ = P − Q R⁻¹ Qᵀ (Y = Q R⁻¹):
      A: trace(M⁻¹) − trace(M'⁻¹) = tr(C4⁻¹ U B² Uᵀ) = tr(R⁻¹ H_cc) + tr(Σ⁻¹ (H_jj − Y H_cj − H_jc Yᵀ + Y H_cc Yᵀ)),
         H_ab = X_a B² X_bᵀ;
      D: log det M' − log det M = log det R + log|det Σ| (valid only where (−1)^r det Σ > 0).
    Only r×r matrices per pair: all k·(N−k) swaps cost a few batched r×r products. For r ≤ 2 (the rigs: cable and
    plane rows) :func:`_swap_gains_small` evaluates the same gains with fewer operations per pair.
    """
    if X.shape[1] <= 2:
        try:
            gain = _swap_gains_small(X, B, S, C, crit)
        except np.linalg.LinAlgError:  # some R_c not numerically positive definite (B far from PD): the general way
            pass
        else:
            return np.asarray(np.where(np.isfinite(gain), gain, -np.inf), dtype=float)
    n, r, p = X.shape
    XS, XC = X[S], X[C]
    ns, nc = S.size, C.size
    # only the rows swapped in and out: a product over the whole pool (10⁴ candidates) would cost most of the time
    XBS, XBC = _rows_times(XS, B), _rows_times(XC, B)
    eye_r = np.eye(r)

    def cross(a: FloatArray, b: FloatArray) -> FloatArray:  # (ns, nc, r, r) of a_j b_cᵀ
        return _gemm(a.reshape(ns * r, -1), b.reshape(nc * r, -1).T).reshape(ns, r, nc, r).transpose(0, 2, 1, 3)

    P = (np.einsum("jrq,jsq->jrs", XBS, XS) - eye_r)[:, None]  # (ns, 1, r, r)
    R = np.einsum("crq,csq->crs", XBC, XC) + eye_r  # (nc, r, r)
    Rinv = _inv_small(R)
    Q = cross(XBS, XC)  # (ns, nc, r, r)
    Y = _mm(Q, Rinv[None])
    Sig = P - _mm(Y, _t(Q))
    with np.errstate(all="ignore"):
        if crit == "A":
            Hss = np.einsum("jrq,jsq->jrs", XBS, XBS)[:, None]
            Hcc = np.einsum("crq,csq->crs", XBC, XBC)
            YHcs = _mm(Y, _t(cross(XBS, XBC)))  # Y H_cj
            T = Hss - YHcs - _t(YHcs) + _mm(_mm(Y, Hcc[None]), _t(Y))
            gain = np.sum(Rinv * Hcc, axis=(1, 2))[None, :] + np.sum(_inv_small(Sig) * T, axis=(2, 3))
        else:
            sign_r, ld_r = _logdet_small(R)
            sign_s, ld_s = _logdet_small(Sig)
            ok = (sign_r > 0)[None, :] & (sign_s * (-1.0) ** r > 0)
            gain = np.where(ok, ld_r[None, :] + ld_s, -np.inf)
    return np.asarray(np.where(np.isfinite(gain), gain, -np.inf), dtype=float)


def _whitening(R: FloatArray, H: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """Per candidate c, A_c (r, r) with A_c R_c A_cᵀ = I and A_c H_c A_cᵀ = diag(d_c) (d (nc, r)), for R (nc, r, r)
    symmetric positive definite and H (nc, r, r) symmetric (None: A_c = L_c⁻¹ of R_c = L_c L_cᵀ, d = 0)."""
    Li = _inv_small(np.asarray(np.linalg.cholesky(R), dtype=float))
    if H is None:
        return Li, np.zeros(R.shape[:2])
    d, O = np.linalg.eigh(_mm(_mm(Li, H), _t(Li)))
    return _mm(_t(O), Li), np.asarray(d, dtype=float)


_PAIR_BLOCK = 8192  # pairs per block of the element-wise swap algebra: its ~30 temporaries stay in the L2 cache


def _swap_gains_small(X: FloatArray, B: FloatArray, S: IntArray, C: IntArray, crit: str) -> FloatArray:
    """:func:`_swap_gains` for r ≤ 2, on the entries of the r×r matrices as (rows of S, len(C)) arrays.

    Each candidate's rows are whitened first: with A_c R_c A_cᵀ = I and A_c H_cc A_cᵀ = D_c diagonal
    (:func:`_whitening`), Z = Q A_cᵀ = X_j B (A_c X_c)ᵀ and K = X_j B² (A_c X_c)ᵀ are one matrix product, and
    Y = Z A_c gives Σ = P − Z Zᵀ, Y H_cj = Z Kᵀ, Y H_cc Yᵀ = Z D_c Zᵀ and tr(R⁻¹ H_cc) = tr D_c: about 55
    element-wise operations per pair for r = 2 instead of ~100 on (…, r, r) stacks (whose tiny trailing axes make
    every numpy operation slower). Blocks of chosen configurations keep the temporaries in cache. The same gains
    as the batched algebra up to rounding.
    """
    n, r, p = X.shape
    ns, nc = S.size, C.size
    XS, XC = X[S], X[C]
    XBS, XBC = _rows_times(XS, B), _rows_times(XC, B)
    eye_r = np.eye(r)
    XSt, XBCt = XS.transpose(0, 2, 1), XBC.transpose(0, 2, 1)  # batched matmul: faster than einsum for these
    P = XBS @ XSt - eye_r  # (ns, r, r)
    R = XBC @ XC.transpose(0, 2, 1) + eye_r  # (nc, r, r)
    a_crit = crit == "A"
    Hss = XBS @ XBS.transpose(0, 2, 1) if a_crit else P
    A, d = _whitening(R, XBC @ XBCt if a_crit else None)
    parts = [A @ XC] + ([A @ XBC] if a_crit else [])
    right = np.concatenate([w.transpose(1, 0, 2).reshape(r * nc, p) for w in parts]).T  # (p, parts·r·nc)
    dd = [d[:, i][None, :] for i in range(r)]
    if a_crit:
        base = dd[0] if r == 1 else dd[0] + dd[1]  # tr(R⁻¹ H_cc)
    else:
        base = np.log(R[:, 0, 0] if r == 1 else R[:, 0, 0] * R[:, 1, 1] - R[:, 0, 1] * R[:, 1, 0])[None, :]
    out = np.empty((ns, nc))
    step = max(1, _PAIR_BLOCK // max(nc, 1))
    for lo in range(0, ns, step):  # blocks of chosen configurations, not single ones
        hi = min(ns, lo + step)
        m = hi - lo
        prod = _gemm(XBS[lo:hi].transpose(1, 0, 2).reshape(r * m, p), right).reshape(r, m, len(parts), r, nc)
        z = [[prod[a, :, 0, b] for b in range(r)] for a in range(r)]
        k = [[prod[a, :, 1, b] for b in range(r)] for a in range(r)] if a_crit else z
        pe = [[P[lo:hi, a, b][:, None] for b in range(r)] for a in range(r)]
        hs = [[Hss[lo:hi, a, b][:, None] for b in range(r)] for a in range(r)]
        with np.errstate(all="ignore"):
            out[lo:hi] = _pair_gains(z, k, pe, hs, dd, base, a_crit)
    return out


def _pair_gains(z: list[list[FloatArray]], k: list[list[FloatArray]], pe: list[list[FloatArray]],
                hs: list[list[FloatArray]], d: list[FloatArray], base: FloatArray, a_crit: bool) -> FloatArray:
    """The element-wise part of :func:`_swap_gains_small` (entries [a][b] of Z, K: (m, nc); of P, H_jj: (m, 1);
    D_c: (1, nc) each; ``base`` (1, nc): tr D_c (A) or log det R_c (D))."""
    if len(z) == 1:
        z0 = z[0][0]
        zz = z0 * z0
        sig = pe[0][0] - zz  # Σ (1×1)
        if not a_crit:
            return np.where(sig < 0, base + np.log(-sig), -np.inf)
        t = hs[0][0] - 2.0 * (z0 * k[0][0]) + d[0] * zz
        return np.asarray(base + t / sig)
    # r = 2, in place (a fresh array per operation costs as much as the operation): Σ = P − Z Zᵀ
    z00, z01, z10, z11 = z[0][0], z[0][1], z[1][0], z[1][1]
    sq00, sq01, sq10, sq11 = z00 * z00, z01 * z01, z10 * z10, z11 * z11
    m0, m1 = z00 * z10, z01 * z11
    s00 = np.subtract(pe[0][0], np.add(sq00, sq01))
    s11 = np.subtract(pe[1][1], np.add(sq10, sq11))
    s01 = np.subtract(pe[0][1], np.add(m0, m1))
    det = s00 * s11
    tmp = s01 * s01
    det -= tmp
    if not a_crit:
        return np.where(det > 0, base + np.log(det), -np.inf)
    k00, k01, k10, k11 = k[0][0], k[0][1], k[1][0], k[1][1]

    def acc(out: FloatArray, *terms: tuple[FloatArray, FloatArray]) -> FloatArray:  # out += Σ a·b
        for u, v in terms:
            np.multiply(u, v, out=tmp)
            out += tmp
        return out

    # T = H_jj − W − Wᵀ + Z D Zᵀ with W = Z Kᵀ (= Y H_cj)
    t00 = acc(np.multiply(z00, k00), (z01, k01))
    t00 *= -2.0
    t00 = acc(np.add(t00, hs[0][0], out=t00), (d[0], sq00), (d[1], sq01))
    t11 = acc(np.multiply(z10, k10), (z11, k11))
    t11 *= -2.0
    t11 = acc(np.add(t11, hs[1][1], out=t11), (d[0], sq10), (d[1], sq11))
    t01 = acc(np.multiply(z00, k10), (z01, k11), (z10, k00), (z11, k01))
    t01 = acc(np.subtract(hs[0][1], t01, out=t01), (d[0], m0), (d[1], m1))
    # + tr(Σ⁻¹ T) = (s11 t00 + s00 t11 − 2 s01 t01) / det Σ
    t00 *= s11
    t00 = acc(t00, (s00, t11))
    t01 *= s01
    t01 *= 2.0
    t00 -= t01
    t00 /= det
    t00 += base
    return t00
