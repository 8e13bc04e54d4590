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

from dataclasses import dataclass

import numpy as np

from ._shared import Patience, parameter_sigma
from .base import STATUS_CONVERGED_COST
from .common import ScaledView
from .loop import IterationLoop, Solver
from .options import SolverOptions, check_int, check_non_negative, check_number, check_positive


@dataclass(frozen=True)
class PSOOptions(SolverOptions):
    """Particle swarm (M1), seeded. ``n_particles`` (32); ``inertia`` ω from 0.9 to 0.4 (linear over
    ``max_iter``); ``cognitive`` c1 = 1.5 (pull to the particle's own best), ``social`` c2 = 1.5 (pull to the
    swarm's best); ``radius`` (0.3) of the initial box in parameter spreads (prior σ: 0.5 mm / 0.05° by default;
    set-up: ``setup_len_mm`` 2 mm, ``setup_ang_deg`` 0.2°); ``v_max`` (1.0) velocity clamp in the same units per
    iteration. Stop: ``max_iter`` (120) iterations (status 0), or the global best improved by at most ``ftol``
    (1e-6, relative) in each of ``patience`` (50) consecutive iterations (status 1). One iteration = one swarm
    update (``n_particles`` evaluations). ``loss``/``f_scale`` act through the robust cost."""

    max_iter: int = 120
    n_particles: int = 32
    inertia: tuple[float, float] = (0.9, 0.4)
    cognitive: float = 1.5
    social: float = 1.5
    radius: float = 0.3
    v_max: float = 1.0
    setup_len_mm: float = 2.0
    setup_ang_deg: float = 0.2
    ftol: float = 1e-6
    patience: int = 50

    def validate(self) -> None:
        super().validate()
        check_int("n_particles", self.n_particles, 2)
        check_int("patience", self.patience, 1)
        for name in ("cognitive", "social", "radius", "v_max", "setup_len_mm", "setup_ang_deg"):
            check_positive(name, getattr(self, name))
        check_non_negative("ftol", self.ftol)
        w = self.inertia
        if isinstance(w, str) or not hasattr(w, "__len__") or len(w) != 2:
            raise ValueError(f"inertia must be two numbers (start, end), got {w!r}")
        for v in w:
            check_number("inertia", v)
        object.__setattr__(self, "inertia", (float(w[0]), float(w[1])))


def _pso(view: ScaledView, opts: PSOOptions, loop: IterationLoop) -> None:
    problem = view.problem
    rng = np.random.default_rng(opts.seed)
    n_particles, (w_start, w_end), max_iter = opts.n_particles, opts.inertia, opts.max_iter
    R = opts.radius * parameter_sigma(problem, view.idx, opts.setup_len_mm, opts.setup_ang_deg) / view.scale
    lo, hi = view.lower / R, view.upper / R
    W = np.clip(rng.uniform(-1.0, 1.0, (n_particles, view.n)), lo, hi)
    W[0] = np.clip(0.0, lo, hi)
    V = rng.uniform(-0.1, 0.1, (n_particles, view.n))
    f = view.cost_batch(W * R)
    P, pf = W.copy(), f.copy()
    g = int(np.argmin(pf))
    best, best_f = P[g].copy(), float(pf[g])
    loop.push(view.full(best * R), best_f, swarm_mean_cost=float(f.mean()))
    stop = Patience(opts.ftol, opts.patience)
    for nit in loop.iterations():
        omega = w_start + (w_end - w_start) * (nit - 1) / max(max_iter - 1, 1)
        r1 = rng.random((n_particles, view.n))
        r2 = rng.random((n_particles, view.n))
        V = np.clip(omega * V + opts.cognitive * r1 * (P - W) + opts.social * r2 * (best - W), -opts.v_max, opts.v_max)
        W = np.clip(W + V, lo, hi)
        f = view.cost_batch(W * R)
        better = f < pf
        P[better], pf[better] = W[better], f[better]
        g = int(np.argmin(pf))
        old_best, old_f = best, best_f
        if pf[g] < best_f:
            best, best_f = P[g].copy(), float(pf[g])
        loop.push(view.full(best * R), best_f, float(np.linalg.norm((best - old_best) * R)),
                  swarm_mean_cost=float(f.mean()), inertia=omega)
        if stop.update(old_f, best_f):
            loop.stop(STATUS_CONVERGED_COST, f"best cost improved by less than ftol for {opts.patience} iterations")


solve_pso = Solver("pso", PSOOptions, _pso)
