"""The shared core of both optimisers: validation, the group plan, the prepared problem and index evaluation.

:func:`_prepare` checks a call's arguments and returns a :class:`_Prepared` problem: the candidate rows J
(N, r, p), k, the index and its V, and the group plan (:class:`_Group`: the members and k_g of each group);
its per-configuration information matrices J_iᵀJ_i (N, p, p) are formed on first use. :func:`_scores_from_info`
scores information matrices M by an index (from the eigenvalues of M, or trace M⁻¹ for O6 with V = 2);
:func:`subset_index` and :func:`_result` give the exact index of a subset's stacked rows. :func:`_independent`
runs an optimiser per group (``pooled=False``).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..observability import check_index_name, check_v, from_singular_values
from ..observability import index as _index
from ..observability import predicted_std as _predicted_std
from .result import FloatArray, IntArray, SelectionResult

# ----------------------------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class _Group:
    label: Any
    members: IntArray  # (n_g,) indices into J
    k: int


def _check_J(J: ArrayLike) -> FloatArray:
    a = np.asarray(J, dtype=float)
    if a.ndim != 3 or min(a.shape) == 0:
        raise ValueError(f"J must have shape (N, r, p) with N, r, p >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("J must be finite")
    return a


def _check_count(value: int, name: str, least: int = 0) -> int:
    """``value`` as an int if it is a whole number ≥ ``least`` (0 or 1), else ValueError naming ``name``."""
    if int(value) != value or value < least:
        raise ValueError(f"{name} must be a {'positive' if least else 'non-negative'} integer, got {value}")
    return int(value)


def _check_k(k: int, n: int) -> int:
    _check_count(k, "k", 1)
    if k > n:
        raise ValueError(f"k={k} exceeds the number of candidate configurations N={n}")
    return int(k)


def _check_rows(k: int, r: int, p: int, what: str = "") -> None:
    if k * r < p:
        raise ValueError(f"{what}k={k} configurations give {k * r} rows, fewer than the {p} parameters")


def _even_split(k: int, sizes: list[int]) -> list[int]:
    """k split over groups as evenly as their sizes allow (remainder to the first groups)."""
    out = [0] * len(sizes)
    left = k
    open_ = [i for i, s in enumerate(sizes) if s > 0]
    while left > 0 and open_:
        share, extra = divmod(left, len(open_))
        nxt = []
        for pos, i in enumerate(open_):
            want = share + (1 if pos < extra else 0)
            take = min(want, sizes[i] - out[i])
            out[i] += take
            left -= take
            if out[i] < sizes[i]:
                nxt.append(i)
        open_ = nxt
    return out


def _plan(n: int, k: int, groups: ArrayLike | None, k_per_group: dict[Any, int] | None) -> list[_Group]:
    if groups is None:
        if k_per_group is not None:
            raise ValueError("k_per_group needs groups")
        return [_Group(None, np.arange(n, dtype=np.intp), k)]
    g = np.asarray(groups)
    if g.shape != (n,):
        raise ValueError(f"groups must have shape (N,) = ({n},), got {g.shape}")
    values = g.tolist()
    labels: list[Hashable] = list(dict.fromkeys(values))
    members = [np.flatnonzero(g == lab).astype(np.intp) for lab in labels]
    sizes = [int(m.size) for m in members]
    if k_per_group is None:
        ks = _even_split(k, sizes)
    else:
        for lab in k_per_group:
            if lab not in labels:
                raise ValueError(f"k_per_group has label {lab!r} that is not in groups")
        ks = []
        for lab, size in zip(labels, sizes, strict=True):
            kg = k_per_group.get(lab, 0)
            _check_count(kg, f"k_per_group[{lab!r}]")
            if kg > size:
                raise ValueError(f"k_per_group[{lab!r}]={kg} exceeds the {size} configurations in group {lab!r}")
            ks.append(int(kg))
        if sum(ks) != k:
            raise ValueError(f"k_per_group sums to {sum(ks)}, expected k={k}")
    return [_Group(lab, m, kg) for lab, m, kg in zip(labels, members, ks, strict=True) if kg > 0]


@dataclass(frozen=True)
class _Prepared:
    J: FloatArray  # (N, r, p)
    k: int
    index: str
    V: float
    plan: list[_Group]

    @functools.cached_property
    def A(self) -> FloatArray:
        """(N, p, p) per-configuration information J_iᵀJ_i — formed only where needed (DE, exact exchange): for
        10⁴ candidates it is the largest array of a selection."""
        return np.asarray(np.einsum("nri,nrj->nij", self.J, self.J), dtype=float)


def _prepare(
    J: ArrayLike,
    k: int,
    index: str,
    groups: ArrayLike | None,
    k_per_group: dict[Any, int] | None,
    V: float,
    pooled: bool,
) -> _Prepared:
    a = _check_J(J)
    n, r, p = a.shape
    k = _check_k(k, n)
    check_index_name(index)
    v = check_v(V)
    plan = _plan(n, k, groups, k_per_group)
    if pooled:
        _check_rows(k, r, p)
    else:
        for g in plan:
            _check_rows(g.k, r, p, f"group {g.label!r} (pooled=False): ")
    return _Prepared(a, k, index, v, plan)


# ------------------------------------------------------------------------------------------------ scoring


def _scores_from_info(M: FloatArray, name: str, n_configs: int, V: float) -> FloatArray:
    """Index values (S,) of information matrices M (S, p, p) via their eigenvalues (= σ²).

    O6 with V = 2 is sqrt(p / trace M⁻¹), from a batched inverse (half the cost of the eigenvalues); a
    numerically singular M then gives a huge trace (O6 ≈ 0) or a non-positive one (O6 = 0).
    """
    if name == "O6" and V == 2.0:
        try:
            tr = np.trace(np.linalg.inv(M), axis1=-2, axis2=-1)
        except np.linalg.LinAlgError:
            pass
        else:
            with np.errstate(divide="ignore"):
                return np.asarray(np.where(tr > 0, np.sqrt(M.shape[-1] / np.where(tr > 0, tr, 1.0)), 0.0))
    lam = np.linalg.eigvalsh(M)  # ascending
    p = lam.shape[-1]
    tol = 10.0 * p * np.finfo(float).eps * np.maximum(lam[..., -1:], 0.0)
    s = np.sqrt(np.where(lam > tol, lam, 0.0))[..., ::-1]
    return np.atleast_1d(from_singular_values(s, name, n_configs, V))


def _stacked(J: FloatArray, idx: IntArray) -> FloatArray:
    """The rows (k·r, p) of configurations ``idx`` (k,) of J (N, r, p), stacked."""
    return J[idx].reshape(-1, J.shape[2])


def subset_index(J: ArrayLike, indices: ArrayLike, index: str = "O6", V: float = 2.0) -> float:
    """Exact index ``index`` of the stacked rows of configurations ``indices`` of J (N, r, p)."""
    a = _check_J(J)
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
    if idx.size == 0:
        raise ValueError("indices must not be empty")
    return _index(_stacked(a, idx), index, int(idx.size), V)


def predicted_parameter_std(J: ArrayLike, indices: ArrayLike, sigma: float = 1.0) -> FloatArray:
    """Predicted parameter standard deviations (p,) from the rows of configurations ``indices`` of J (N, r, p).

    sqrt(diag((JₛᵀJₛ)⁻¹))·sigma in J's (scaled) parameter units; inf for parameters they do not determine.
    """
    a = _check_J(J)
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
    return _predicted_std(_stacked(a, idx), sigma)


def _result(
    prep: _Prepared,
    indices: IntArray,
    method: str,
    history: Sequence[float],
    n_evaluations: int,
    t0: float,
    per_group: dict[Any, SelectionResult] | None = None,
) -> SelectionResult:
    idx = np.sort(np.asarray(indices, dtype=np.intp))
    value = _index(_stacked(prep.J, idx), prep.index, int(idx.size), prep.V)
    return SelectionResult(
        indices=idx,
        value=value,
        index=prep.index,
        method=method,
        history=tuple(float(h) for h in history),
        n_evaluations=int(n_evaluations),
        time_s=time.perf_counter() - t0,
        per_group=per_group or {},
    )


def _sub_prepared(prep: _Prepared, g: _Group) -> _Prepared:
    """The problem restricted to one group's members (renumbered 0..n_g-1)."""
    m = g.members
    return _Prepared(
        prep.J[m], g.k, prep.index, prep.V, [_Group(g.label, np.arange(m.size, dtype=np.intp), g.k)]
    )


def _independent(
    prep: _Prepared, method: str, t0: float, run: Callable[[_Prepared], SelectionResult]
) -> SelectionResult:
    per: dict[Any, SelectionResult] = {}
    chosen = []
    n_eval = 0
    for g in prep.plan:
        res = run(_sub_prepared(prep, g))
        glob = np.sort(g.members[res.indices])
        per[g.label] = SelectionResult(
            glob, res.value, res.index, res.method, res.history, res.n_evaluations, res.time_s
        )
        chosen.append(glob)
        n_eval += res.n_evaluations
    return _result(prep, np.concatenate(chosen), method, (), n_eval, t0, per)


def _group_of(prep: _Prepared) -> IntArray:
    """Group number (N,) of each configuration in the plan, −1 for configurations that cannot be chosen."""
    group_of = np.full(prep.J.shape[0], -1, dtype=np.intp)
    for gi, g in enumerate(prep.plan):
        group_of[g.members] = gi
    return group_of
