"""The residual blocks of a problem and their analytic Jacobian, raw (mm, deviations) or weighted.

- ``cable`` (N): (‖TCP − anchor_g‖ − cable_offset_g − drift_j(s) − L) / σ_c,i;
- ``plane`` (N): Φ = n_j·(TCP − D·z_tool) − c_j, divided by σ_p,i;
- ``point`` (3 per tracker point): R·TCP + t − P, divided by σ_P;
- ``prior`` (one per free kinematic parameter): (x − x_nominal) / σ_prior — keeps the kinematics physically
  plausible where the data say little;
- ``drift_prior`` (one per drift coefficient): coefficient / σ_drift.

The weighting (σ and the conditional whitening of each cable/plane pair) is :mod:`robocal.problem.noisemodel`'s.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..kinematics import DEG, N_KIN, fk_batch
from ..metrics import GLITCH_SIGMA, within_robust
from .fkcache import _FK
from .noisemodel import NoiseModel

FloatArray = NDArray[np.float64]


class ResidualBlocks(NoiseModel):
    """Residual rows, Jacobian and block summaries of a problem."""

    def residual(self, x: FloatArray) -> FloatArray:
        """Weighted residual (n_rows,)."""
        return self._eval(x, jac=False)[0]

    def residual_batch(self, X: FloatArray) -> FloatArray:
        """Weighted residuals (M, n_rows) of M full parameter vectors X (M, n_params), vectorised over M."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.n_params:
            raise ValueError(f"parameter vectors: expected shape (M, {self.n_params}), got {X.shape}")
        if self.n_points:  # the tracker block is not vectorised over M; rarely used with population solvers
            return np.stack([self.residual(xi) for xi in X])
        cfg, d = self.config, self.data
        m, npl, K = X.shape[0], len(self.plane_labels), cfg.drift_order
        p, z = fk_batch(X[:, :N_KIN], d.q_deg, self.tool_T,
                        self.robot.base_transform() if self.robot.has_base else None)  # (M, N, 3)
        ia = self.i_anchor + 4 * self.group_index
        a = X[:, ia[:, None] + np.arange(3)]  # (M, N, 3)
        dist = np.linalg.norm(p - a, axis=2)
        drift = np.einsum("nk,mnk->mn", self.drift_basis,
                          X[:, self.i_drift:self.i_drift + K * npl].reshape(m, npl, K)[:, self.plane_index]) if K else 0.0
        sig = self.row_sigma
        parts = [dist - X[:, ia + 3] - drift - d.L_mm]
        if cfg.use_plane:
            t = X[:, self.i_plane: self.i_plane + 3 * npl].reshape(m, npl, 3)
            v = self.n0 + (t[..., 0:1] * DEG) * self.e1 + (t[..., 1:2] * DEG) * self.e2  # (M, P, 3)
            nrm = v / np.linalg.norm(v, axis=2, keepdims=True)
            j = self.plane_index
            contact = p - d.D_mm[:, None] * z
            parts.append(np.einsum("mnj,mnj->mn", nrm[:, j], contact) - t[:, j, 2])
            parts[0] = parts[0] - self.cross * parts[1]
        parts = [np.concatenate(parts, axis=1) * (np.sqrt(self.effective_weight) / sig)]
        free_dh = self.free[:N_KIN]
        parts.append((X[:, :N_KIN] - self.x_nominal_dh)[:, free_dh] / self.prior_sigma[free_dh])
        parts.append(X[:, self.i_drift:self.i_drift + K * npl] / cfg.sigma_drift_mm)
        return np.concatenate(parts, axis=1)

    def residual_and_jacobian(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Weighted residual (n_rows,) and Jacobian (n_rows, n_params) w.r.t. the full vector."""
        r, J = self._eval(x, jac=True)
        assert J is not None
        return r, J

    def raw_residual_and_jacobian(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Unweighted rows and Jacobian (see :meth:`_eval`); :meth:`whiten` turns them into the weighted ones."""
        r, J = self._eval(x, jac=True, scaled=False)
        assert J is not None
        return r, J

    def jacobian(self, x: FloatArray) -> FloatArray:
        return self.residual_and_jacobian(x)[1]

    def sample_jacobian(self, x: FloatArray) -> FloatArray:
        """Per-configuration weighted data rows (N, r, n_params), r = 2 with plane constraints else 1 (for MCS)."""
        _, J = self.residual_and_jacobian(x)
        n = self.n_samples
        rows = [J[:n]]
        if self.config.use_plane:
            rows.append(J[n: 2 * n])
        return np.stack(rows, axis=1)

    def _own_sample_residuals(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Unweighted cable and plane residuals (mm) per own sample, (L_hat − L, Φ)."""
        r = self._eval(x, jac=False, scaled=False)[0]
        n = self.n_samples
        rc = r[:n]
        rp = r[n: 2 * n] if self.config.use_plane else np.zeros(n)
        return rc, rp

    def block_rms(self, x: FloatArray) -> dict[str, float]:
        """Unweighted RMS (mm) of the data blocks; ``cable_kept``: the cable RMS without the gross glitches (beyond
        GLITCH_SIGMA robust σ of the raw residual), the number a robust fit lowers; close to the training metric, which
        screens the standardised residual."""
        rc, rp = self._own_sample_residuals(x)
        out = {"cable": float(np.sqrt(np.mean(rc**2)))}
        kept = rc[within_robust(rc, GLITCH_SIGMA)]
        out["cable_kept"] = float(np.sqrt(np.mean(kept**2))) if kept.size else out["cable"]
        if self.config.use_plane:
            out["plane"] = float(np.sqrt(np.mean(rp**2)))
        if self.n_points:
            e = self._eval(x, jac=False, scaled=False)[0][self.blocks["point"]].reshape(-1, 3)
            out["point"] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        return out

    def _eval(self, x: FloatArray, jac: bool, scaled: bool = True) -> tuple[FloatArray, FloatArray | None]:
        """Residual rows and their Jacobian: weighted (:meth:`whiten`), or with ``scaled=False`` raw (data rows in mm,
        prior rows as deviations from nominal in deg/mm, drift prior rows as the coefficients)."""
        cfg = self.config
        d = self.data
        n, P = self.n_samples, self.n_params
        p, z, Jp_, Jz_ = _FK.get(self.robot_of(x), d.q_deg, self.tool_T, jac)
        gi = self.group_index
        ia = self.i_anchor + 4 * gi
        a = x[ia[:, None] + np.arange(3)]
        off = x[ia + 3]
        diff = p - a
        dist = np.linalg.norm(diff, axis=1)
        u = diff / dist[:, None]
        K = cfg.drift_order
        if K:
            coef = x[self.i_drift:self.i_drift + K * len(self.plane_labels)].reshape(-1, K)[self.plane_index]
            drift = np.einsum("nk,nk->n", self.drift_basis, coef)
        else:
            drift = np.zeros(n)
        r_cable = dist - off - drift - d.L_mm
        nrm, c, dn1, dn2 = self._normals(x)
        j = self.plane_index
        nj = nrm[j]
        contact = p - d.D_mm[:, None] * z
        r_plane = np.einsum("ij,ij->i", nj, contact) - c[j]
        free_dh = self.free[:N_KIN]
        r_prior = (x[:N_KIN] - self.x_nominal_dh)[free_dh]
        r_dp = x[self.i_drift:self.i_drift + K * len(self.plane_labels)]
        parts = [r_cable] + ([r_plane] if cfg.use_plane else [])
        if self.n_points:
            R, dR = self._base_rotation(x)
            tb = x[self.i_base + 3: self.i_base + 6]
            pp = p[self.point_idx]
            parts.append((pp @ R.T + tb - self.point_meas).reshape(-1))
        r = np.concatenate(parts + [r_prior, r_dp])
        if not jac:
            return (self._whiten_into(r, None)[0], None) if scaled else (r, None)
        assert Jp_ is not None and Jz_ is not None
        Jp, Jz = Jp_, Jz_
        J = np.zeros((self.n_rows, P))
        rows = np.arange(n)
        # cable block
        # fk_jacobian's arrays are (N, 3, 30) views of (30, 3, N) blocks: contract in that order (3x faster)
        Jpb, Jzb = Jp.transpose(2, 1, 0), Jz.transpose(2, 1, 0)
        J[rows, :N_KIN] = np.einsum("kin,in->nk", Jpb, np.ascontiguousarray(u.T))
        J[rows[:, None], ia[:, None] + np.arange(3)] = -u
        J[rows, ia + 3] = -1.0
        if K:
            cols = self.i_drift + K * self.plane_index[:, None] + np.arange(K)
            J[rows[:, None], cols] = -self.drift_basis
        if cfg.use_plane:
            pr = n + rows
            njT = np.ascontiguousarray(nj.T)
            J[pr, :N_KIN] = np.einsum("kin,in->nk", Jpb, njT) - d.D_mm[:, None] * np.einsum("kin,in->nk", Jzb, njT)
            ip = self.i_plane + 3 * j
            J[pr, ip] = np.einsum("ij,ij->i", dn1[j], contact)
            J[pr, ip + 1] = np.einsum("ij,ij->i", dn2[j], contact)
            J[pr, ip + 2] = -1.0
        if self.n_points:
            sp = self.blocks["point"]
            pp = p[self.point_idx]
            Jpt = np.zeros((self.n_points, 3, P))
            Jpt[:, :, :N_KIN] = np.einsum("ij,njk->nik", R, Jp[self.point_idx])
            for k in range(3):
                Jpt[:, :, self.i_base + k] = pp @ dR[k].T
            Jpt[:, :, self.i_base + 3: self.i_base + 6] = np.eye(3)
            J[sp] = Jpt.reshape(-1, P)
        sl = self.blocks["prior"]
        J[np.arange(sl.start, sl.stop), np.flatnonzero(free_dh)] = 1.0
        sl = self.blocks["drift_prior"]
        J[np.arange(sl.start, sl.stop), self.i_drift + np.arange(sl.stop - sl.start)] = 1.0
        if not scaled:
            return r, J
        return self._whiten_into(r, J)  # r and J are this call's own arrays

