"""M3: damped Gauss–Newton / Levenberg–Marquardt with the analytic Jacobian, box bounds and robust losses.

Marquardt scaling (μ·diag(JᵀJ)) on the column-scaled free parameters, Nielsen's damping update, steps
projected onto the plausibility box. The reference every other solver is compared with.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from .base import (
    STATUS_CONVERGED_GRAD,
    STATUS_MAX_ITER,
    STATUS_STOPPED,
    Callback,
    IterationRecord,
    SolverResult,
    StopWatch,
)
from .common import ScaledView, box_qp, converged

FloatArray = NDArray[np.float64]


def solve_lm(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    max_iter: int = 100,
    ftol: float = 1e-9,
    xtol: float = 1e-9,
    gtol: float = 1e-10,
    loss: str = "linear",
    f_scale: float = 3.0,
    mu0: float = 1e-4,
    seed: int | None = None,
) -> SolverResult:
    """Levenberg–Marquardt. ``max_iter`` counts accepted and rejected steps alike; ftol/xtol relative.

    Deterministic: ``seed`` is accepted for interface symmetry with the stochastic solvers and unused.
    """
    del seed
    if max_iter < 1:
        raise ValueError(f"max_iter must be at least 1, got {max_iter}")
    watch = StopWatch()
    view = ScaledView(problem, problem.x0 if x0 is None else x0, loss=loss, f_scale=f_scale)
    u = np.zeros(view.n)
    cost, r, J = view.linearize(u)
    history: list[IterationRecord] = [view.record(0, u, cost, 0.0, watch())]
    if callback is not None and callback(history[0]):
        return _result(view, u, STATUS_STOPPED, "stopped by callback", 0, cost, history, watch())
    mu, nu = mu0, 2.0
    status, message = STATUS_MAX_ITER, f"reached max_iter={max_iter}"
    nit = 0
    for nit in range(1, max_iter + 1):
        g = J.T @ r
        gp = np.where(((u <= view.lower + 1e-12) & (g > 0)) | ((u >= view.upper - 1e-12) & (g < 0)), 0.0, g)
        if np.max(np.abs(gp)) <= gtol:
            status, message = STATUS_CONVERGED_GRAD, "gradient below gtol"
            nit -= 1
            break
        H = J.T @ J
        d = np.maximum(np.diag(H), 1e-12)
        # the damped step is the exact minimiser of the quadratic model inside the plausibility box
        # (clipping a Newton step instead makes parameters cycle on and off a bound: a long tail)
        step = box_qp(H + mu * np.diag(d), g, view.lower - u, view.upper - u)
        u_new = view.clip(u + step)
        step = u_new - u
        cost_new, r_new, J_new = view.linearize(u_new)
        predicted = -(g @ step + 0.5 * step @ (H @ step))
        rho = float((cost - cost_new) / predicted) if predicted > 0 else -1.0
        snorm = float(np.linalg.norm(step))
        if rho > 0 and cost_new < cost:
            code = converged(cost, cost_new, snorm, u_new, ftol, xtol)
            u, cost, r, J = u_new, cost_new, r_new, J_new
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            rec = view.record(nit, u, cost, snorm, watch(), mu=mu)
            history.append(rec)
            if callback is not None and callback(rec):
                status, message = STATUS_STOPPED, "stopped by callback"
                break
            if code:
                status = code
                message = "relative cost reduction below ftol" if code == 1 else "step below xtol"
                break
        else:
            mu *= nu
            nu *= 2.0
            if snorm <= xtol * (xtol + float(np.linalg.norm(u))) or mu > 1e12:
                status, message = 2, "no further decrease possible (step below xtol)"
                break
    return _result(view, u, status, message, nit, cost, history, watch())


def _result(view: ScaledView, u: FloatArray, status: int, message: str, nit: int, cost: float,
            history: list[IterationRecord], t: float) -> SolverResult:
    return SolverResult(x=view.full(u), status=status, message=message, nit=len(history) - 1, nfev=view.nfev,
                        cost=cost, history=tuple(history), time_s=t, method="lm")
