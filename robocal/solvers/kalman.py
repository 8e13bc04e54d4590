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

Robust loss (``loss``, ``f_scale``): each update weights the mini-batch's rows by the IRLS weight √ρ'(r) of the
loss at the running estimate (EKF: at the linearisation point; UKF: at the predicted mean measurement), i.e. a
per-row measurement noise σ²/ρ'(r): a gross glitch gets a large noise and barely moves the state. The pass
safeguard and the recorded cost use the problem's cost under the same loss.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from ._shared import batches, parameter_sigma
from .base import STATUS_CONVERGED_COST
from .common import ScaledView, robust_rows
from .loop import IterationLoop, Solver
from .options import SolverOptions, check_int, check_non_negative, check_number, check_positive

FloatArray = NDArray[np.float64]

# one measurement update: (estimate u, covariance P, mini-batch problem) -> updated (u, P)
Update = Callable[[FloatArray, FloatArray, CalibrationProblem], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class EKFOptions(SolverOptions):
    """Extended Kalman filter (M2). ``batch_size`` (32 samples, 64 rows with plane constraints; 1 is the
    per-sample EKF), P0 from the prior σ and broad set-up σ (``setup_len_mm`` 10 mm, ``setup_ang_deg`` 1°),
    ``process_noise`` (1e-8 of P0 per update), ``max_iter`` (20) passes, ``ftol`` (1e-6) relative cost decrease
    per pass, ``max_retries`` (10) of the pass safeguard. ``loss``/``f_scale``: per-row IRLS measurement weights.
    Deterministic (``seed`` unused)."""

    max_iter: int = 20
    batch_size: int = 32
    setup_len_mm: float = 10.0
    setup_ang_deg: float = 1.0
    process_noise: float = 1e-8
    ftol: float = 1e-6
    max_retries: int = 10

    def validate(self) -> None:
        super().validate()
        check_int("batch_size", self.batch_size, 1)
        check_int("max_retries", self.max_retries, 0)
        for name in ("setup_len_mm", "setup_ang_deg", "ftol"):
            check_positive(name, getattr(self, name))
        check_non_negative("process_noise", self.process_noise)


@dataclass(frozen=True)
class UKFOptions(EKFOptions):
    """Unscented Kalman filter (M5): scaled unscented transform with ``alpha`` (1.0), ``beta`` (2.0, Gaussian
    prior), ``kappa`` (0.0); the other options as the EKF. No Jacobian is used."""

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def validate(self) -> None:
        super().validate()
        check_positive("alpha", self.alpha)
        check_number("beta", self.beta)
        check_number("kappa", self.kappa)


def _run_filter(view: ScaledView, opts: EKFOptions, loop: IterationLoop, update: Update) -> None:
    """The epoch loop of EKF and UKF: passes of ``update`` over the mini-batches (process noise Q after each),
    restarted from P0 = diag((σ/scale)²) every pass, with the P0-shrinking safeguard."""
    subs = [view.problem.sample_subset(b) for b in batches(view.problem.n_samples, opts.batch_size)]
    sig_u = parameter_sigma(view.problem, view.idx, opts.setup_len_mm, opts.setup_ang_deg) / view.scale
    P0 = np.diag(sig_u**2)
    Q = opts.process_noise * np.diag(np.diag(P0))

    def one_pass(u: FloatArray, p0_scale: float) -> FloatArray:
        P = p0_scale * P0
        for sub in subs:
            u, P = update(u, P, sub)
            P = P + Q
        return u

    u = view.clip(np.zeros(view.n))
    cost = view.cost(u)
    loop.push(view.full(u), cost)
    p0_scale = 1.0
    for _ in loop.iterations():
        for retry in range(opts.max_retries + 1):
            u_new = one_pass(u, p0_scale)
            cost_new = view.cost(u_new)
            if np.isfinite(cost_new) and cost_new < cost:
                break
            if retry < opts.max_retries:
                p0_scale *= 0.25
        else:
            loop.stop(STATUS_CONVERGED_COST, "a further pass over the data did not lower the cost")
            return
        decrease = cost - cost_new
        snorm = float(np.linalg.norm(u_new - u))
        u, cost = u_new, cost_new
        loop.push(view.full(u), cost, snorm, p0_scale=p0_scale)
        if decrease <= opts.ftol * (cost + decrease):
            loop.stop(STATUS_CONVERGED_COST, "relative cost reduction below ftol")


def _kalman_update(u: FloatArray, P: FloatArray, innov: FloatArray, Pxy: FloatArray, S: FloatArray,
                   view: ScaledView) -> tuple[FloatArray, FloatArray]:
    """u + K·innov clipped to the box, P − K S Kᵀ, with K = Pxy S⁻¹ (S symmetric positive definite)."""
    c = np.linalg.cholesky(S)
    Kt = np.linalg.solve(c.T, np.linalg.solve(c, Pxy.T))  # Kᵀ = S⁻¹ Pxyᵀ
    P_new = P - Pxy @ Kt
    return view.clip(u + Kt.T @ innov), 0.5 * (P_new + P_new.T)


def _row_weights(view: ScaledView, r: FloatArray) -> FloatArray | None:
    """IRLS weights √ρ'(r) of measurement rows r (m,) under the view's loss; None for the linear loss."""
    return None if view.loss == "linear" else robust_rows(r, view.loss, view.f_scale)[1]


def _ekf(view: ScaledView, opts: EKFOptions, loop: IterationLoop) -> None:
    """Each update linearises the mini-batch's residual rows at the running estimate (analytic Jacobian H) and
    applies S = H P Hᵀ + I, K = P Hᵀ S⁻¹, u ← u − K r, P ← P − K S Kᵀ."""

    def update(u: FloatArray, P: FloatArray, sub: CalibrationProblem) -> tuple[FloatArray, FloatArray]:
        view.nfev += 1
        r, J = sub.residual_and_jacobian(view.full(u))
        m = sub.data_rows
        r, H = r[:m], J[:m, view.idx] * view.scale
        w = _row_weights(view, r)
        if w is not None:
            r, H = w * r, w[:, None] * H
        Pxy = P @ H.T
        return _kalman_update(u, P, -r, Pxy, H @ Pxy + np.eye(m), view)

    _run_filter(view, opts, loop, update)


def _ukf(view: ScaledView, opts: UKFOptions, loop: IterationLoop) -> None:
    """Per update: 2n+1 sigma points u ± √(n+λ)·columns of chol(P), λ = α²(n+κ) − n, weights W0m = λ/(n+λ),
    W0c = W0m + 1 − α² + β, Wi = 1/(2(n+λ)); the mini-batch's residual rows of all sigma points are evaluated in
    one vectorised call (CalibrationProblem.residual_batch), then ŷ = Σ Wm y, S = Σ Wc (y−ŷ)(y−ŷ)ᵀ + I,
    Pxy = Σ Wc (χ−u)(y−ŷ)ᵀ, u ← u − K ŷ, P ← P − K S Kᵀ."""
    n = view.n
    lam = opts.alpha**2 * (n + opts.kappa) - n
    if n + lam <= 0:
        raise ValueError(f"ukf: alpha²·(n + kappa) must be positive, got alpha={opts.alpha!r}, "
                         f"kappa={opts.kappa!r}, n={n}")
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1.0 - opts.alpha**2 + opts.beta

    def update(u: FloatArray, P: FloatArray, sub: CalibrationProblem) -> tuple[FloatArray, FloatArray]:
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
        w = _row_weights(view, y_hat)
        if w is not None:
            Y, y_hat = Y * w, y_hat * w
        dY = Y - y_hat
        S = (wc[:, None] * dY).T @ dY + np.eye(m)
        Pxy = (wc[:, None] * (chi - u)).T @ dY
        return _kalman_update(u, P, -y_hat, Pxy, S, view)

    _run_filter(view, opts, loop, update)


solve_ekf = Solver("ekf", EKFOptions, _ekf)
solve_ukf = Solver("ukf", UKFOptions, _ukf)
