"""M6: iterated linear least squares (undamped Gauss–Newton) with the analytic Jacobian.

Each iteration solves the linearised problem min ‖r + J·δ‖² exactly (SVD least squares, minimum-norm in
rank-deficient directions) and takes the full step — no damping, no trust region. Safeguard only: if the full
step does not lower the cost it is halved (at most ``max_halvings`` times); an iteration that needed halving
reports it in ``extra["halvings"]``. Steps are projected onto the plausibility box; parameters on a bound whose
gradient pushes outwards are held for that step (as in LM).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from ._shared import check_int, result
from .base import (
    STATUS_CONVERGED_GRAD,
    STATUS_CONVERGED_STEP,
    STATUS_MAX_ITER,
    STATUS_STOPPED,
    Callback,
    IterationRecord,
    SolverResult,
    StopWatch,
)
from .common import ScaledView, converged

FloatArray = NDArray[np.float64]


def solve_ls(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    seed: int = 0,
    max_iter: int = 100,
    ftol: float = 1e-9,
    xtol: float = 1e-9,
    gtol: float = 1e-10,
    loss: str = "linear",
    f_scale: float = 3.0,
    max_halvings: int = 10,
    **ignored: Any,
) -> SolverResult:
    """Gauss–Newton / iterated linear LS (M6).

    Hyper-parameters: ``max_iter`` (100) iterations; stop when the relative cost decrease of an iteration is at
    most ``ftol`` (1e-9), the scaled step is below ``xtol`` (1e-9, relative), or the projected gradient is below
    ``gtol`` (1e-10); ``max_halvings`` (10) step halvings as the line-search safeguard. ``loss``/``f_scale``:
    robust loss through iteratively reweighted rows (as LM). ``seed`` is accepted for the common interface and
    unused (the method is deterministic).
    """
    check_int("max_iter", max_iter, 1)
    check_int("max_halvings", max_halvings, 0)
    watch = StopWatch()
    view = ScaledView(problem, problem.x0 if x0 is None else x0, loss=loss, f_scale=f_scale)
    u = view.clip(np.zeros(view.n))
    cost, r, J = view.linearize(u)
    history: list[IterationRecord] = [view.record(0, u, cost, 0.0, watch())]
    if callback is not None and callback(history[0]):
        return result(view, u, STATUS_STOPPED, "stopped by callback", cost, history, watch(), "ls")
    status, message = STATUS_MAX_ITER, f"reached max_iter={max_iter}"
    for nit in range(1, max_iter + 1):
        g = J.T @ r
        act = ((u <= view.lower + 1e-12) & (g > 0)) | ((u >= view.upper - 1e-12) & (g < 0))
        if not (~act).any() or np.max(np.abs(np.where(act, 0.0, g))) <= gtol:
            status, message = STATUS_CONVERGED_GRAD, "gradient below gtol"
            break
        step = _bounded_gn_step(J, r, u, act, view.lower, view.upper)
        accepted, halvings = False, 0
        for k in range(max_halvings + 1):
            u_new = view.clip(u + 0.5**k * step)
            cost_new, r_new, J_new = view.linearize(u_new)
            if cost_new < cost:
                accepted, halvings = True, k
                break
        if not accepted:
            status, message = STATUS_CONVERGED_STEP, "no decrease along the Gauss–Newton direction"
            break
        snorm = float(np.linalg.norm(u_new - u))
        code = converged(cost, cost_new, snorm, u_new, ftol, xtol)
        u, cost, r, J = u_new, cost_new, r_new, J_new
        rec = view.record(nit, u, cost, snorm, watch(), halvings=halvings)
        history.append(rec)
        if callback is not None and callback(rec):
            status, message = STATUS_STOPPED, "stopped by callback"
            break
        if code:
            status = code
            message = "relative cost reduction below ftol" if code == 1 else "step below xtol"
            break
    return result(view, u, status, message, cost, history, watch(), "ls")


def _bounded_gn_step(J: FloatArray, r: FloatArray, u: FloatArray, held: NDArray[np.bool_], lower: FloatArray,
                     upper: FloatArray) -> FloatArray:
    """Gauss–Newton step of min ‖r + J·δ‖² keeping u + δ in [lower, upper]: parameters in ``held`` stay put, any
    the unconstrained step would carry across a bound is fixed on it and the rest re-solved (≤ n rounds)."""
    fixed = held.copy()
    step = np.zeros_like(u)
    for _ in range(u.size):
        free = ~fixed
        if not free.any():
            break
        rhs = -(r + J[:, fixed] @ step[fixed])
        step[free] = np.linalg.lstsq(J[:, free], rhs, rcond=None)[0]
        target = u + step
        over = free & ((target < lower) | (target > upper))
        if not over.any():
            break
        step[over] = np.clip(target[over], lower[over], upper[over]) - u[over]
        fixed |= over
    return step

