"""Measurement configuration selection (MCS, paper Sec. III.A): pick k of N candidate configurations.

(Over 500 lines on purpose: the two optimisers share the validation, the group plan, the scoring and the rank-r
update algebra below; apart they would each need all of it.)

Input is a per-configuration Jacobian stack ``J`` (N, r, p): N candidate configurations, r residual rows per
configuration (e.g. 2: cable length and plane constraint), p identifiable parameters, already column-scaled by
the caller (:func:`robocal.observability.scale_columns`). A subset S is scored by an observability index
(:mod:`robocal.observability`, "O1".."O6") of the stacked rows ``J[S].reshape(-1, p)`` with N = k
configurations; equivalently from the information matrix M(S) = Σ_{i∈S} J_iᵀJ_i, whose eigenvalues are σ_i².

Two optimisers:

* :func:`select_de` — the paper's method: differential evolution (SciPy) over a *random-key* encoding. A
  candidate is a key vector x ∈ [0, 1]^N and the chosen configurations are the k largest keys (per group: the
  k_g largest keys among the group's members), so every individual decodes to k distinct indices.
* :func:`select_exchange` — a greedy build followed by Fedorov exchange (best swap of a chosen and an unchosen
  configuration, repeated until no swap improves), scored by rank-r (build) and rank-2r (swap) Woodbury updates
  of M⁻¹: all k·(N−k) swaps are scored at once from r×r blocks (Schur complement of the 2r×2r capacitance
  matrix; for r ≤ 2 on its entries), never by refactorising M; each accepted swap is verified by a Cholesky
  factorisation of the new M. The build's (M + εI)⁻¹ follows the additions by the rank-r update while M is
  singular and is inverted afresh once M is well determined (``_RegularisedInverse``). Exact criteria: O6 with V = 2
  (A-optimality, O6 = sqrt(p / trace M⁻¹)) and O1 (D-optimality, O1 = det(M)^(1/2p) / √k). Any other index
  (O2–O5, O6 with V ≠ 2) first runs the A-optimal exchange as a surrogate, then refines by exchange with exact
  evaluation of every swap (eigenvalues of M − A_out + A_in), which is slower (≈ k·(N−k) p×p eigenproblems
  per sweep).

Groups ("per plane" selection): ``groups`` (N,) labels and ``k_per_group`` {label: k_g} choose k_g
configurations within each group (labels missing from ``k_per_group`` get 0; the k_g must sum to k). Without
``k_per_group``, k is split as evenly as the group sizes allow (earlier labels — in order of first appearance —
get the remainder). With ``pooled=True`` (default) the groups are optimised jointly: the index is that of the
pooled rows of all groups (exchange swaps stay within a group). With ``pooled=False`` each group is selected
independently on its own rows (each needs k_g·r ≥ p); the result's ``value`` is then the pooled index of the
union and ``per_group`` holds the per-group results (``history`` is empty).

The reported ``value`` is always the exact index (SVD of the stacked rows). Internal scores use M: its
eigenvalues (σ_i below ≈ 1e-7·σ_max, i.e. λ below 10·p·eps·λ_max, count as 0) or, for O6 with V = 2,
trace(M⁻¹). Mid-size matrix products are split into blocks below OpenBLAS's multithreading threshold (see
``_gemm``) unless BLAS runs one thread anyway: on the 2-core target machine, waking BLAS threads cost more than
the products.
"""

from __future__ import annotations

