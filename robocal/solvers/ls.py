"""M6: iterated linear least squares (undamped Gauss–Newton) with the analytic Jacobian.

Each iteration solves the linearised problem min ‖r + J·δ‖² exactly (SVD least squares, minimum-norm in
rank-deficient directions) and takes the full step — no damping, no trust region. Safeguard only: if the full
step does not lower the cost it is halved (at most ``max_halvings`` times); an iteration that needed halving
reports it in ``extra["halvings"]``. Steps are projected onto the plausibility box; parameters on a bound whose
gradient pushes outwards are held for that step (as in LM).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .base import STATUS_CONVERGED_GRAD, STATUS_CONVERGED_STEP
from .common import ScaledView, converged
from .loop import IterationLoop, Solver
from .options import ToleranceOptions, check_int

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LSOptions(ToleranceOptions):
    """Gauss–Newton / iterated linear LS (M6). ``max_iter`` (100) iterations; stop when the relative cost decrease
    of an iteration is at most ``ftol`` (1e-9), the scaled step is below ``xtol`` (1e-9, relative), or the
    projected gradient is below ``gtol`` (1e-10); ``max_halvings`` (10) step halvings as the line-search
    safeguard. ``loss``/``f_scale``: robust loss through iteratively reweighted rows (as LM). Deterministic
    (``seed`` unused)."""

    max_halvings: int = 10

    def validate(self) -> None:
        super().validate()
        check_int("max_halvings", self.max_halvings, 0)


def _ls(view: ScaledView, opts: LSOptions, loop: IterationLoop) -> None:
    u = view.clip(np.zeros(view.n))
    cost, r, J = view.linearize(u)
    loop.push(view.full(u), cost)
    for _ in loop.iterations():
        g = J.T @ r
        act = ((u <= view.lower + 1e-12) & (g > 0)) | ((u >= view.upper - 1e-12) & (g < 0))
        if not (~act).any() or np.max(np.abs(np.where(act, 0.0, g))) <= opts.gtol:
            loop.stop(STATUS_CONVERGED_GRAD, "gradient below gtol")
            return
        step = _bounded_gn_step(J, r, u, act, view.lower, view.upper)
        for k in range(opts.max_halvings + 1):
            u_new = view.clip(u + 0.5**k * step)
            cost_new, r_new, J_new = view.linearize(u_new)
            if cost_new < cost:
                break
        else:
            loop.stop(STATUS_CONVERGED_STEP, "no decrease along the Gauss–Newton direction")
            return
        snorm = float(np.linalg.norm(u_new - u))
        conv = converged(cost, cost_new, snorm, u_new, opts.ftol, opts.xtol)
        u, cost, r, J = u_new, cost_new, r_new, J_new
        loop.push(view.full(u), cost, snorm, halvings=k)
        if conv:
            loop.stop(*conv)


solve_ls = Solver("ls", LSOptions, _ls)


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

