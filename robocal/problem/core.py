"""The :class:`CalibrationProblem` class: its constructor (layout, set-up start from linear fits, free mask and
rows, noise model) and the mapping of a solution onto other samples or another problem of the same data."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..data import Dataset
from ..geometry import tangent_basis
from ..kinematics import N_KIN, RobotModel
from .config import SHARED, ProblemConfig
from .copies import ProblemCopies
from .fkcache import _FK
from .initial import fit_anchor_linear, fit_plane_svd

FloatArray = NDArray[np.float64]


class CalibrationProblem(ProblemCopies):
    """Residuals and Jacobian for one data set under one :class:`ProblemConfig`.

    ``x0`` is the nominal robot with linearly initialised set-up parameters; ``free`` marks the parameters
    solvers may change; ``lower``/``upper`` are box bounds (natural units).
    """

    def __init__(self, data: Dataset, robot: RobotModel, config: ProblemConfig | None = None,
                 plane_refs: dict[str, FloatArray] | None = None,
                 order_span: dict[str, tuple[float, float]] | None = None,
                 base_ref: FloatArray | None = None) -> None:
        self._lay_out_parameters(data, robot, config or ProblemConfig(), order_span)
        self._start_setup(plane_refs, base_ref)
        self._lay_out_free_and_rows()
        cfg, x0 = self.config, self.x0
        # noise model: per-row σ from the stated sensor noise and repeatability, gains at the nominal robot
        self.gain_c, self.gain_p = self.joint_gains(x0)
        self.noise = (cfg.sigma_L_mm, cfg.sigma_D_mm, np.asarray(cfg.sigma_q_deg))
        self.row_sigma = np.zeros(0)
        self._set_noise(*self.noise)
        self.row_weight = np.ones(self.data_rows)  # robust (IRLS) weights of the data rows
        self.row_out = np.zeros(self.data_rows, dtype=bool)  # readings left out (weight 0 always)

    def _start_setup(self, plane_refs: dict[str, FloatArray] | None, base_ref: FloatArray | None) -> None:
        """``x0``: the nominal robot with the set-up from linear fits (anchors, plane offsets, tracker base) at its
        TCPs; the plane reference normals n0, e1, e2 and the tracker base rotation R0."""
        data, robot, npl = self.data, self.robot, len(self.plane_labels)
        # initial set-up from the nominal robot, linear fits
        # fk_jacobian's numbers (a cached entry with a Jacobian is one): the model choice builds many problems on
        # the same samples and nominal robot
        p, z, _, _ = _FK.get(robot, data.q_deg, self.tool_T, jac=True)
        x0 = np.zeros(self.n_params)
        x0[:N_KIN] = robot.kin_params
        for gi, grp in enumerate(self.groups):
            sel = np.isin(data.plane, grp)
            a, o = fit_anchor_linear(p[sel], data.L_mm[sel])
            x0[self.i_anchor + 4 * gi: self.i_anchor + 4 * gi + 3] = a
            x0[self.i_anchor + 4 * gi + 3] = o
        self.n0 = np.zeros((npl, 3))
        self.e1 = np.zeros((npl, 3))
        self.e2 = np.zeros((npl, 3))
        contact = p - data.D_mm[:, None] * z
        for j, pl in enumerate(self.plane_labels):
            sel = self.plane_index == j
            if plane_refs and pl in plane_refs:
                n0 = np.asarray(plane_refs[pl], dtype=float)
                n0 = n0 / np.linalg.norm(n0)
            else:
                pts = contact[sel]
                if pts.shape[0] >= 3:
                    n0, _ = fit_plane_svd(pts, up_hint=-z[sel].mean(axis=0))
                else:
                    n0 = -z[sel].mean(axis=0)
                    n0 /= np.linalg.norm(n0)
            self.n0[j] = n0
            self.e1[j], self.e2[j] = tangent_basis(n0)
            x0[self.i_plane + 3 * j + 2] = float(np.mean(contact[sel] @ n0))
        self.R0 = np.eye(3)
        if self.n_points:
            # tracker frame ≈ R0·base + t0 (Kabsch on the nominal TCPs); the solver refines small angles about R0
            pn = p[self.point_idx]
            if base_ref is not None:
                self.R0 = np.asarray(base_ref, dtype=float)
            else:
                cp, cm = pn.mean(axis=0), self.point_meas.mean(axis=0)
                U, _, Vt = np.linalg.svd((pn - cp).T @ (self.point_meas - cm))
                dfix = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))])
                self.R0 = Vt.T @ dfix @ U.T
            x0[self.i_base + 3: self.i_base + 6] = (self.point_meas - pn @ self.R0.T).mean(axis=0)
        self.x0 = x0
        self.x_nominal_dh = robot.kin_params.copy()

    def sample_residuals(self, x: FloatArray, data: Dataset | None = None) -> tuple[FloatArray, FloatArray]:
        """Unweighted cable and plane residuals (mm) per sample, (L_hat − L, Φ) (the predicted readings themselves are
        :func:`robocal.predict.predict_arrays`'s); ``data`` defaults to own."""
        if data is None:
            return self._own_sample_residuals(x)
        other, y = self.for_data(data, x)
        return other.sample_residuals(y)

    def for_data(self, data: Dataset, x: FloatArray) -> tuple[CalibrationProblem, FloatArray]:
        """The same model on other samples (held-out rows): a problem with this one's configuration, plane
        references, drift spans and noise levels, and ``x`` mapped onto it."""
        missing = set(data.planes) - set(self.plane_labels)
        if missing:
            raise ValueError(f"planes not in the calibration data: {', '.join(sorted(missing))}")
        other = CalibrationProblem(data, self.robot, self.config,
                                   plane_refs={pl: self.n0[j] for j, pl in enumerate(self.plane_labels)},
                                   order_span=self.order_span, base_ref=self.R0)
        y = self.transfer(x, other)
        return other.with_noise(*self.noise, x=y), y

    def cable_z(self, x: FloatArray) -> FloatArray:
        """Standardised cable residual (N,): (L_hat − L) / √(σ_L² + joint variance), the marginal σ of each sample."""
        rc, _ = self.sample_residuals(x)
        vc, _, _ = self.joint_variance(self.noise[2])
        return np.asarray(rc / np.sqrt(self.noise[0] ** 2 + vc), dtype=float)

    def transfer_by_name(self, x: FloatArray, other: CalibrationProblem) -> FloatArray:
        """A start point for ``other`` (another anchor grouping or drift order of the same data) from a solution of
        this problem: every parameter ``other`` shares by name is copied; a per-plane anchor takes the shared one, a
        shared anchor the mean of the per-plane ones; the rest keep ``other``'s initial values."""
        y = other.x0.copy()
        pos = {nm: i for i, nm in enumerate(self.names)}
        for i, nm in enumerate(other.names):
            src = pos.get(nm)
            if src is None and nm.startswith(("anchor[", "cable_offset[")):
                head, tail = nm[: nm.index("[") + 1], nm[nm.index("]"):]
                src = pos.get(head + SHARED + tail)
                if src is None:  # a shared anchor from per-plane ones: their mean
                    each = [j for j, m in enumerate(self.names) if m.startswith(head) and m.endswith(tail)]
                    if each:
                        y[i] = float(np.mean(x[each]))
                        continue
            if src is not None:
                y[i] = x[src]
        return y

    def transfer(self, x: FloatArray, other: CalibrationProblem) -> FloatArray:
        """Map a solution onto ``other`` (same config, possibly a subset of planes/groups)."""
        y = other.x0.copy()
        y[:N_KIN] = x[:N_KIN]
        K = self.config.drift_order
        for gi, g in enumerate(other.group_names):
            src = self.group_names.index(g) if g in self.group_names else None
            if src is None:
                raise ValueError(f"anchor group {g} not in the calibration data")
            y[other.i_anchor + 4 * gi: other.i_anchor + 4 * gi + 4] = x[self.i_anchor + 4 * src: self.i_anchor + 4 * src + 4]
        for j, pl in enumerate(other.plane_labels):
            src = self.plane_labels.index(pl)
            y[other.i_plane + 3 * j: other.i_plane + 3 * j + 3] = x[self.i_plane + 3 * src: self.i_plane + 3 * src + 3]
            y[other.i_drift + K * j: other.i_drift + K * (j + 1)] = x[self.i_drift + K * src: self.i_drift + K * (src + 1)]
        if self.n_points and other.n_points:
            y[other.i_base: other.i_base + 6] = x[self.i_base: self.i_base + 6]
        return y
