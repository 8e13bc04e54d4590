"""Helpers shared by the baseline solvers (M1 PSO, M2 EKF, M4 SA, M5 UKF, M7 PF): parameter spreads in natural
units, the patience rule of the stochastic methods, mini-batches of the sequential ones."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem

FloatArray = NDArray[np.float64]


def parameter_sigma(problem: CalibrationProblem, idx: NDArray[np.int64], setup_len_mm: float,
                    setup_ang_deg: float) -> FloatArray:
    """Spread (n,) in natural units of the free parameters ``idx``: the prior σ for DH parameters, σ_drift for drift
    coefficients, and ``setup_len_mm`` / ``setup_ang_deg`` for the other set-up parameters (anchors, cable offsets,
    plane tilts and offsets), which have no prior."""
    units = np.array(problem.units)[idx]
    sig = np.where(units == "deg", setup_ang_deg, setup_len_mm).astype(float)
    dh = problem.is_dh[idx]
    sig[dh] = problem.prior_sigma[idx[dh]]
    sig[idx >= problem.i_drift] = problem.config.sigma_drift_mm
    return sig


class Patience:
    """Stop rule of the stochastic methods: the best cost fell by at most ``ftol`` (relative) in each of
    ``patience`` consecutive iterations."""

    def __init__(self, ftol: float, patience: int) -> None:
        self.ftol, self.patience, self.count = ftol, patience, 0

    def update(self, best_old: float, best_new: float) -> bool:
        self.count = self.count + 1 if best_old - best_new <= self.ftol * max(best_old, 1e-300) else 0
        return self.count >= self.patience


def batches(n_samples: int, batch_size: int, order: NDArray[np.int64] | None = None) -> list[NDArray[np.int64]]:
    """Mini-batches of sample indices: strided (sample k goes to batch k mod B) so each batch mixes the planes of a
    plane-ordered recording; ``order`` permutes the samples first."""
    n_b = max(1, int(np.ceil(n_samples / batch_size)))
    idx = np.arange(n_samples) if order is None else np.asarray(order, dtype=np.int64)
    return [np.sort(idx[b::n_b]) for b in range(n_b)]
