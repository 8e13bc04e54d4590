"""Glitch screening while capturing: is a new sample's cable length consistent with the ones before it?

Per plane, once ``min_samples`` are in, the drawstring anchor and cable offset are fitted (closed form, nominal
kinematics) to the earlier samples, with a linear (from 40 samples quadratic) field in TCP position for the kinematic error; a new sample whose cable residual is beyond ``threshold`` robust σ (and
``floor_mm``) is flagged, so the operator is asked to re-measure that pose now, while the robot is there.
Nothing is dropped: the capture keeps the re-measured reading and reports what was flagged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robocal.kinematics import RobotModel, fk_jacobian
from robocal.metrics import robust_sigma, within_robust
from robocal.problem import fit_anchor_linear


@dataclass
class GlitchScreen:
    robot: RobotModel
    threshold: float = 5.0
    floor_mm: float = 1.0
    min_samples: int = 20
    quad_from: int = 30
    _tcp: dict[str, list[np.ndarray]] = field(default_factory=dict)
    _L: dict[str, list[float]] = field(default_factory=dict)

    def add(self, plane: str, q_deg: tuple[float, ...] | np.ndarray, L_mm: float) -> None:
        """Accept a sample into the reference set of its plane."""
        p = fk_jacobian(self.robot, np.asarray(q_deg, dtype=float)[None])[0][0]
        self._tcp.setdefault(plane, []).append(p)
        self._L.setdefault(plane, []).append(float(L_mm))

    def check(self, plane: str, q_deg: tuple[float, ...] | np.ndarray, L_mm: float) -> str | None:
        """None if the sample fits its plane's earlier samples, else a message (residual in mm and in σ).

        Model: the closed-form anchor fit, plus a quadratic in TCP position that absorbs the smooth error field
        of the (not yet calibrated) kinematics; σ from the MAD of the earlier samples' remaining residuals."""
        tcp = self._tcp.get(plane, [])
        if len(tcp) < self.min_samples:
            return None
        P = np.asarray(tcp)
        L = np.asarray(self._L[plane])
        a, o = fit_anchor_linear(P, L)
        r = np.linalg.norm(P - a, axis=1) - o - L
        centre, scale = P.mean(axis=0), max(float(P.std()), 1e-6)

        def basis(X: np.ndarray) -> np.ndarray:
            u = (X - centre) / scale
            if len(tcp) < self.quad_from:  # a quadratic needs enough samples not to extrapolate wildly
                return np.column_stack([np.ones(len(X)), u])
            quad = [u[:, i] * u[:, j] for i in range(3) for j in range(i, 3)]
            return np.column_stack([np.ones(len(X)), u, *quad])

        B = basis(P)
        coef, *_ = np.linalg.lstsq(B, r, rcond=None)
        e = r - B @ coef
        sigma = robust_sigma(e)
        keep = within_robust(e, self.threshold)  # one robust pass
        if keep.sum() >= B.shape[1] + 2 and not keep.all():
            coef, *_ = np.linalg.lstsq(B[keep], r[keep], rcond=None)
            e = r - B @ coef
            sigma = robust_sigma(e[keep])
        p = fk_jacobian(self.robot, np.asarray(q_deg, dtype=float)[None])[0][0]
        res = float(np.linalg.norm(p - a) - o - L_mm - basis(p[None])[0] @ coef)
        limit = max(self.threshold * sigma, self.floor_mm)
        if abs(res) <= limit:
            return None
        return (f"cable reading {L_mm:.3f} mm is {res:+.3f} mm off the plane's earlier samples "
                f"({abs(res) / max(sigma, 1e-9):.1f} robust σ): re-measure this pose now")
