"""The index against the number of configurations k (paper Fig. 2a).

:func:`index_curve` runs an optimiser (or draws a random subset) for every k; :func:`greedy_curve` reads the
curve off one round-robin greedy build, a fast lower bound of the exchange optimum.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..observability import check_index_name
from .algebra import _add_gains, _regularisation, _RegularisedInverse, _rows_times
from .core import _check_J, _check_k, _plan, subset_index
from .de import select_de
from .exchange import _best, select_exchange
from .result import FloatArray, IntArray


def index_curve(
    J: ArrayLike,
    ks: Sequence[int],
    index: str = "O6",
    method: str = "exchange",
    *,
    seed: int | None = None,
    groups: ArrayLike | None = None,
    V: float = 2.0,
    **options: Any,
) -> tuple[IntArray, FloatArray]:
    """Index of the best k-subset vs k (paper Fig. 2a): returns ``(ks (K,), values (K,))``.

    ``method``: "exchange", "de" (``options`` go to :func:`select_de`) or "random" (one seeded random
    subset per k, a baseline). With ``groups``, k is split evenly over the groups. A k with k·r < p
    gives 0 (the parameters are not determined).
    """
    a = _check_J(J)
    n, r, p = a.shape
    check_index_name(index)
    if method not in ("exchange", "de", "random"):
        raise ValueError(f"unknown selection method {method!r}; expected one of exchange, de, random")
    ks_arr = np.asarray(list(ks), dtype=np.intp)
    rng = np.random.default_rng(seed)
    values = np.zeros(ks_arr.size)
    for i, k in enumerate(ks_arr.tolist()):
        _check_k(k, n)
        if k * r < p:
            continue
        if method == "exchange":
            values[i] = select_exchange(a, k, index, groups=groups, V=V, **options).value
        elif method == "de":
            values[i] = select_de(a, k, index, seed=int(rng.integers(2**63 - 1)), groups=groups, V=V, **options).value
        else:
            plan = _plan(n, k, groups, None)
            idx = np.concatenate([rng.choice(g.members, size=g.k, replace=False) for g in plan])
            values[i] = subset_index(a, idx, index, V)
    return ks_arr, values


def greedy_curve(J: ArrayLike, ks_per_group: Sequence[int], index: str = "O6", *,
                 groups: ArrayLike | None = None, chosen_out: list[int] | None = None) -> tuple[IntArray, FloatArray]:
    """Index vs k per group along one round-robin greedy build (a fast lower bound of :func:`index_curve`'s
    exchange optimum, paper Fig. 2a): each round adds to every group the configuration that lowers trace(M⁻¹)
    most; the index is evaluated exactly (SVD) on the design after round k. Returns ``(ks (K,), values (K,))``;
    ``chosen_out`` receives the configurations in the order they were added (groups in sorted order per round)."""
    a = _check_J(J)
    n, r, p = a.shape
    check_index_name(index)
    g = np.zeros(n, dtype=np.intp) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    n_g = int(g.max()) + 1
    ks = np.asarray(sorted({int(v) for v in ks_per_group}), dtype=np.intp)
    if ks.size == 0:
        return ks, np.zeros(0)
    sizes = np.bincount(g, minlength=n_g)
    kmax = int(min(ks.max(), sizes.min()))
    # B = (M + εI)⁻¹ (see _RegularisedInverse); each step forms X·B for the rows of the group whose turn it is only
    # (one (n_g·r × p)·(p × p) product), not for every row
    Xg = [np.ascontiguousarray(a[g == grp].transpose(1, 0, 2)) for grp in range(n_g)]  # (r, n_g, p) each
    members = [np.flatnonzero(g == grp) for grp in range(n_g)]
    inv = _RegularisedInverse(p, _regularisation(a))
    avail = [np.ones(m.size, dtype=bool) for m in members]
    chosen = chosen_out if chosen_out is not None else []
    values = np.zeros(ks.size)
    for kp in range(1, kmax + 1):
        for grp in range(n_g):  # one configuration per group and round
            X_g = Xg[grp]
            XB_g = _rows_times(X_g, inv.B)
            j = _best(_add_gains(X_g, XB_g, "A"), avail[grp])
            chosen.append(int(members[grp][j]))
            avail[grp][j] = False
            inv.add(X_g[:, j, :], XB_g[:, j, :])
        hit = np.flatnonzero(ks == kp)
        if hit.size and kp * n_g * r >= p:
            values[hit] = subset_index(a, np.asarray(chosen), index)
    return ks, values
