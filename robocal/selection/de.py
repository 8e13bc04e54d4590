"""Differential evolution over random keys (the paper's method): :func:`select_de`.

DE (SciPy) searches a key vector x ∈ [0, 1]^N; the chosen configurations are the k largest keys (per group: the
k_g largest keys among the group's members), so every individual decodes to k distinct indices
(:class:`_KeyObjective`). A generation is scored in one vectorized call, or in worker processes one vectorized
chunk each (:class:`_ChunkedPoolMap`).
"""

from __future__ import annotations

import inspect
import multiprocessing
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .algebra import _gemm
from .core import _check_count, _independent, _prepare, _Prepared, _result, _scores_from_info
from .result import FloatArray, SelectionResult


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
    _check_count(maxiter, "maxiter", 1)
    _check_count(popsize, "popsize", 1)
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
