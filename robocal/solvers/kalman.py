"""M2 EKF and M5 UKF: Kalman filters with the free parameters as the (static) state and the samples as measurements.

State: the scaled free parameters u (robocal.solvers.common.ScaledView). Measurement of a mini-batch of samples:
its weighted cable and plane residual rows, whose target is 0 with unit noise (the rows are already divided by
σ_L, σ_D), so R = I. Initial state u = 0 (x0) with covariance P0 = diag((σ/scale)²): the problem's prior σ for the
DH parameters (0.5 mm / 0.05° by default) and broad σ for the set-up parameters (``setup_len_mm``,
``setup_ang_deg``; σ_drift for drift coefficients). The prior rows of the problem are therefore *not* processed as
measurements — P0 is the prior (no double counting). Process noise Q = ``process_noise``·diag(P0) per update keeps
P positive definite. After each update the estimate is clipped to the plausibility box (tried and dropped: the
Simon–Chia estimate projection, which conditions the other components on the clipped ones through P — it froze
parameters for the rest of a pass and did worse on tight boxes).

One iteration = one pass (epoch) over all samples in mini-batches of ``batch_size`` (strided, so every batch mixes
the planes). Later passes restart from the previous pass's estimate with the initial covariance P0 (a restarted,
re-linearising filter): the first pass alone is the classic filter; re-running it from a better point removes the
linearisation error of the early updates (in those passes P0 is centred on the current estimate, so the filter's own
prior acts as a trust region; the cost that decides and is recorded is the problem's, with its prior rows).
Safeguard: if a pass does not lower the problem cost (prior rows included), it is run again from the same estimate
with the initial covariance divided by 4 (a more cautious filter: smaller gains, updates that stay where the
linearisation holds), at most ``max_retries`` times; the reduced P0 is kept for later passes. If no retry lowers the cost the run ends (status 1). On data the kinematic model fits poorly (HSR-P:
the linearised solution would move a1 by 50 mm) a pass with the prior P0 overshoots along a curved valley; halving
the pass's change does not help there (the chord leaves the valley), shrinking P0 does. A relative cost decrease
below ``ftol`` also ends the run. ``extra["p0_scale"]`` records the factor on P0 a pass used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from ._shared import batches, check_int, check_positive, parameter_sigma, result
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

# one filter pass over all mini-batches: (start estimate u, factor on P0) -> estimate after the pass
Pass = Callable[[FloatArray, float], FloatArray]


def _initial_covariance(view: ScaledView, problem: CalibrationProblem, setup_len_mm: float,
                        setup_ang_deg: float) -> FloatArray:
    sig_u = parameter_sigma(problem, view.idx, setup_len_mm, setup_ang_deg) / view.scale
    return np.diag(sig_u**2)


def _run_epochs(problem: CalibrationProblem, x0: FloatArray | None, callback: Callback | None, max_iter: int,
                ftol: float, max_retries: int, method: str, make_pass: Callable[[ScaledView], Pass]) -> SolverResult:
    """Shared epoch loop of EKF and UKF."""
    watch = StopWatch()
    view = ScaledView(problem, problem.x0 if x0 is None else x0)
    one_pass = make_pass(view)
    u = view.clip(np.zeros(view.n))
    cost = view.cost(u)
    history: list[IterationRecord] = [view.record(0, u, cost, 0.0, watch())]
    if callback is not None and callback(history[0]):
        return result(view, u, STATUS_STOPPED, "stopped by callback", cost, history, watch(), method)
    status, message = STATUS_MAX_ITER, f"reached max_iter={max_iter}"
    p0_scale = 1.0
    for nit in range(1, max_iter + 1):
        for retry in range(max_retries + 1):
            u_new = one_pass(u, p0_scale)
            cost_new = view.cost(u_new)
            if np.isfinite(cost_new) and cost_new < cost:
                break
            if retry < max_retries:
                p0_scale *= 0.25
        else:
            status, message = STATUS_CONVERGED_COST, "a further pass over the data did not lower the cost"
            break
        decrease = cost - cost_new
        snorm = float(np.linalg.norm(u_new - u))
        u, cost = u_new, cost_new
        rec = view.record(nit, u, cost, snorm, watch(), p0_scale=p0_scale)
        history.append(rec)
        if callback is not None and callback(rec):
            status, message = STATUS_STOPPED, "stopped by callback"
            break
        if decrease <= ftol * (cost + decrease):
            status, message = STATUS_CONVERGED_COST, "relative cost reduction below ftol"
            break
    return result(view, u, status, message, cost, history, watch(), method)


def _kalman_update(u: FloatArray, P: FloatArray, innov: FloatArray, Pxy: FloatArray, S: FloatArray,
                   view: ScaledView) -> tuple[FloatArray, FloatArray]:
    """u + K·innov clipped to the box, P − K S Kᵀ, with K = Pxy S⁻¹ (S symmetric positive definite)."""
    c = np.linalg.cholesky(S)
    Kt = np.linalg.solve(c.T, np.linalg.solve(c, Pxy.T))  # Kᵀ = S⁻¹ Pxyᵀ
    P_new = P - Pxy @ Kt
    return view.clip(u + Kt.T @ innov), 0.5 * (P_new + P_new.T)


def solve_ekf(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    seed: int = 0,
    max_iter: int = 20,
    batch_size: int = 32,
    setup_len_mm: float = 10.0,
    setup_ang_deg: float = 1.0,
    process_noise: float = 1e-8,
    ftol: float = 1e-6,
    max_retries: int = 10,
    **ignored: Any,
) -> SolverResult:
    """Extended Kalman filter (M2).

    Each update linearises the mini-batch's residual rows at the running estimate (analytic Jacobian H) and applies
    S = H P Hᵀ + I, K = P Hᵀ S⁻¹, u ← u − K r, P ← P − K S Kᵀ. Hyper-parameters: ``batch_size`` (32 samples, 64
    rows with plane constraints; 1 is the per-sample EKF), P0 from the prior σ and broad set-up σ
    (``setup_len_mm`` 10 mm, ``setup_ang_deg`` 1°), ``process_noise`` (1e-8 of P0 per update), ``max_iter`` (20)
    passes, ``ftol`` (1e-6) relative cost decrease per pass, ``max_retries`` (10) of the pass safeguard.
    ``seed``, ``loss`` and ``f_scale`` are accepted and unused (deterministic, Gaussian measurement model).
    """
    check_int("max_iter", max_iter, 1)
    check_int("batch_size", batch_size, 1)
    check_int("max_retries", max_retries, 0)
    check_positive(setup_len_mm=setup_len_mm, setup_ang_deg=setup_ang_deg, ftol=ftol)
    if not (np.isfinite(process_noise) and process_noise >= 0):
        raise ValueError(f"process_noise must be a non-negative number, got {process_noise!r}")
    subs = [problem.sample_subset(b) for b in batches(problem.n_samples, batch_size)]

    def make_pass(view: ScaledView) -> Pass:
        P0 = _initial_covariance(view, problem, setup_len_mm, setup_ang_deg)
        Q = process_noise * np.diag(np.diag(P0))

        def one_pass(u: FloatArray, p0_scale: float) -> FloatArray:
            P = p0_scale * P0
            for sub in subs:
                view.nfev += 1
                r, J = sub.residual_and_jacobian(view.full(u))
                m = sub.data_rows
                H = J[:m, view.idx] * view.scale
                Pxy = P @ H.T
                u, P = _kalman_update(u, P, -r[:m], Pxy, H @ Pxy + np.eye(m), view)
                P = P + Q
            return u

        return one_pass

    return _run_epochs(problem, x0, callback, max_iter, ftol, max_retries, "ekf", make_pass)


def solve_ukf(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    seed: int = 0,
    max_iter: int = 20,
    batch_size: int = 32,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
    setup_len_mm: float = 10.0,
    setup_ang_deg: float = 1.0,
    process_noise: float = 1e-8,
    ftol: float = 1e-6,
    max_retries: int = 10,
    **ignored: Any,
) -> SolverResult:
    """Unscented Kalman filter (M5): scaled unscented transform (Wan & van der Merwe).

    Per update: 2n+1 sigma points u ± √(n+λ)·columns of chol(P), λ = α²(n+κ) − n, weights W0m = λ/(n+λ),
    W0c = W0m + 1 − α² + β, Wi = 1/(2(n+λ)); the mini-batch's residual rows of all sigma points are evaluated in
    one vectorised call (CalibrationProblem.residual_batch), then ŷ = Σ Wm y, S = Σ Wc (y−ŷ)(y−ŷ)ᵀ + I,
    Pxy = Σ Wc (χ−u)(y−ŷ)ᵀ, u ← u − K ŷ, P ← P − K S Kᵀ. Hyper-parameters: ``alpha`` (1.0), ``beta`` (2.0, Gaussian
    prior), ``kappa`` (0.0), ``batch_size`` (32), P0, ``process_noise`` and ``max_retries`` as the EKF,
    ``max_iter`` (20) passes, ``ftol`` (1e-6). No Jacobian is used. ``seed``, ``loss``, ``f_scale`` are accepted
    and unused.
    """
    check_int("max_iter", max_iter, 1)
    check_int("batch_size", batch_size, 1)
    check_positive(alpha=alpha, setup_len_mm=setup_len_mm, setup_ang_deg=setup_ang_deg, ftol=ftol)
    if not (np.isfinite(process_noise) and process_noise >= 0):
        raise ValueError(f"process_noise must be a non-negative number, got {process_noise!r}")
    subs = [problem.sample_subset(b) for b in batches(problem.n_samples, batch_size)]

    def make_pass(view: ScaledView) -> Pass:
        n = view.n
        lam = alpha**2 * (n + kappa) - n
        if n + lam <= 0:
            raise ValueError(f"alpha²·(n + kappa) must be positive, got alpha={alpha!r}, kappa={kappa!r}, n={n}")
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wc = wm.copy()
        wm[0] = lam / (n + lam)
        wc[0] = wm[0] + 1.0 - alpha**2 + beta
        P0 = _initial_covariance(view, problem, setup_len_mm, setup_ang_deg)
        Q = process_noise * np.diag(np.diag(P0))

        def one_pass(u: FloatArray, p0_scale: float) -> FloatArray:
            P = p0_scale * P0
            for sub in subs:
                try:
                    L = np.linalg.cholesky(P)
                except np.linalg.LinAlgError:  # lost definiteness to round-off: symmetric eigen square root
                    ev, vec = np.linalg.eigh(P)
                    L = vec * np.sqrt(np.maximum(ev, 0.0))
                d = np.sqrt(n + lam) * L.T  # rows: sigma offsets
                chi = np.concatenate([u[None], u + d, u - d])  # (2n+1, n)
                view.nfev += chi.shape[0]
                m = sub.data_rows
                Y = sub.residual_batch(view.full_batch(chi))[:, :m]  # (2n+1, m)
                y_hat = wm @ Y
                dY = Y - y_hat
                S = (wc[:, None] * dY).T @ dY + np.eye(m)
                Pxy = (wc[:, None] * (chi - u)).T @ dY
                u, P = _kalman_update(u, P, -y_hat, Pxy, S, view)
                P = P + Q
            return u

        return one_pass

    return _run_epochs(problem, x0, callback, max_iter, ftol, max_retries, "ukf", make_pass)
