"""M7: particle filter — the free parameters as the (static) state, the samples as measurements.

Particles start from a cloud u ~ N(0, (``init_spread``·σ/scale)²) around x0, σ being the problem's prior σ for
DH parameters and ``setup_len_mm`` / ``setup_ang_deg`` for the set-up parameters; the prior rows of the problem are
not used as measurements (the likelihood is the data rows only). Each epoch (one iteration) visits all samples in
mini-batches of ``batch_size`` (a fresh seeded random order per epoch); per mini-batch:

1. reweight: log w_i += β·ℓ_i with ℓ_i = −½·Σ r² over the batch's weighted cable and plane rows (Gaussian
   likelihood, unit noise since rows are divided by σ_L, σ_D), all particles evaluated in one vectorised call;
   β ≤ 1 is the largest value keeping the effective sample size ≥ ``ess_target``·N (adaptive likelihood tempering,
   so one batch of very precise measurements cannot collapse the cloud onto a single particle);
2. systematic resampling;
3. roughening with a Liu–West kernel: u ← a·u + (1 − a)·ū + N(0, (h² + γ − 1)·C), a = √(1 − h²), ū and C the
   weighted mean and covariance before resampling, then clipped to the box. γ = ``inflation`` > 1 is multiplicative
   covariance inflation (as in ensemble Kalman filters): it offsets the shrinkage of each tempered reweighting, so the
   cloud keeps exploring while it moves (γ = 1 is the plain Liu–West kernel, which collapses the cloud within an
   epoch, long before it reaches the optimum; γ ≳ 1.5 lets it blow up).

The estimate is the weighted particle mean after the epoch's last reweighting; its problem cost (prior rows
included) is what the history records.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from ._shared import Patience, batches, check_int, check_positive, parameter_sigma, result
from .base import (
    STATUS_CONVERGED_COST,
    STATUS_MAX_ITER,
    STATUS_STOPPED,
    Callback,
    IterationRecord,
    SolverResult,
    StopWatch,
)
from .common import ScaledView

FloatArray = NDArray[np.float64]


def _ess(logw: FloatArray) -> float:
    w = np.exp(logw - logw.max())
    return float(w.sum() ** 2 / np.sum(w**2))


def _temper(logw: FloatArray, ll: FloatArray, target: float) -> float:
    """Largest β in (0, 1] with ESS(logw + β·ll) ≥ target (bisection in log β)."""
    if _ess(logw + ll) >= target:
        return 1.0
    lo, hi = -40.0, 0.0  # log β
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _ess(logw + np.exp(mid) * ll) >= target:
            lo = mid
        else:
            hi = mid
    return float(np.exp(lo))


def _sqrt_psd(A: FloatArray) -> FloatArray:
    """L with L Lᵀ = A for a symmetric positive semi-definite A (Cholesky, eigen fallback on round-off)."""
    try:
        return np.asarray(np.linalg.cholesky(A), dtype=float)
    except np.linalg.LinAlgError:
        ev, vec = np.linalg.eigh(0.5 * (A + A.T))
        return np.asarray(vec * np.sqrt(np.maximum(ev, 0.0)), dtype=float)


def _systematic(w: FloatArray, rng: np.random.Generator) -> NDArray[np.int64]:
    n = w.size
    c = np.cumsum(w)
    c[-1] = 1.0
    return np.searchsorted(c, (rng.random() + np.arange(n)) / n).astype(np.int64)


def solve_pf(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    seed: int = 0,
    max_iter: int = 15,
    n_particles: int = 256,
    batch_size: int = 32,
    ess_target: float = 0.5,
    roughening: float = 0.5,
    inflation: float = 1.3,
    init_spread: float = 0.3,
    setup_len_mm: float = 2.0,
    setup_ang_deg: float = 0.2,
    ftol: float = 1e-4,
    patience: int = 3,
    **ignored: Any,
) -> SolverResult:
    """Particle filter (M7), seeded.

    Hyper-parameters: ``n_particles`` (256); ``batch_size`` (32 samples per reweighting); ``ess_target`` (0.5 of
    N) for the adaptive tempering; ``roughening`` h (0.5) of the Liu–West kernel and covariance ``inflation`` γ
    (1.3) per reweighting; initial cloud ``init_spread`` (0.3) × (prior σ for DH, ``setup_len_mm`` 2 mm /
    ``setup_ang_deg`` 0.2° for set-up). Stop: ``max_iter`` (15) epochs (status 0), or the estimate's
    cost did not improve on the best so far by more than ``ftol`` (1e-4, relative) for ``patience`` (3) epochs
    (status 1). ``loss``/``f_scale`` are accepted and unused (Gaussian likelihood).
    """
    check_int("max_iter", max_iter, 1)
    check_int("n_particles", n_particles, 2)
    check_int("batch_size", batch_size, 1)
    check_int("patience", patience, 1)
    check_positive(setup_len_mm=setup_len_mm, setup_ang_deg=setup_ang_deg, ftol=ftol, init_spread=init_spread)
    if not (np.isfinite(inflation) and inflation >= 1.0):
        raise ValueError(f"inflation must be a number of at least 1, got {inflation!r}")
    for name, v in (("ess_target", ess_target), ("roughening", roughening)):
        if not 0.0 < v < 1.0:
            raise ValueError(f"{name} must be between 0 and 1 (exclusive), got {v!r}")
    watch = StopWatch()
    rng = np.random.default_rng(seed)
    view = ScaledView(problem, problem.x0 if x0 is None else x0)
    sig = parameter_sigma(problem, view.idx, setup_len_mm, setup_ang_deg) / view.scale
    U = view.clip(rng.standard_normal((n_particles, view.n)) * (init_spread * sig))
    logw = np.zeros(n_particles)
    u = view.clip(np.zeros(view.n))
    cost = view.cost(u)
    history: list[IterationRecord] = [view.record(0, u, cost, 0.0, watch())]
    if callback is not None and callback(history[0]):
        return result(view, u, STATUS_STOPPED, "stopped by callback", cost, history, watch(), "pf")
    status, message = STATUS_MAX_ITER, f"reached max_iter={max_iter}"
    stop = Patience(ftol, patience)
    best_f = cost
    a = np.sqrt(1.0 - roughening**2)
    target = ess_target * n_particles
    for nit in range(1, max_iter + 1):
        beta_min = 1.0
        for idx in batches(problem.n_samples, batch_size, rng.permutation(problem.n_samples)):
            sub = problem.sample_subset(idx)
            view.nfev += n_particles
            r = sub.residual_batch(view.full_batch(U))[:, : sub.data_rows]
            ll = -0.5 * np.sum(r**2, axis=1)
            beta = _temper(logw, ll, target)
            beta_min = min(beta_min, beta)
            logw = logw + beta * ll
            w = np.exp(logw - logw.max())
            w /= w.sum()
            mean = w @ U
            dev = U - mean
            C = (w[:, None] * dev).T @ dev
            est = mean
            U = U[_systematic(w, rng)]
            kernel = _sqrt_psd((roughening**2 + inflation - 1.0) * C + 1e-12 * np.diag(sig**2))
            jitter = rng.standard_normal(U.shape) @ kernel.T
            U = view.clip(a * U + (1.0 - a) * mean + jitter)
            logw = np.zeros(n_particles)
        u_new = view.clip(est)
        cost_new = view.cost(u_new)
        rec = view.record(nit, u_new, cost_new, float(np.linalg.norm(u_new - u)), watch(), beta_min=beta_min,
                          spread=float(np.sqrt(np.trace(C))))
        u, cost = u_new, cost_new
        history.append(rec)
        if callback is not None and callback(rec):
            status, message = STATUS_STOPPED, "stopped by callback"
            break
        improved_to = min(best_f, cost)
        if stop.update(best_f, improved_to):
            status, message = STATUS_CONVERGED_COST, f"estimate did not improve by more than ftol for {patience} epochs"
            break
        best_f = improved_to
    return result(view, u, status, message, cost, history, watch(), "pf")