import functools
import inspect
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .observability import check_index_name, from_singular_values
from .observability import index as _index
from .observability import predicted_std as _predicted_std

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = [
    "SelectionResult",
    "index_curve",
    "predicted_parameter_std",
    "select_de",
    "select_exchange",
    "subset_index",
]


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of a configuration selection.

    ``indices`` (k,) sorted configuration indices into J's first axis; ``value`` the exact index of their
    stacked rows; ``index`` its name; ``method`` "de" or "exchange"; ``history`` the best value per DE
    generation, or per exchange iteration (entry 0 = after the greedy build); ``n_evaluations`` the number of
    subsets (or swaps) scored; ``time_s`` wall time. ``per_group`` (only with ``pooled=False``): label → the
    group's own result.
    """

    indices: IntArray
    value: float
    index: str
    method: str
    history: tuple[float, ...]
    n_evaluations: int
    time_s: float
    per_group: dict[Any, SelectionResult] = field(default_factory=dict)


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


def _check_k(k: int, n: int) -> int:
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k}")
    if k > n:
        raise ValueError(f"k={k} exceeds the number of candidate configurations N={n}")
    return int(k)


def _check_rows(k: int, r: int, p: int, what: str = "") -> None:
    if k * r < p:
        raise ValueError(f"{what}k={k} configurations give {k * r} rows, fewer than the {p} parameters")


def _check_v(V: float) -> float:
    if not (math.isfinite(V) and V > 0):
        raise ValueError(f"V must be a positive finite number, got {V}")
    return float(V)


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
            if int(kg) != kg or kg < 0:
                raise ValueError(f"k_per_group[{lab!r}] must be a non-negative integer, got {kg}")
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
    v = _check_v(V)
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


def subset_index(J: ArrayLike, indices: ArrayLike, index: str = "O6", V: float = 2.0) -> float:
    """Exact index ``index`` of the stacked rows of configurations ``indices`` of J (N, r, p)."""
    a = _check_J(J)
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
    if idx.size == 0:
        raise ValueError("indices must not be empty")
    return _index(a[idx].reshape(-1, a.shape[2]), index, int(idx.size), V)


def predicted_parameter_std(J: ArrayLike, indices: ArrayLike, sigma: float = 1.0) -> FloatArray:
    """Predicted parameter standard deviations (p,) from the rows of configurations ``indices`` of J (N, r, p).

    sqrt(diag((JₛᵀJₛ)⁻¹))·sigma in J's (scaled) parameter units; inf for parameters they do not determine.
    """
    a = _check_J(J)
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
    return _predicted_std(a[idx].reshape(-1, a.shape[2]), sigma)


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
    value = _index(prep.J[idx].reshape(-1, prep.J.shape[2]), prep.index, int(idx.size), prep.V)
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


# ------------------------------------------------------------------------------------------------------ DE


class _KeyObjective:
    """−index of the configurations decoded from random keys; picklable for worker processes.

    Called with x (N,) → float, or x (N, S) → (S,) (SciPy's vectorized convention).
    """

    def __init__(self, prep: _Prepared) -> None:
        n, _, p = prep.J.shape
        self.n = n
        self.p = p
        self.A_flat = prep.A.reshape(n, p * p)
        self.plan = [(g.members, g.k) for g in prep.plan]
        self.k = prep.k
        self.index = prep.index
        self.V = prep.V
        self.n_calls = 0  # subsets scored in this process

    def decode(self, keys: FloatArray) -> FloatArray:
        """0/1 selection matrix W (S, N) for keys (S, N): the k_g largest keys of each group."""
        s = keys.shape[0]
        W = np.zeros((s, self.n))
        rows = np.arange(s)[:, None]
        for members, kg in self.plan:
            sub = keys[:, members]
            if kg < members.size:
                top = np.argpartition(-sub, kg - 1, axis=1)[:, :kg]
            else:
                top = np.broadcast_to(np.arange(members.size), (s, members.size))
            W[rows, members[top]] = 1.0
        return W

    def __call__(self, x: FloatArray) -> FloatArray | float:
        xa = np.asarray(x, dtype=float)
        keys = xa[None, :] if xa.ndim == 1 else xa.T
        W = self.decode(keys)
        M = _gemm(W, self.A_flat).reshape(-1, self.p, self.p)
        vals = _scores_from_info(M, self.index, self.k, self.V)
        self.n_calls += int(vals.size)
        if xa.ndim == 1:
            return float(-vals[0])
        return np.asarray(-vals, dtype=float)


_WORKER_OBJECTIVE: _KeyObjective | None = None


def _init_worker(obj: _KeyObjective) -> None:
    global _WORKER_OBJECTIVE
    _WORKER_OBJECTIVE = obj


def _eval_chunk(x: FloatArray) -> FloatArray | float:
    if _WORKER_OBJECTIVE is None:  # pragma: no cover - only if the pool was not initialised
        raise RuntimeError("worker objective not initialised")
    return _WORKER_OBJECTIVE(x)


class _ChunkedPoolMap:
    """Map-like for SciPy DE: one vectorized chunk of the population per worker process.

    The objective is sent once to each worker (pool initializer), not with every generation; ``func`` passed
    by SciPy wraps that same objective and is not pickled again.
    """

    def __init__(self, workers: int, obj: _KeyObjective) -> None:
        self.workers = workers
        self.pool = multiprocessing.get_context().Pool(workers, initializer=_init_worker, initargs=(obj,))
        self.n_calls = 0

    def __call__(self, func: Callable[[FloatArray], Any], iterable: Iterable[Any]) -> list[float]:
        X = np.asarray(list(iterable), dtype=float)  # (S, N)
        self.n_calls += X.shape[0]
        chunks = [c.T for c in np.array_split(X, self.workers) if c.shape[0] > 0]
        parts = self.pool.map(_eval_chunk, chunks)
        return [float(v) for part in parts for v in np.atleast_1d(part)]

    def close(self) -> None:
        self.pool.close()
        self.pool.join()


def select_de(
    J: ArrayLike,
    k: int,
    index: str = "O6",
    *,
    seed: int | np.random.Generator | None = None,
    maxiter: int = 150,
    popsize: int = 1,
    workers: int = 1,
    groups: ArrayLike | None = None,
    k_per_group: dict[Any, int] | None = None,
    V: float = 2.0,
    pooled: bool = True,
    mutation: float | tuple[float, float] = (0.5, 1.0),
    recombination: float = 0.9,
    tol: float = 0.0,
) -> SelectionResult:
    """Choose k of the N configurations of J (N, r, p) maximising ``index`` by differential evolution.

    Random-key encoding (see module docstring): DE searches x ∈ [0, 1]^N, the k largest keys (per group the
    k_g largest) are the chosen configurations. ``popsize`` is SciPy's multiplier (population = popsize·N),
    ``maxiter`` the number of generations, ``tol`` SciPy's relative convergence tolerance on the population's
    spread (0 = run all generations); no polishing. ``workers=1`` evaluates each generation in one vectorized
    call (``vectorized=True``, ``updating='deferred'``); ``workers > 1`` (or −1 for all cores) evaluates it
    in that many processes, one vectorized chunk each (``updating='deferred'``). ``seed`` makes the run
    reproducible (for any ``workers``). ``history`` = best index value after each generation.
    """
    t0 = time.perf_counter()
    prep = _prepare(J, k, index, groups, k_per_group, V, pooled)
    if not pooled and groups is not None:
        rng = np.random.default_rng(seed)
        seeds = rng.integers(0, 2**63 - 1, size=len(prep.plan))
        it = iter(seeds)

        def run(sub: _Prepared) -> SelectionResult:
            return _de(sub, int(next(it)), maxiter, popsize, workers, mutation, recombination, tol, time.perf_counter())

        return _independent(prep, "de", t0, run)
    return _de(prep, seed, maxiter, popsize, workers, mutation, recombination, tol, t0)


def _de(
    prep: _Prepared,
    seed: int | np.random.Generator | None,
    maxiter: int,
    popsize: int,
    workers: int,
    mutation: float | tuple[float, float],
    recombination: float,
    tol: float,
    t0: float,
) -> SelectionResult:
    if int(maxiter) != maxiter or maxiter < 1:
        raise ValueError(f"maxiter must be a positive integer, got {maxiter}")
    if int(popsize) != popsize or popsize < 1:
        raise ValueError(f"popsize must be a positive integer, got {popsize}")
    if int(workers) != workers or workers == 0 or workers < -1:
        raise ValueError(f"workers must be a positive integer or -1, got {workers}")
    n = prep.J.shape[0]
    obj = _KeyObjective(prep)
    history: list[float] = []

    def callback(intermediate_result: Any) -> None:
        history.append(-float(intermediate_result.fun))

    n_workers = (multiprocessing.cpu_count() if workers == -1 else int(workers)) if workers != 1 else 1
    from scipy.optimize import differential_evolution  # imported when DE runs: keeps scipy.optimize off start-up

    has_rng = "rng" in inspect.signature(differential_evolution).parameters
    rng_kw: dict[str, Any] = {"rng" if has_rng else "seed": np.random.default_rng(seed)}
    common: dict[str, Any] = {
        "bounds": [(0.0, 1.0)] * n,
        "maxiter": int(maxiter),
        "popsize": int(popsize),
        "tol": float(tol),
        "mutation": mutation,
        "recombination": float(recombination),
        "polish": False,
        "callback": callback,
        "updating": "deferred",
        "init": "latinhypercube",
        **rng_kw,
    }
    mapper: _ChunkedPoolMap | None = None
    try:
        if n_workers == 1:
            res = differential_evolution(obj, vectorized=True, workers=1, **common)
            n_eval = obj.n_calls
        else:
            mapper = _ChunkedPoolMap(n_workers, obj)
            res = differential_evolution(obj, workers=mapper, **common)
            n_eval = mapper.n_calls
    finally:
        if mapper is not None:
            mapper.close()
    keys = np.asarray(res.x, dtype=float)[None, :]
    chosen = np.flatnonzero(obj.decode(keys)[0]).astype(np.intp)
    return _result(prep, chosen, "de", history, n_eval, t0)


# ------------------------------------------------------------------------------------------------ exchange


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


def _greedy(prep: _Prepared, crit: str, reg: float) -> tuple[IntArray, int]:
    """Forward greedy build of k configurations on M + reg·I, respecting the group plan.

    Adding configuration c (rows X_c, r×p) to M with B = M⁻¹ lowers trace(B) by tr((I + X_c B X_cᵀ)⁻¹ X_c B²X_cᵀ)
    and raises log det M by log det(I + X_c B X_cᵀ) (rank-r Woodbury / determinant lemma). B follows the additions
    as :class:`_RegularisedInverse` describes; X·B is one (N·r × p)·(p × p) product a step.
    """
    X = prep.J
    n, r, p = X.shape
    Xt = np.ascontiguousarray(X.transpose(1, 0, 2))  # (r, N, p)
    X2 = Xt.reshape(r * n, p)  # the same memory: the r row blocks in one product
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
        gain = np.where(ok & np.isfinite(gain), gain, -np.inf)
        c = int(np.argmax(gain)) if np.isfinite(gain).any() else int(np.flatnonzero(ok)[0])
        chosen.append(c)
        avail[c] = False
        left[group_of[c]] -= 1
        inv.add(X[c], XBt[:, c, :])
        XBt = _gemm(X2, inv.B).reshape(r, n, p)
    return np.asarray(chosen, dtype=np.intp), n_eval


def _group_of(prep: _Prepared) -> IntArray:
    """Group number (N,) of each configuration in the plan, −1 for configurations that cannot be chosen."""
    group_of = np.full(prep.J.shape[0], -1, dtype=np.intp)
    for gi, g in enumerate(prep.plan):
        group_of[g.members] = gi
    return group_of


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
    XBS = _gemm(XS.reshape(ns * r, p), B).reshape(ns, r, p)
    XBC = _gemm(XC.reshape(nc * r, p), B).reshape(nc, r, p)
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
    XBS = _gemm(XS.reshape(ns * r, p), B).reshape(ns, r, p)
    XBC = _gemm(XC.reshape(nc * r, p), B).reshape(nc, r, p)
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
    XB = _gemm(X.reshape(-1, X.shape[2]), B).reshape(X.shape)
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
    scale = float(np.einsum("nrp,nrp->", X, X)) / (n * p)
    reg0 = 1e-6 * scale if scale > 0 else 1.0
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
    if int(max_iter) != max_iter or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative integer, got {max_iter}")
    if int(max_sweeps) != max_sweeps or max_sweeps < 0:
        raise ValueError(f"max_sweeps must be a non-negative integer, got {max_sweeps}")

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


# --------------------------------------------------------------------------------------------------- curve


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
    scale = float(np.einsum("nrp,nrp->", a, a)) / (n * p)
    inv = _RegularisedInverse(p, 1e-6 * scale if scale > 0 else 1.0)
    avail = [np.ones(m.size, dtype=bool) for m in members]
    chosen = chosen_out if chosen_out is not None else []
    values = np.zeros(ks.size)
    for kp in range(1, kmax + 1):
        for grp in range(n_g):  # one configuration per group and round
            X_g = Xg[grp]
            XB_g = _gemm(X_g.reshape(-1, p), inv.B).reshape(X_g.shape)
            gain = _add_gains(X_g, XB_g, "A")
            gain = np.where(avail[grp] & np.isfinite(gain), gain, -np.inf)
            j = int(np.argmax(gain)) if gain.max() > -np.inf else int(np.flatnonzero(avail[grp])[0])
            chosen.append(int(members[grp][j]))
            avail[grp][j] = False
            inv.add(X_g[:, j, :], XB_g[:, j, :])
        hit = np.flatnonzero(ks == kp)
        if hit.size and kp * n_g * r >= p:
            values[hit] = subset_index(a, np.asarray(chosen), index)
    return ks, values
