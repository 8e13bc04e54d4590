"""Greedy build + Fedorov exchange: :func:`select_exchange`.

A greedy build followed by Fedorov exchange (best swap of a chosen and an unchosen configuration, repeated until
no swap improves), scored by rank-r (build, :func:`robocal.selection.algebra._add_gains`) and rank-2r (swap,
:mod:`robocal.selection.swaps`) Woodbury updates of M⁻¹: all k·(N−k) swaps are scored at once from r×r blocks,
never by refactorising M; each accepted swap is verified by a Cholesky factorisation of the new M. The build's
(M + εI)⁻¹ follows the additions by the rank-r update while M is singular and is inverted afresh once M is well
determined (``_RegularisedInverse``). Exact criteria: O6 with V = 2 (A-optimality, O6 = sqrt(p / trace M⁻¹))
and O1 (D-optimality, O1 = det(M)^(1/2p) / √k). Any other index (O2–O5, O6 with V ≠ 2) first runs the
A-optimal exchange as a surrogate, then refines by exchange with exact evaluation of every swap (eigenvalues of
M − A_out + A_in), which is slower (≈ k·(N−k) p×p eigenproblems per sweep).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .algebra import _add_gains, _inv_spd, _regularisation, _RegularisedInverse, _rows_times
from .core import _check_count, _Group, _group_of, _independent, _prepare, _Prepared, _result, _scores_from_info
from .result import FloatArray, IntArray, SelectionResult
from .swaps import _swap_gains


def _criterion_value(B: FloatArray, M: FloatArray, crit: str) -> float:
    """Value minimised by the exchange: trace(M⁻¹) (A) or −log det M (D)."""
    if crit == "A":
        return float(np.trace(B))
    sign, logdet = np.linalg.slogdet(M)
    return -float(logdet) if sign > 0 else math.inf


def _crit_to_index(c: float, crit: str, p: int, k: int) -> float:
    if not math.isfinite(c) or (crit == "A" and c <= 0):
        return 0.0
    if crit == "A":
        return math.sqrt(p / c)  # O6, V = 2
    return math.exp(-c / (2.0 * p)) / math.sqrt(k)  # O1


def _best(gain: FloatArray, ok: NDArray[np.bool_]) -> int:
    """Position of the largest finite ``gain`` (N,) where ``ok``; the first ``ok`` position where none is finite."""
    gain = np.where(ok & np.isfinite(gain), gain, -np.inf)
    return int(np.argmax(gain)) if np.isfinite(gain).any() else int(np.flatnonzero(ok)[0])


def _greedy(prep: _Prepared, crit: str, reg: float) -> tuple[IntArray, int]:
    """Forward greedy build of k configurations on M + reg·I, respecting the group plan.

    Adding configuration c (rows X_c, r×p) to M with B = M⁻¹ lowers trace(B) by tr((I + X_c B X_cᵀ)⁻¹ X_c B²X_cᵀ)
    and raises log det M by log det(I + X_c B X_cᵀ) (rank-r Woodbury / determinant lemma). B follows the additions
    as :class:`_RegularisedInverse` describes; X·B is one (N·r × p)·(p × p) product a step.
    """
    X = prep.J
    p = X.shape[2]
    Xt = np.ascontiguousarray(X.transpose(1, 0, 2))  # (r, N, p): the r row blocks in one product
    group_of = _group_of(prep)
    left = np.array([g.k for g in prep.plan], dtype=np.intp)
    avail = group_of >= 0
    inv = _RegularisedInverse(p, reg)
    XBt = Xt / reg  # X·B at B = I / reg
    chosen: list[int] = []
    n_eval = 0
    for _ in range(prep.k):
        gain = _add_gains(Xt, XBt, crit)
        ok = avail & (left[np.maximum(group_of, 0)] > 0)
        n_eval += int(ok.sum())
        c = _best(gain, ok)
        chosen.append(c)
        avail[c] = False
        left[group_of[c]] -= 1
        inv.add(X[c], XBt[:, c, :])
        XBt = _rows_times(Xt, inv.B)
    return np.asarray(chosen, dtype=np.intp), n_eval


def _top(v: FloatArray, m: int) -> IntArray:
    """Positions of the m largest entries of v (n,), largest first; equal values in the order of their positions
    (a full sort would cost more than the gains it ranks, and its order of ties is not defined)."""
    if v.size > m:
        cand = np.flatnonzero(v >= np.partition(v, v.size - m)[v.size - m])
    else:
        cand = np.arange(v.size)
    return np.asarray(cand[np.lexsort((cand, -v[cand]))][:m], dtype=np.intp)


SHORTLIST_MIN = 64  # candidates per group kept for the swap search (at least; 4·k_g when larger)
SHORTLIST_PER_CHOSEN = 4


def _shortlist(X: FloatArray, B: FloatArray, in_set: NDArray[np.bool_], group_of: IntArray, plan: list[_Group],
               crit: str, base: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """Per group, the unchosen candidates with the largest gain if added at M⁻¹ = B (the ones a swap can use)."""
    n = X.shape[0]
    XB = _rows_times(X, B)
    gain = _add_gains(np.ascontiguousarray(X.transpose(1, 0, 2)), np.ascontiguousarray(XB.transpose(1, 0, 2)), crit)
    keep = np.zeros(n, dtype=bool) if base is None else base.copy()
    for gi, g in enumerate(plan):
        cand = np.flatnonzero((group_of == gi) & ~in_set)
        size = min(cand.size, max(SHORTLIST_MIN, SHORTLIST_PER_CHOSEN * g.k))
        if size:
            keep[cand[np.argsort(-gain[cand], kind="stable")[:size]]] = True
    return keep & ~in_set


def _exchange_fast(prep: _Prepared, crit: str, max_iter: int,
                   start: IntArray | None = None) -> tuple[IntArray, list[float], int]:
    """Greedy + Fedorov exchange minimising trace(M⁻¹) ("A") or −log det M ("D").

    Swaps are scored within each group against a shortlist of the candidates that would add the most
    (:func:`_shortlist`, ≥ 4·k_g each); when no shortlisted swap improves, the shortlist is rebuilt from the
    whole pool at the new design and the search goes on until it finds nothing new — so a large pool (10⁴
    candidates) costs a few shortlists, not all k·N pairs per swap.
    """
    X = prep.J
    n, r, p = X.shape
    reg0 = _regularisation(X)
    chosen, n_eval = (start, 0) if start is not None else _greedy(prep, crit, reg0)
    in_set = np.zeros(n, dtype=bool)
    in_set[chosen] = True
    group_of = _group_of(prep)
    Xs = X[in_set]
    M = np.einsum("nri,nrj->ij", Xs, Xs)
    B = _inv_spd(M)
    if B is None:  # the candidates cannot determine all parameters: keep the regularisation (index stays 0)
        M = M + reg0 * np.eye(p)
        B = np.linalg.inv(M)
        exact = False
    else:
        exact = True
    cur = _criterion_value(B, M, crit)
    k = prep.k
    history = [_crit_to_index(cur, crit, p, k) if exact else 0.0]
    short = _shortlist(X, 0.5 * (B + B.T), in_set, group_of, prep.plan, crit)
    swaps = 0
    while swaps < max_iter:
        improved = False
        best: tuple[float, int, int] | None = None
        ranked: list[tuple[float, int, int]] = []
        Bs = 0.5 * (B + B.T)
        for gi in range(len(prep.plan)):  # loop over groups (planes), not configurations
            S = np.flatnonzero(in_set & (group_of == gi))
            C = np.flatnonzero(short & (group_of == gi))
            if S.size == 0 or C.size == 0:
                continue
            gain = _swap_gains(X, Bs, S, C, crit)
            n_eval += int(gain.size)
            for flat in _top(gain.reshape(-1), 8):
                j, c = divmod(int(flat), C.size)
                ranked.append((float(gain[j, c]), int(S[j]), int(C[c])))
        ranked.sort(key=lambda t: -t[0])
        tol = 1e-10 * max(abs(cur), 1.0)
        for g_val, out, inn in ranked[:8]:  # best swap that keeps M positive definite
            if not g_val > tol:
                break
            M_new = M - X[out].T @ X[out] + X[inn].T @ X[inn]
            B_new = _inv_spd(M_new)
            if B_new is None:
                continue
            new = _criterion_value(B_new, M_new, crit)
            if new < cur - tol:
                best = (g_val, out, inn)
                in_set[out], in_set[inn] = False, True
                short[inn], short[out] = False, True
                M, B, cur = M_new, B_new, new
                improved = True
                break
        if improved:
            swaps += 1
            history.append(_crit_to_index(cur, crit, p, k) if exact else 0.0)
            continue
        # nothing on the shortlist improves: rebuild it from the whole pool at this design; done if it is the same
        fresh = _shortlist(X, 0.5 * (B + B.T), in_set, group_of, prep.plan, crit, base=short)
        if np.array_equal(fresh, short):
            break
        short = fresh
    del best
    return np.flatnonzero(in_set).astype(np.intp), history, n_eval


def _exchange_exact(prep: _Prepared, start: IntArray, max_sweeps: int) -> tuple[IntArray, list[float], int]:
    """Exchange with exact (eigenvalue) evaluation of every swap; cyclic over the chosen configurations."""
    n, _, p = prep.J.shape
    in_set = np.zeros(n, dtype=bool)
    in_set[start] = True
    group_of = _group_of(prep)
    M = prep.A[in_set].sum(axis=0)
    cur = float(_scores_from_info(M[None], prep.index, prep.k, prep.V)[0])
    history = [cur]
    n_eval = 0
    for _ in range(max_sweeps):
        improved = False
        for out in np.flatnonzero(in_set):
            if not in_set[out]:
                continue
            C = np.flatnonzero(~in_set & (group_of == group_of[out]))
            if C.size == 0:
                continue
            Mc = M[None] - prep.A[out][None] + prep.A[C]
            vals = _scores_from_info(Mc, prep.index, prep.k, prep.V)
            n_eval += int(C.size)
            b = int(np.argmax(vals))
            if vals[b] > cur * (1.0 + 1e-12) and vals[b] > 0:
                inn = int(C[b])
                in_set[out], in_set[inn] = False, True
                M = Mc[b]
                cur = float(vals[b])
                improved = True
                history.append(cur)
        if not improved:
            break
    return np.flatnonzero(in_set).astype(np.intp), history, n_eval


def select_exchange(
    J: ArrayLike,
    k: int,
    index: str = "O6",
    *,
    seed: int | np.random.Generator | None = None,
    groups: ArrayLike | None = None,
    k_per_group: dict[Any, int] | None = None,
    V: float = 2.0,
    pooled: bool = True,
    max_iter: int = 1000,
    max_sweeps: int = 20,
    start: ArrayLike | None = None,
) -> SelectionResult:
    """Choose k of the N configurations of J (N, r, p) maximising ``index`` by greedy build + Fedorov exchange.

    ``start`` (k,): a design to exchange from instead of the greedy build (e.g. the first rounds of
    :func:`greedy_curve`); it must hold k distinct configurations that respect the group plan.

    Greedy: add, k times, the configuration that most improves the criterion on M + ε·I (ε = 1e-6 × the
    average per-configuration information). Exchange: repeatedly apply the best of all (chosen, unchosen,
    same group) swaps, scored by rank-2r Woodbury updates, until none improves (at most ``max_iter`` swaps).
    Exact for "O6" with V = 2 (trace M⁻¹) and "O1" (log det M); other indices are refined afterwards by exact
    swap evaluation (at most ``max_sweeps`` sweeps). Deterministic: ``seed`` is accepted for interface
    symmetry with :func:`select_de` and unused. ``history``: index value after the greedy build and after each
    improving swap.
    """
    del seed
    t0 = time.perf_counter()
    prep = _prepare(J, k, index, groups, k_per_group, V, pooled)
    _check_count(max_iter, "max_iter")
    _check_count(max_sweeps, "max_sweeps")

    first: IntArray | None = None
    if start is not None:
        first = np.asarray(start, dtype=np.intp).reshape(-1)
        group_of = _group_of(prep)
        inside = (first >= 0) & (first < prep.J.shape[0])
        grp = group_of[first[inside]]
        counts = np.bincount(grp[grp >= 0], minlength=len(prep.plan))
        if (first.size != prep.k or not inside.all() or np.unique(first).size != first.size or np.any(grp < 0)
                or [int(c) for c in counts] != [g.k for g in prep.plan]):
            raise ValueError(f"start must hold {prep.k} distinct configurations that respect the group plan")

    def run(sub: _Prepared) -> SelectionResult:
        t_run = t0 if sub is prep else time.perf_counter()
        exact_a = sub.index == "O6" and sub.V == 2.0
        crit = "D" if sub.index == "O1" else "A"
        chosen, history, n_eval = _exchange_fast(sub, crit, int(max_iter), first if sub is prep else None)
        if not (exact_a or sub.index == "O1"):
            chosen, history, n2 = _exchange_exact(sub, chosen, int(max_sweeps))
            n_eval += n2
        return _result(sub, chosen, "exchange", history, n_eval, t_run)

    if not pooled and groups is not None:
        return _independent(prep, "exchange", t0, run)
    return run(prep)
