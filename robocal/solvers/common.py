"""Pieces every solver uses: the scaled free-parameter view, robust losses, convergence tests."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from .base import STATUS_CONVERGED_COST, STATUS_CONVERGED_STEP
from .options import LOSSES, check_loss

FloatArray = NDArray[np.float64]

__all__ = ["LOSSES", "ScaledView", "box_qp", "converged", "robust_rows"]


def robust_rows(r: FloatArray, loss: str, f_scale: float) -> tuple[FloatArray, FloatArray]:
    """Per-row cost ½c²ρ((r/c)²) and IRLS weight √ρ' of data residual rows r (..., m), c = ``f_scale``.

    ``linear`` is ½r² with weight 1; ``huber`` and ``soft_l1`` as in scipy.optimize.least_squares. Weighting a
    row's residual and Jacobian by √ρ' makes a Gauss–Newton (or Kalman) step on the weighted rows an IRLS step
    on the robust cost."""
    if loss == "linear":
        return 0.5 * r**2, np.ones_like(r)
    z = (r / f_scale) ** 2
    if loss == "huber":
        rho = np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
        d1 = np.where(z <= 1, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    else:  # soft_l1
        rho = 2 * (np.sqrt(1 + z) - 1)
        d1 = 1.0 / np.sqrt(1 + z)
    return 0.5 * f_scale**2 * rho, np.sqrt(d1)


class ScaledView:
    """Free parameters in scaled units: x = x_ref + P·(scale ⊙ u), where P scatters into the free slots.

    ``scale`` makes every free Jacobian column unit-norm at ``x_ref``, so solvers see a well-conditioned,
    unit-free problem. Bounds come along in the same units.
    """

    def __init__(self, problem: CalibrationProblem, x_ref: FloatArray, loss: str = "linear", f_scale: float = 3.0):
        check_loss(loss, f_scale)
        self.problem = problem
        self.x_ref = np.asarray(x_ref, dtype=float).copy()
        self.idx = np.flatnonzero(problem.free)
        r, J = problem.residual_and_jacobian(self.x_ref)
        self._at_ref: tuple[FloatArray, FloatArray] | None = (r, J)  # a solver's first linearisation is at x_ref
        norms = np.linalg.norm(J[:, self.idx], axis=0)
        self.scale: FloatArray = np.where(norms > 1e-12, 1.0 / np.maximum(norms, 1e-12), 1.0)
        self.lower: FloatArray = (problem.lower[self.idx] - self.x_ref[self.idx]) / self.scale
        self.upper: FloatArray = (problem.upper[self.idx] - self.x_ref[self.idx]) / self.scale
        self.loss = loss
        self.f_scale = f_scale
        self.n = self.idx.size
        self.nfev = 0
        self.data_rows = problem.data_rows

    def full(self, u: FloatArray) -> FloatArray:
        x = self.x_ref.copy()
        x[self.idx] += self.scale * u
        return x

    def clip(self, u: FloatArray) -> FloatArray:
        return np.clip(u, self.lower, self.upper)

    def full_batch(self, U: FloatArray) -> FloatArray:
        """Full parameter vectors (M, n_params) for a population of scaled points U (M, n)."""
        X = np.tile(self.x_ref, (U.shape[0], 1))
        X[:, self.idx] += self.scale * U
        return X

    def robust(self, r: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per-row cost and IRLS weights of a full residual r (n_rows,) or (M, n_rows): the loss on the data rows,
        the prior rows quadratic with weight 1 (see :func:`robust_rows`)."""
        m = self.data_rows
        cost = 0.5 * r**2
        w = np.ones_like(r)
        if self.loss == "linear":
            return cost, w
        cost[..., :m], w[..., :m] = robust_rows(r[..., :m], self.loss, self.f_scale)
        return cost, w

    def cost(self, u: FloatArray) -> float:
        self.nfev += 1
        r = self.problem.residual(self.full(u))
        return float(np.sum(self.robust(r)[0]))

    def cost_batch(self, U: FloatArray) -> FloatArray:
        """Costs (M,) for a population U (M, n) — population methods use it; one vectorised residual evaluation
        (CalibrationProblem.residual_batch), counted as M function evaluations."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        self.nfev += U.shape[0]
        R = self.problem.residual_batch(self.full_batch(U))
        return np.asarray(np.sum(self.robust(R)[0], axis=1), dtype=float)

    def linearize(self, u: FloatArray) -> tuple[float, FloatArray, FloatArray]:
        """(cost, weighted residual (m,), weighted scaled Jacobian (m, n)) at u."""
        self.nfev += 1
        if self._at_ref is not None and not np.any(u):
            r, J = self._at_ref  # evaluated for the column scaling: the same point
        else:
            r, J = self.problem.residual_and_jacobian(self.full(u))
        self._at_ref = None  # used once (the solver moves on; the arrays stay its own)
        c, w = self.robust(r)
        Js = J[:, self.idx] * self.scale
        return float(np.sum(c)), w * r, w[:, None] * Js


def converged(cost_old: float, cost_new: float, step: float, u: FloatArray, ftol: float,
              xtol: float) -> tuple[int, str] | None:
    """None if not converged; else (status, message) of the test that passed (relative cost decrease ≤ ``ftol``,
    status 1; scaled step ≤ ``xtol`` relative, status 2)."""
    if cost_old - cost_new <= ftol * max(cost_old, 1e-300):
        return STATUS_CONVERGED_COST, "relative cost reduction below ftol"
    if step <= xtol * (xtol + float(np.linalg.norm(u))):
        return STATUS_CONVERGED_STEP, "step below xtol"
    return None


def box_qp(M: FloatArray, g: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """argmin_s gᵀs + ½ sᵀMs subject to lo ≤ s ≤ hi (M symmetric positive definite, n ≲ 100).

    The unconstrained Newton step when it is feasible (the usual case), else bounded-variable least squares on
    the Cholesky form ‖Lᵀs + L⁻¹g‖² (exact for the box, unlike clipping the Newton step)."""
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:  # not expected: M = JᵀJ + λ·D with λ > 0
        fallback: FloatArray = np.clip(-g / np.maximum(np.diag(M), 1e-300), lo, hi)
        return fallback
    y = np.linalg.solve(L, -g)
    s = np.asarray(np.linalg.solve(L.T, y), dtype=float)
    if np.all(s >= lo) and np.all(s <= hi):
        return s
    from scipy.optimize import lsq_linear  # rarely needed (a bound is hit): keep scipy.optimize off the start-up path

    sol = lsq_linear(L.T, y, bounds=(lo, hi), method="bvls")
    out: FloatArray = np.clip(np.asarray(sol.x, dtype=float), lo, hi)
    return out
