"""M4: simulated annealing — Metropolis moves under geometric cooling with adaptive step sizes (Corana et al. 1987).

``n_chains`` independent annealing chains start at x0 and are advanced together (one vectorised cost evaluation per
Metropolis step for all chains). Coordinates are normalised like PSO (w = u / spread, see
robocal.solvers._shared.parameter_sigma). Per temperature level (one iteration):

- ``steps_per_level`` Metropolis steps per chain, each moving one randomly chosen coordinate k:
  w'_k = w_k + s_k·ξ, ξ ~ U(−1, 1), clipped to the plausibility box, accepted with probability
  min(1, exp(−(f(w') − f(w)) / T));
- step-size adaptation per coordinate (statistics pooled over the chains):
  s_k ← s_k·exp(``adapt``·(acceptance rate_k − ``target_accept``)) for every coordinate tried at this level;
- geometric cooling T ← ``cooling``·T.

Coordinate moves with per-coordinate steps are the classic continuous SA: isotropic moves are limited by the stiffest
direction of this strongly correlated, ill-conditioned problem and barely move the rest.

T0 follows equipartition: in a quadratic bowl a chain at temperature T sits n·T/2 above the minimum on average,
so T0 = ``t0``·2·f(x0)/n puts the first level's equilibrium at ``t0`` of the start cost (the classic
initial-acceptance rule — T0 from the median uphill move — gives T0 orders of magnitude above f(x0) here and only
lets the chains wander off). The result is the best point visited by any chain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._shared import Patience, parameter_sigma
from .base import STATUS_CONVERGED_COST
from .common import ScaledView
from .loop import IterationLoop, Solver
from .options import SolverOptions, check_int, check_non_negative, check_open_interval, check_positive


@dataclass(frozen=True)
class SAOptions(SolverOptions):
    """Simulated annealing (M4), seeded. ``n_chains`` (8) parallel chains; ``steps_per_level`` (8) Metropolis
    steps per chain and temperature level; ``cooling`` (0.9) geometric factor per level; ``t0`` (0.05) sets
    T0 = t0·2·f(x0)/n; ``step0`` (0.3) initial step per coordinate in parameter spreads (prior σ for DH,
    ``setup_len_mm`` 2 mm / ``setup_ang_deg`` 0.2° for set-up); steps adapt towards ``target_accept`` (0.44)
    acceptance with gain ``adapt`` (1.0). Stop: ``max_iter`` (80) levels (status 0), or the best cost improved by
    at most ``ftol`` (1e-6, relative) in each of ``patience`` (15) consecutive levels (status 1). One iteration =
    one temperature level (``n_chains``·``steps_per_level`` evaluations). ``loss``/``f_scale`` act through the
    robust cost."""

    max_iter: int = 80
    n_chains: int = 8
    steps_per_level: int = 8
    cooling: float = 0.9
    t0: float = 0.05
    step0: float = 0.3
    target_accept: float = 0.44
    adapt: float = 1.0
    setup_len_mm: float = 2.0
    setup_ang_deg: float = 0.2
    ftol: float = 1e-6
    patience: int = 15

    def validate(self) -> None:
        super().validate()
        check_int("n_chains", self.n_chains, 1)
        check_int("steps_per_level", self.steps_per_level, 1)
        check_int("patience", self.patience, 1)
        for name in ("t0", "step0", "adapt", "setup_len_mm", "setup_ang_deg"):
            check_positive(name, getattr(self, name))
        check_non_negative("ftol", self.ftol)
        check_open_interval("cooling", self.cooling, 0.0, 1.0)
        check_open_interval("target_accept", self.target_accept, 0.0, 1.0)


def _sa(view: ScaledView, opts: SAOptions, loop: IterationLoop) -> None:
    rng = np.random.default_rng(opts.seed)
    n_chains = opts.n_chains
    R = parameter_sigma(view.problem, view.idx, opts.setup_len_mm, opts.setup_ang_deg) / view.scale
    lo, hi = view.lower / R, view.upper / R
    W = np.tile(np.clip(0.0, lo, hi), (n_chains, 1))
    f = view.cost_batch(W * R)
    best, best_f = W[0].copy(), float(f[0])
    s = np.full(view.n, opts.step0)
    T = opts.t0 * 2.0 * max(best_f, 1e-300) / max(view.n, 1)
    loop.push(view.full(best * R), best_f, temperature=T)
    stop = Patience(opts.ftol, opts.patience)
    chains = np.arange(n_chains)
    for _ in loop.iterations():
        tries, accepted = np.zeros(view.n), np.zeros(view.n)
        old_best, old_f = best, best_f
        for _ in range(opts.steps_per_level):
            k = rng.integers(0, view.n, n_chains)
            prop = W.copy()
            prop[chains, k] = np.clip(W[chains, k] + s[k] * rng.uniform(-1.0, 1.0, n_chains), lo[k], hi[k])
            fp = view.cost_batch(prop * R)
            ok = rng.random(n_chains) < np.exp(-np.maximum(fp - f, 0.0) / T)
            W[ok], f[ok] = prop[ok], fp[ok]
            np.add.at(tries, k, 1.0)
            np.add.at(accepted, k, ok.astype(float))
            j = int(np.argmin(f))
            if f[j] < best_f:
                best, best_f = W[j].copy(), float(f[j])
        tried = tries > 0
        s[tried] *= np.exp(opts.adapt * (accepted[tried] / tries[tried] - opts.target_accept))
        loop.push(view.full(best * R), best_f, float(np.linalg.norm((best - old_best) * R)), temperature=T,
                  acceptance=float(accepted.sum() / tries.sum()), step_size=float(np.median(s)))
        T *= opts.cooling
        if stop.update(old_f, best_f):
            loop.stop(STATUS_CONVERGED_COST, f"best cost improved by less than ftol for {opts.patience} levels")


solve_sa = Solver("sa", SAOptions, _sa)
