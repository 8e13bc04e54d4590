"""M1: particle swarm optimisation (global-best PSO, Shi–Eberhart inertia schedule) on the scaled free parameters.

The swarm lives in normalised coordinates w = u / R, R = ``radius`` × (parameter spread in scaled units), the
spread being the prior σ for DH parameters and ``setup_len_mm`` / ``setup_ang_deg`` for set-up parameters (see
robocal.solvers._shared.parameter_sigma). Particles start uniformly in the box |w| ≤ 1 around x0 (particle 0 at
x0 itself, so the swarm never ends worse than the start), velocities uniformly in ±0.1. Update per iteration:

    v ← ω·v + c1·r1 ⊙ (personal best − w) + c2·r2 ⊙ (global best − w),   |v| ≤ v_max,   w ← clip(w + v)

with ω decreasing linearly from ``inertia[0]`` to ``inertia[1]`` over ``max_iter`` iterations and r1, r2 ~ U(0,1)
per coordinate. Positions are clipped to the plausibility box. The whole swarm is evaluated in one vectorised call
(ScaledView.cost_batch). The result is the swarm's global best — no gradient polish.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from ._shared import Patience, check_int, check_positive, parameter_sigma, result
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


def solve_pso(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    seed: int = 0,
    max_iter: int = 120,
    n_particles: int = 32,
    inertia: tuple[float, float] = (0.9, 0.4),
    cognitive: float = 1.5,
    social: float = 1.5,
    radius: float = 0.3,
    v_max: float = 1.0,
    setup_len_mm: float = 2.0,
    setup_ang_deg: float = 0.2,
    ftol: float = 1e-6,
    patience: int = 50,
    loss: str = "linear",
    f_scale: float = 3.0,
    **ignored: Any,
) -> SolverResult:
    """Particle swarm (M1), seeded.

    Hyper-parameters: ``n_particles`` (32); ``inertia`` ω from 0.9 to 0.4 (linear over ``max_iter``); ``cognitive``
    c1 = 1.5 (pull to the particle's own best), ``social`` c2 = 1.5 (pull to the swarm's best); ``radius`` (0.3) of
    the initial box in parameter spreads (prior σ: 0.5 mm / 0.05° by default; set-up: ``setup_len_mm`` 2 mm,
    ``setup_ang_deg`` 0.2°); ``v_max`` (1.0) velocity clamp in the same units per iteration. Stop: ``max_iter``
    (120) iterations (status 0), or the global best improved by at most ``ftol`` (1e-6, relative) in each of
    ``patience`` (50) consecutive iterations (status 1). One iteration = one swarm update (``n_particles``
    evaluations). ``loss``/``f_scale`` act through the robust cost.
    """
    check_int("max_iter", max_iter, 1)
    check_int("n_particles", n_particles, 2)
    check_int("patience", patience, 1)
    check_positive(cognitive=cognitive, social=social, radius=radius, v_max=v_max, setup_len_mm=setup_len_mm,
                   setup_ang_deg=setup_ang_deg)
    w_start, w_end = (float(v) for v in inertia)
    watch = StopWatch()
    rng = np.random.default_rng(seed)
    view = ScaledView(problem, problem.x0 if x0 is None else x0, loss=loss, f_scale=f_scale)
    R = radius * parameter_sigma(problem, view.idx, setup_len_mm, setup_ang_deg) / view.scale
    lo, hi = view.lower / R, view.upper / R
    W = np.clip(rng.uniform(-1.0, 1.0, (n_particles, view.n)), lo, hi)
    W[0] = np.clip(0.0, lo, hi)
    V = rng.uniform(-0.1, 0.1, (n_particles, view.n))
    f = view.cost_batch(W * R)
    P, pf = W.copy(), f.copy()
    g = int(np.argmin(pf))
    best, best_f = P[g].copy(), float(pf[g])
    history: list[IterationRecord] = [view.record(0, best * R, best_f, 0.0, watch(), swarm_mean_cost=float(f.mean()))]
    if callback is not None and callback(history[0]):
        return result(view, best * R, STATUS_STOPPED, "stopped by callback", best_f, history, watch(), "pso")
    status, message = STATUS_MAX_ITER, f"reached max_iter={max_iter}"
    stop = Patience(ftol, patience)
    for nit in range(1, max_iter + 1):
        omega = w_start + (w_end - w_start) * (nit - 1) / max(max_iter - 1, 1)
        r1 = rng.random((n_particles, view.n))
        r2 = rng.random((n_particles, view.n))
        V = np.clip(omega * V + cognitive * r1 * (P - W) + social * r2 * (best - W), -v_max, v_max)
        W = np.clip(W + V, lo, hi)
        f = view.cost_batch(W * R)
        better = f < pf
        P[better], pf[better] = W[better], f[better]
        g = int(np.argmin(pf))
        old_best, old_f = best, best_f
        if pf[g] < best_f:
            best, best_f = P[g].copy(), float(pf[g])
        rec = view.record(nit, best * R, best_f, float(np.linalg.norm((best - old_best) * R)), watch(),
                          swarm_mean_cost=float(f.mean()), inertia=omega)
        history.append(rec)
        if callback is not None and callback(rec):
            status, message = STATUS_STOPPED, "stopped by callback"
            break
        if stop.update(old_f, best_f):
            status, message = STATUS_CONVERGED_COST, f"best cost improved by less than ftol for {patience} iterations"
            break
    return result(view, best * R, status, message, best_f, history, watch(), "pso")
