"""M3: damped Gauss–Newton / Levenberg–Marquardt with the analytic Jacobian, box bounds and robust losses.

Marquardt scaling (μ·diag(JᵀJ)) on the column-scaled free parameters, Nielsen's damping update, steps
projected onto the plausibility box. The reference every other solver is compared with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import STATUS_CONVERGED_GRAD, STATUS_CONVERGED_STEP
from .common import ScaledView, box_qp, converged
from .loop import IterationLoop, Solver
from .options import ToleranceOptions, check_positive


@dataclass(frozen=True)
class LMOptions(ToleranceOptions):
    """Levenberg–Marquardt (M3). ``max_iter`` (100) counts accepted and rejected steps alike; stop when the
    relative cost decrease of a step is at most ``ftol`` (1e-9), the scaled step is below ``xtol`` (1e-9,
    relative) or the projected gradient is below ``gtol`` (1e-10); ``mu0`` (1e-4) initial damping relative to
    diag(JᵀJ). ``loss``/``f_scale``: robust loss through iteratively reweighted rows. Deterministic (``seed``
    unused)."""

    seed: int | None = None
    mu0: float = 1e-4

    def validate(self) -> None:
        super().validate()
        check_positive("mu0", self.mu0)


def _lm(view: ScaledView, opts: LMOptions, loop: IterationLoop) -> None:
    u = np.zeros(view.n)
    cost, r, J = view.linearize(u)
    loop.push(view.full(u), cost)
    mu, nu = opts.mu0, 2.0
    for _ in loop.iterations():
        g = J.T @ r
        gp = np.where(((u <= view.lower + 1e-12) & (g > 0)) | ((u >= view.upper - 1e-12) & (g < 0)), 0.0, g)
        if np.max(np.abs(gp)) <= opts.gtol:
            loop.stop(STATUS_CONVERGED_GRAD, "gradient below gtol")
            return
        H = J.T @ J
        d = np.maximum(np.diag(H), 1e-12)
        # the damped step is the exact minimiser of the quadratic model inside the plausibility box
        # (clipping a Newton step instead makes parameters cycle on and off a bound: a long tail)
        step = box_qp(H + mu * np.diag(d), g, view.lower - u, view.upper - u)
        u_new = view.clip(u + step)
        step = u_new - u
        cost_new = view.cost(u_new)  # the Jacobian only where the step is taken (a rejected step needs none)
        predicted = -(g @ step + 0.5 * step @ (H @ step))
        rho = float((cost - cost_new) / predicted) if predicted > 0 else -1.0
        snorm = float(np.linalg.norm(step))
        if rho > 0 and cost_new < cost:
            conv = converged(cost, cost_new, snorm, u_new, opts.ftol, opts.xtol)
            if conv is None:  # the Jacobian only where the iteration goes on from (none at the solution)
                cost_new, r, J = view.linearize(u_new)
                view.nfev -= 1  # the same evaluation point as the cost above
            u, cost = u_new, cost_new
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            loop.push(view.full(u), cost, snorm, mu=mu)
            if conv:
                loop.stop(*conv)
        else:
            mu *= nu
            nu *= 2.0
            if snorm <= opts.xtol * (opts.xtol + float(np.linalg.norm(u))) or mu > 1e12:
                loop.stop(STATUS_CONVERGED_STEP, "no further decrease possible (step below xtol)")


solve_lm = Solver("lm", LMOptions, _lm)
