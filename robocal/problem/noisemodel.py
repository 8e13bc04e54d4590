"""The noise model of a problem: joint gains, per-sample covariance of the (cable, plane) pair, per-row σ and the
conditional whitening that turns raw rows into weighted ones.

The joint readings carry the robot's repeatability σ_q (deg per joint), which reaches both residuals through their
joint Jacobians g = ∂r/∂q, so sample i's rows are divided by σ_c,i = √(σ_L² + Σ_j (g_c,ij σ_q,j)²) and
σ_p,i = √(σ_D² + Σ_j (g_p,ij σ_q,j)²), with g evaluated at the problem's noise reference (the nominal robot unless
:meth:`~robocal.problem.CalibrationProblem.with_noise` moved it). The same joint error moves both readings, so the
two residuals of a sample are correlated (covariance c_i = Σ_j g_c,ij g_p,ij σ_q,j²); the cable row is whitened
conditionally on the plane row: it becomes (r_c − β_i r_p) / σ_c|p,i with β_i = c_i / σ_p,i² and
σ_c|p,i² = σ_c,i² − c_i²/σ_p,i², so the plane rows stay the pure constraint Φ/σ_p (what AMPC's multipliers act on)
while the pair is exactly whitened. Tracker point rows have σ_P; prior rows σ_prior, drift prior rows σ_drift.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..kinematics import DH_THETA, N_KIN
from .fkcache import _FK
from .layout import BoolArray, ProblemLayout

FloatArray = NDArray[np.float64]


class NoiseModel(ProblemLayout):
    """Joint gains, covariances, row σ and whitening of a problem."""

    gain_c: FloatArray  # joint gains (N, 6) mm/deg of the cable rows
    gain_p: FloatArray  # ... and of the plane rows
    noise: tuple[float, float, FloatArray]  # σ_L mm, σ_D mm, σ_q (6,) deg
    row_sigma: FloatArray  # σ of each data row (data_rows,)
    cross: FloatArray  # cable-on-plane regression β (N,) of the conditional whitening
    row_weight: FloatArray  # robust (IRLS) weights of the data rows
    row_out: BoolArray  # readings left out (weight 0 always)

    def joint_gains(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Joint Jacobians of the cable and plane residuals at ``x``: g_c, g_p (N, 6) in mm per degree.

        A joint reading error δq moves the TCP like a θ-offset error, so the θ columns of the DH Jacobian are the
        joint Jacobian.
        """
        p, z, Jp, Jz = _FK.get(self.robot_of(x), self.data.q_deg, self.tool_T, jac=True)
        assert Jp is not None and Jz is not None
        ia = self.i_anchor + 4 * self.group_index
        diff = p - x[ia[:, None] + np.arange(3)]
        u = diff / np.linalg.norm(diff, axis=1, keepdims=True)
        # contracted in the (parameter, xyz, sample) order of fk_jacobian's blocks, as in _eval
        Jq, Jzq = Jp.transpose(2, 1, 0)[DH_THETA], Jz.transpose(2, 1, 0)[DH_THETA]
        gc = np.einsum("kin,in->nk", Jq, np.ascontiguousarray(u.T))
        nrm = self._normals(x)[0][self.plane_index]
        gp = np.einsum("kin,in->nk", Jq - self.data.D_mm[None, None, :] * Jzq, np.ascontiguousarray(nrm.T))
        return np.ascontiguousarray(gc, dtype=float), np.ascontiguousarray(gp, dtype=float)

    def joint_variance(self, sigma_q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """What the repeatability σ_q (6,) deg adds to the cable variance, the plane variance and their covariance
        (mm², (N,) each)."""
        s2 = np.asarray(sigma_q, dtype=float) ** 2
        return self.gain_c**2 @ s2, self.gain_p**2 @ s2, (self.gain_c * self.gain_p) @ s2

    def sample_covariance(self, sigma_L: float, sigma_D: float, sigma_q: FloatArray) -> FloatArray:
        """Covariance (N, 2, 2) of each sample's (cable, plane) residual pair, mm²."""
        vc, vp, cp = self.joint_variance(sigma_q)
        C = np.empty((self.n_samples, 2, 2))
        C[:, 0, 0] = sigma_L**2 + vc
        C[:, 1, 1] = sigma_D**2 + vp
        C[:, 0, 1] = C[:, 1, 0] = cp
        return C

    def _set_noise(self, sigma_L: float, sigma_D: float, sigma_q: FloatArray) -> None:
        """Per-row σ (data_rows,) and the cable-on-plane regression β (N,) of the conditional whitening."""
        C = self.sample_covariance(sigma_L, sigma_D, sigma_q)
        if self.config.use_plane:
            self.cross = C[:, 0, 1] / C[:, 1, 1]
            parts = [np.sqrt(np.maximum(C[:, 0, 0] - C[:, 0, 1] * self.cross, 1e-30)), np.sqrt(C[:, 1, 1])]
        else:
            self.cross = np.zeros(self.n_samples)
            parts = [np.sqrt(C[:, 0, 0])]
        if self.n_points:
            parts.append(np.full(3 * self.n_points, self.config.sigma_P_mm))
        self.noise = (float(sigma_L), float(sigma_D), np.asarray(sigma_q, dtype=float))
        self.row_sigma = np.asarray(np.concatenate(parts), dtype=float)

    def whitening(self) -> FloatArray:
        """Per-sample whitening W_i (N, 2, 2) mapping the raw (cable, plane) residual pair to the weighted rows."""
        n = self.n_samples
        W = np.zeros((n, 2, 2))
        sc, sp = self.row_sigma[:n], self.row_sigma[n:2 * n] if self.config.use_plane else np.ones(n)
        W[:, 0, 0] = 1.0 / sc
        W[:, 0, 1] = -self.cross / sc
        W[:, 1, 1] = 1.0 / sp
        return W

    @property
    def effective_weight(self) -> FloatArray:
        """The weight each data row enters with: the robust weight, 0 for a reading left out."""
        return np.where(self.row_out, 0.0, self.row_weight)

    def whiten(self, r: FloatArray, J: FloatArray | None) -> tuple[FloatArray, FloatArray | None]:
        """Raw rows (mm, deviations) → weighted rows: the noise model on the data rows (conditional whitening of
        each cable/plane pair, times √ of the robust row weight), σ_prior on the prior rows, σ_drift on the drift
        prior. Copies; (n_rows,), (n_rows, P)."""
        return self._whiten_into(r.copy(), None if J is None else J.copy())

    def _row_scale(self) -> FloatArray:
        """The weight of every row (n_rows,): √(robust weight)/σ on the data rows, 1/σ on the priors. Cached per
        problem: the ``with_*`` copies replace the arrays it rests on (never change them in place), so the identity
        of those arrays says whether the cached scale is still this problem's."""
        key = (self.row_sigma, self.row_weight, self.row_out, self.prior_sigma, self.free, self.config)
        cached = self.__dict__.get("_scale_cache")
        if cached is not None and all(a is b for a, b in zip(cached[0], key, strict=True)):
            return cached[1]  # type: ignore[no-any-return]
        m = self.data_rows
        scale = np.concatenate([np.sqrt(self.effective_weight) / self.row_sigma, 1.0 / self.prior_sigma[self.free[:N_KIN]],
                                np.full(self.n_rows - m - int(self.free[:N_KIN].sum()), 1.0 / self.config.sigma_drift_mm)])
        scale.setflags(write=False)
        self.__dict__["_scale_cache"] = (key, scale)
        return scale

    def _whiten_into(self, r: FloatArray, J: FloatArray | None) -> tuple[FloatArray, FloatArray | None]:
        """:meth:`whiten` in place (``r`` and ``J`` are overwritten and returned)."""
        n = self.n_samples
        scale = self._row_scale()
        if self.config.use_plane:
            r[:n] -= self.cross * r[n:2 * n]
        r *= scale
        if J is None:
            return r, None
        if self.config.use_plane:
            J[:n] -= self.cross[:, None] * J[n:2 * n]
        J *= scale[:, None]
        return r, J
