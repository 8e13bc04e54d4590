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

Robust loss (``loss``, ``f_scale``): the likelihood becomes ℓ_i = −Σ ρ(r) with the loss's per-row cost (a heavy-tailed
measurement model, so a glitch does not dominate the weights); the recorded cost is the problem's under that loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._shared import Patience, batches, parameter_sigma
from .base import STATUS_CONVERGED_COST
from .common import ScaledView, robust_rows
from .loop import IterationLoop, Solver
from .options import SolverOptions, check_at_least, check_int, check_open_interval, check_positive

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PFOptions(SolverOptions):
    """Particle filter (M7), seeded. ``n_particles`` (256); ``batch_size`` (32 samples per reweighting);
    ``ess_target`` (0.5 of N) for the adaptive tempering; ``roughening`` h (0.5) of the Liu–West kernel and
    covariance ``inflation`` γ (1.3) per reweighting; initial cloud ``init_spread`` (0.3) × (prior σ for DH,
    ``setup_len_mm`` 2 mm / ``setup_ang_deg`` 0.2° for set-up). Stop: ``max_iter`` (15) epochs (status 0), or the
    estimate's cost did not improve on the best so far by more than ``ftol`` (1e-4, relative) for ``patience``
    (3) epochs (status 1). ``loss``/``f_scale``: robust likelihood."""

    max_iter: int = 15
    n_particles: int = 256
    batch_size: int = 32
    ess_target: float = 0.5
    roughening: float = 0.5
    inflation: float = 1.3
    init_spread: float = 0.3
    setup_len_mm: float = 2.0
    setup_ang_deg: float = 0.2
    ftol: float = 1e-4
    patience: int = 3

    def validate(self) -> None:
        super().validate()
        check_int("n_particles", self.n_particles, 2)
        check_int("batch_size", self.batch_size, 1)
        check_int("patience", self.patience, 1)
        for name in ("setup_len_mm", "setup_ang_deg", "ftol", "init_spread"):
            check_positive(name, getattr(self, name))
        check_at_least("inflation", self.inflation, 1.0)
        check_open_interval("ess_target", self.ess_target, 0.0, 1.0)
        check_open_interval("roughening", self.roughening, 0.0, 1.0)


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


def _log_likelihood(view: ScaledView, r: FloatArray) -> FloatArray:
    """ℓ (M,) of data rows r (M, m): −½Σr² (Gaussian, unit noise), −Σρ(r) under a robust loss."""
    if view.loss == "linear":
        return np.asarray(-0.5 * np.sum(r**2, axis=1), dtype=float)
    return np.asarray(-np.sum(robust_rows(r, view.loss, view.f_scale)[0], axis=1), dtype=float)


def _pf(view: ScaledView, opts: PFOptions, loop: IterationLoop) -> None:
    problem = view.problem
    rng = np.random.default_rng(opts.seed)
    n_particles, roughening = opts.n_particles, opts.roughening
    sig = parameter_sigma(problem, view.idx, opts.setup_len_mm, opts.setup_ang_deg) / view.scale
    U = view.clip(rng.standard_normal((n_particles, view.n)) * (opts.init_spread * sig))
    logw = np.zeros(n_particles)
    u = view.clip(np.zeros(view.n))
    cost = view.cost(u)
    loop.push(view.full(u), cost)
    stop = Patience(opts.ftol, opts.patience)
    best_f = cost
    a = np.sqrt(1.0 - roughening**2)
    target = opts.ess_target * n_particles
    for _ in loop.iterations():
        beta_min = 1.0
        for idx in batches(problem.n_samples, opts.batch_size, rng.permutation(problem.n_samples)):
            sub = problem.sample_subset(idx)
            view.nfev += n_particles
            ll = _log_likelihood(view, sub.residual_batch(view.full_batch(U))[:, : sub.data_rows])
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
            kernel = _sqrt_psd((roughening**2 + opts.inflation - 1.0) * C + 1e-12 * np.diag(sig**2))
            jitter = rng.standard_normal(U.shape) @ kernel.T
            U = view.clip(a * U + (1.0 - a) * mean + jitter)
            logw = np.zeros(n_particles)
        u_new = view.clip(est)
        cost_new = view.cost(u_new)
        loop.push(view.full(u_new), cost_new, float(np.linalg.norm(u_new - u)), beta_min=beta_min,
                  spread=float(np.sqrt(np.trace(C))))
        u, cost = u_new, cost_new
        improved_to = min(best_f, cost)
        if stop.update(best_f, improved_to):
            loop.stop(STATUS_CONVERGED_COST, f"estimate did not improve by more than ftol for {opts.patience} epochs")
        best_f = improved_to


solve_pf = Solver("pf", PFOptions, _pf)
