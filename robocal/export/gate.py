"""Significance gate: which calibrated DH changes are exported, and which stay at nominal.

Off by default (``n_sigma = 0``: every export carries the calibrated model; with a prior the fitted value is already
the best estimate, and zeroing changes costs accuracy). When asked for (``--gate K``, K = 2 is about a 95 %
two-sided test): a DH change Δ = calibrated − nominal is *significant* when |Δ| > k·σ (k = ``n_sigma``), σ its 1σ
uncertainty: the square root of the covariance diagonal when RESULT.json has a
``covariance``, else the ``std_*`` column of ``dh_table``. Parameters the calibration held at nominal
(``fixed_parameters``) and parameters without an uncertainty are not significant. ``n_sigma = 0`` turns the gate
off (every estimated change is exported as calibrated).

Non-significant changes are exported at nominal. With a covariance the significant ones are then re-adjusted by
Gaussian conditioning, Δ_s ← Δ_s − Σ_sn·Σ_nn⁻¹·Δ_n: the best estimate of them given that the others sit at nominal
(to first order, the least-squares re-fit with those held fixed). Without it correlated parameters compensate each
other, and resetting some alone can cost far more accuracy than they carry (on the simulated rig, 0.01 mm → 0.3 mm
TCP error). Without a covariance no adjustment is possible; the exported files say so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..kinematics import DH_NAMES, RobotModel
from .result import CalibratedKinematics

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SIGNIFICANT = "significant"
NOT_SIGNIFICANT = "not significant"
FIXED = "fixed at nominal"
NO_SIGMA = "no uncertainty"
UNGATED = "exported as calibrated (gate off)"


@dataclass(frozen=True)
class Gate:
    """Per DH parameter (24, DH_NAMES order): Δ, σ, status, and the exported Δ (deg/mm)."""

    n_sigma: float
    delta: FloatArray
    sigma: FloatArray
    status: tuple[str, ...]
    exported_delta: FloatArray
    sigma_source: str  # "covariance" | "dh_table std"
    adjusted: bool  # significant changes re-adjusted by conditioning on the covariance

    @property
    def significant(self) -> BoolArray:
        return np.array([s in (SIGNIFICANT, UNGATED) for s in self.status], dtype=bool)

    @property
    def at_nominal(self) -> tuple[str, ...]:
        """Names of the parameters exported at nominal although the calibration changed them."""
        return tuple(n for n, s, d in zip(DH_NAMES, self.status, self.delta, strict=True)
                     if s not in (SIGNIFICANT, UNGATED) and d != 0.0)

    def model(self, kin: CalibratedKinematics) -> RobotModel:
        """The exported robot: nominal + exported Δ."""
        return kin.nominal.with_params(kin.nominal.params + self.exported_delta, name=f"{kin.robot} (calibrated)")

    def describe(self) -> str:
        """One paragraph for file headers: the rule and what it did."""
        if self.n_sigma == 0:
            return "Significance gate off: every estimated DH change is exported as calibrated."
        txt = (f"Significance: a DH change is exported when |delta| > {self.n_sigma:g} sigma (1 sigma from the "
               f"{self.sigma_source}); otherwise it is exported at nominal.")
        at_nom = self.at_nominal
        txt += f" Exported at nominal although changed: {', '.join(at_nom) if at_nom else 'none'}."
        if at_nom:
            txt += (" The significant changes were re-adjusted for the correlation with those (conditioning on the "
                    "covariance)." if self.adjusted else
                    " RESULT.json has no covariance, so the remaining changes could not be re-adjusted for their "
                    "correlation with those: the exported model can be less accurate than the calibrated one.")
        return txt


def gate(kin: CalibratedKinematics, n_sigma: float = 0.0) -> Gate:
    """Apply the significance rule of this module to a calibration result (default 0: off, every change kept)."""
    if not (np.isfinite(n_sigma) and n_sigma >= 0):
        raise ValueError(f"n_sigma must be a non-negative number, got {n_sigma!r}")
    delta = kin.delta
    sigma = kin.std.copy()
    cov_idx: dict[str, int] = {}
    if kin.cov is not None and kin.cov_names is not None:
        cov_idx = {n: i for i, n in enumerate(kin.cov_names)}
        diag = np.sqrt(np.maximum(np.diag(kin.cov), 0.0))
        for n, i in cov_idx.items():
            sigma[DH_NAMES.index(n)] = diag[i]
    status: list[str] = []
    for k, name in enumerate(DH_NAMES):
        if name in kin.fixed and delta[k] == 0.0:
            status.append(FIXED)
        elif n_sigma == 0:
            status.append(UNGATED)
        elif not np.isfinite(sigma[k]):
            status.append(NO_SIGMA if delta[k] != 0.0 else FIXED)
        else:
            status.append(SIGNIFICANT if abs(delta[k]) > n_sigma * sigma[k] else NOT_SIGNIFICANT)
    keep = np.array([s in (SIGNIFICANT, UNGATED) for s in status])
    exported = np.where(keep, delta, 0.0)
    adjusted = False
    if cov_idx and kin.cov is not None:
        s_names = [n for n, k_ in zip(DH_NAMES, keep, strict=True) if k_ and n in cov_idx]
        n_names = [n for n, st, d in zip(DH_NAMES, status, delta, strict=True)
                   if st == NOT_SIGNIFICANT and n in cov_idx and d != 0.0]
        if s_names and n_names:
            si = [cov_idx[n] for n in s_names]
            ni = [cov_idx[n] for n in n_names]
            d_n = np.array([delta[DH_NAMES.index(n)] for n in n_names])
            sol, *_ = np.linalg.lstsq(kin.cov[np.ix_(ni, ni)], d_n, rcond=None)
            adj = kin.cov[np.ix_(si, ni)] @ sol
            for n, a in zip(s_names, adj, strict=True):
                exported[DH_NAMES.index(n)] -= a
            adjusted = True
    return Gate(
        n_sigma=float(n_sigma), delta=delta, sigma=sigma, status=tuple(status), exported_delta=exported,
        sigma_source="covariance" if cov_idx else "dh_table std columns", adjusted=adjusted,
    )
