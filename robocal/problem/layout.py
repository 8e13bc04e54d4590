"""The parameter layout of a problem: names, units and block starts of the full vector, the free mask, box bounds,
prior σ, the row layout of the residual blocks, and the charts that turn set-up parameters into geometry (plane
normals, tracker base rotation, the readable :class:`SetupState`).

Full vector ``x`` (natural units deg / mm), in this order:

- the 30 kinematic parameters: the 24 DH ones (``alpha1`` … ``theta6``) and the six tilts ``beta1`` … ``beta6``
  (deg; free only where two consecutive joint axes are nominally parallel, see RobotModel.parallel_links);
- per anchor group g: ``anchor[g].x|y|z`` (mm) and ``cable_offset[g]`` (mm);
- per plane j: ``plane[j].t1``, ``plane[j].t2`` (deg, tilt of the normal about a fixed reference normal
  n0_j in its tangent basis: n = normalize(n0 + t1·e1 + t2·e2) with t in rad) and ``plane[j].offset`` (mm);
  two angles and an offset: a plane has three degrees of freedom, so no redundancy;
- per plane j and order k = 1..K: ``drift[j].k`` (mm), the Legendre coefficients of a cable-length drift
  along the recording (sample order scaled to [-1, 1]); K = 0 means no drift term;
- with tracker points: ``base.rx|ry|rz`` (deg, about R0) and ``base.x|y|z`` (mm), robot base in the tracker frame.

Rows: ``cable`` (N), ``plane`` (N, with plane constraints), ``point`` (3 per tracker point), ``prior`` (one per free
kinematic parameter), ``drift_prior`` (one per drift coefficient).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..data import Dataset
from ..geometry import drift_basis, scaled_order
from ..kinematics import DEG, KIN_NAMES, KIN_UNITS, N_DH, N_KIN, RobotModel
from .config import SHARED, ProblemConfig, SetupState

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class ProblemLayout:
    """The state every part of a :class:`~robocal.problem.CalibrationProblem` shares (declared here, set by its
    constructor) and the layout built from it."""

    data: Dataset
    robot: RobotModel
    tool_T: FloatArray | None
    config: ProblemConfig
    # samples: recording (plane) and anchor group of each, drift order scaled to [-1, 1] and its basis (N, K)
    plane_labels: tuple[str, ...]
    n_samples: int
    plane_index: NDArray[np.int64]
    groups: tuple[tuple[str, ...], ...]
    group_names: tuple[str, ...]
    group_index: NDArray[np.int64]
    order_span: dict[str, tuple[float, float]]
    s: FloatArray
    drift_basis: FloatArray
    # tracker points: sample index of each measured point (n_points,) and the point (n_points, 3) mm
    point_idx: NDArray[np.int64]
    point_meas: FloatArray
    n_points: int
    # parameters: names, units, block starts, the kinematic ones of the model, start, nominal, free mask, bounds
    names: tuple[str, ...]
    units: tuple[str, ...]
    n_params: int
    i_anchor: int
    i_plane: int
    i_drift: int
    i_base: int
    is_dh: BoolArray
    x0: FloatArray
    x_nominal_dh: FloatArray
    free: BoolArray
    lower: FloatArray
    upper: FloatArray
    prior_mult: FloatArray  # prior variance multiples (a parameter absorbing a fixed twin)
    prior_sigma: FloatArray
    # charts of the set-up parameters: plane reference normals and tangent bases (P, 3), tracker base rotation
    n0: FloatArray
    e1: FloatArray
    e2: FloatArray
    R0: FloatArray
    # rows: block slices, count, data rows (cable, plane, point)
    blocks: dict[str, slice]
    n_rows: int
    data_rows: int

    def _lay_out_parameters(self, data: Dataset, robot: RobotModel, config: ProblemConfig,
                            order_span: dict[str, tuple[float, float]] | None) -> None:
        """Samples, anchor groups, parameter names/units/block starts, the model's kinematic mask, drift basis."""
        self.data = data
        self.robot = robot
        self.tool_T = robot.tool_transform() if robot.has_tool else None
        self.config = config
        cfg = self.config
        if len(data) == 0:
            raise ValueError("no samples to calibrate")
        self.plane_labels = data.planes
        self.n_samples = len(data)
        u, inv = np.unique(np.asarray(data.plane).astype(str), return_inverse=True)
        self.plane_index = np.array([self.plane_labels.index(str(v)) for v in u])[inv.reshape(-1)]
        if cfg.anchor == "shared":
            self.groups = (self.plane_labels,)
            self.group_names = (SHARED,)
            self.group_index = np.zeros(self.n_samples, dtype=int)
        else:
            self.groups = tuple((p,) for p in self.plane_labels)
            self.group_names = self.plane_labels
            self.group_index = self.plane_index.copy()
        ng, npl, K = len(self.groups), len(self.plane_labels), cfg.drift_order

        names: list[str] = list(KIN_NAMES)
        units: list[str] = list(KIN_UNITS)
        for g in self.group_names:
            names += [f"anchor[{g}].x", f"anchor[{g}].y", f"anchor[{g}].z", f"cable_offset[{g}]"]
            units += ["mm"] * 4
        for pl in self.plane_labels:
            names += [f"plane[{pl}].t1", f"plane[{pl}].t2", f"plane[{pl}].offset"]
            units += ["deg", "deg", "mm"]
        for pl in self.plane_labels:
            for k in range(1, K + 1):
                names.append(f"drift[{pl}].{k}")
                units.append("mm")
        # 3D points (laser tracker): columns x, y, z (mm, tracker frame) where measured
        pts = np.full((self.n_samples, 3), np.nan)
        if all(c in data.extra for c in ("x", "y", "z")):
            try:
                pts = np.column_stack([np.asarray(data.extra[c], dtype=float) for c in ("x", "y", "z")])
            except (TypeError, ValueError):
                pts = np.full((self.n_samples, 3), np.nan)
        pmask = np.all(np.isfinite(pts), axis=1)
        self.point_idx = np.flatnonzero(pmask) if pmask.sum() >= 3 else np.zeros(0, dtype=int)
        self.point_meas = pts[self.point_idx]
        self.n_points = int(self.point_idx.size)
        if self.n_points:
            names += ["base.rx", "base.ry", "base.rz", "base.x", "base.y", "base.z"]
            units += ["deg", "deg", "deg", "mm", "mm", "mm"]
        self.names = tuple(names)
        self.units = tuple(units)
        self.n_params = len(names)
        self.i_anchor = N_KIN
        self.i_plane = N_KIN + 4 * ng
        self.i_drift = self.i_plane + 3 * npl
        self.i_base = self.i_drift + K * npl
        # the kinematic parameters of the model: the 24 DH ones and the tilts of the parallel joint pairs (the other
        # tilts are not part of it: standard DH already spans what they would do, and they stay at nominal)
        self.is_dh = np.zeros(self.n_params, dtype=bool)
        self.is_dh[:N_DH] = True
        if cfg.tilts:
            self.is_dh[[N_DH + i for i in robot.parallel_links()]] = True

        # sample order scaled to [-1, 1] per recording (plane), for the drift basis
        self.order_span = {}
        s = np.zeros(self.n_samples)
        for j, pl in enumerate(self.plane_labels):
            sel = self.plane_index == j
            o = data.order[sel]
            lo, hi = order_span[pl] if order_span and pl in order_span else (float(o.min()), float(o.max()))
            self.order_span[pl] = (lo, hi)
            s[sel] = scaled_order(o, lo, hi)
        self.s = s
        self.drift_basis = drift_basis(s, K)  # (N, K)

    def _lay_out_free_and_rows(self) -> None:
        """Free mask, box bounds and prior σ from the configuration; the row layout of the blocks."""
        cfg, robot = self.config, self.robot
        npl, K = len(self.plane_labels), cfg.drift_order
        free = np.ones(self.n_params, dtype=bool)
        free[:N_KIN] = self.is_dh[:N_KIN]
        if cfg.dh_free is not None:
            mask = np.asarray(cfg.dh_free, dtype=bool)
            if mask.shape not in ((N_DH,), (N_KIN,)):
                raise ValueError(f"dh_free: expected {N_DH} or {N_KIN} values, got {mask.size}")
            free[:N_KIN] = False
            free[:mask.size] = mask
        if not cfg.use_plane:
            free[self.i_plane: self.i_drift] = False
        self.free = free
        lower = np.full(self.n_params, -np.inf)
        upper = np.full(self.n_params, np.inf)
        bound = np.where(np.array([u == "deg" for u in KIN_UNITS]), cfg.bound_ang_deg, cfg.bound_len_mm)
        lower[:N_KIN] = robot.kin_params - bound
        upper[:N_KIN] = robot.kin_params + bound
        self.lower = lower
        self.upper = upper
        self.prior_mult = np.ones(N_KIN)  # prior variance multiples (a parameter absorbing a fixed twin)
        self.prior_sigma = self._prior_base(cfg.prior_len_mm, cfg.prior_ang_deg)

        # row layout
        n = self.n_samples
        n_prior = int(free[:N_KIN].sum())
        n_dp = npl * K
        self.blocks = {"cable": slice(0, n)}
        off = n
        if cfg.use_plane:
            self.blocks["plane"] = slice(off, off + n)
            off += n
        if self.n_points:
            self.blocks["point"] = slice(off, off + 3 * self.n_points)
            off += 3 * self.n_points
        self.blocks["prior"] = slice(off, off + n_prior)
        off += n_prior
        self.blocks["drift_prior"] = slice(off, off + n_dp)
        off += n_dp
        self.n_rows = off
        self.data_rows = off - n_prior - n_dp

    def _prior_base(self, len_mm: float, ang_deg: float) -> FloatArray:
        """Prior σ per kinematic parameter (30,): ``len_mm`` on the DH lengths, ``ang_deg`` on the DH angles, the
        configuration's prior_tilt_deg on the tilts."""
        base = np.where(np.array([u == "deg" for u in KIN_UNITS]), float(ang_deg), float(len_mm))
        base[N_DH:N_KIN] = self.config.prior_tilt_deg
        return base


    def row_sample(self) -> NDArray[np.int64]:
        """Sample index (N) of every data row (cable, plane and point rows)."""
        n = self.n_samples
        parts = [np.arange(n)] + ([np.arange(n)] if self.config.use_plane else [])
        if self.n_points:
            parts.append(np.repeat(self.point_idx, 3))
        return np.concatenate(parts).astype(np.int64)


    def robot_of(self, x: FloatArray) -> RobotModel:
        return self.robot.with_params(x[:N_KIN], name=self.robot.name)

    def _normals(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Plane normals (P,3), offsets (P,), and dn/dt1, dn/dt2 (P,3) per degree."""
        npl = len(self.plane_labels)
        t = x[self.i_plane: self.i_plane + 3 * npl].reshape(npl, 3)
        t1 = (t[:, 0] * DEG)[:, None]
        t2 = (t[:, 1] * DEG)[:, None]
        v = self.n0 + t1 * self.e1 + t2 * self.e2
        nv = np.linalg.norm(v, axis=1, keepdims=True)
        n = v / nv
        # d(v/|v|)/dv = (I − n nᵀ)/|v|
        dn1 = (self.e1 - n * np.sum(n * self.e1, axis=1, keepdims=True)) / nv * DEG
        dn2 = (self.e2 - n * np.sum(n * self.e2, axis=1, keepdims=True)) / nv * DEG
        return n, t[:, 2], dn1, dn2

    def plane_normals(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Plane normals (P,3), offsets (P,) mm, and dn/dt1, dn/dt2 (P,3) per degree of the tilt chart at ``x``."""
        return self._normals(x)

    def setup_of(self, x: FloatArray) -> SetupState:
        """Anchors, planes and drift in the RESULT.json layout."""
        anchors = []
        for gi, grp in enumerate(self.groups):
            a = x[self.i_anchor + 4 * gi: self.i_anchor + 4 * gi + 4]
            anchors.append({"planes": list(grp), "position_mm": [float(v) for v in a[:3]], "cable_offset_mm": float(a[3])})
        n, c, _, _ = self._normals(x)
        planes = [
            {"label": pl, "normal": [float(v) for v in n[j]], "offset_mm": float(c[j])}
            for j, pl in enumerate(self.plane_labels)
        ]
        K = self.config.drift_order
        drift = {
            pl: [float(v) for v in x[self.i_drift + K * j: self.i_drift + K * (j + 1)]]
            for j, pl in enumerate(self.plane_labels)
        } if K else {}
        base = None
        if self.n_points:
            R, _ = self._base_rotation(x)
            base = {"rotation": [[float(v) for v in row] for row in R],
                    "translation_mm": [float(v) for v in x[self.i_base + 3: self.i_base + 6]],
                    "meaning": "tracker point = rotation · robot-base point + translation"}
        return SetupState(tuple(anchors), tuple(planes), drift, base)

    def _base_rotation(self, x: FloatArray) -> tuple[FloatArray, list[FloatArray]]:
        """R = R0·Rz(γ)·Ry(β)·Rx(α) (angles base.rx/ry/rz in deg) and dR/dα, dR/dβ, dR/dγ per degree."""
        a, b, c = x[self.i_base: self.i_base + 3] * DEG
        ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
        Rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
        Ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
        Rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
        dRx = np.array([[0, 0, 0], [0, -sa, -ca], [0, ca, -sa]])
        dRy = np.array([[-sb, 0, cb], [0, 0, 0], [-cb, 0, -sb]])
        dRz = np.array([[-sc, -cc, 0], [cc, -sc, 0], [0, 0, 0]])
        R0 = self.R0
        R = R0 @ Rz @ Ry @ Rx
        dR = [R0 @ Rz @ Ry @ dRx * DEG, R0 @ Rz @ dRy @ Rx * DEG, R0 @ dRz @ Ry @ Rx * DEG]
        return np.asarray(R, dtype=float), [np.asarray(m, dtype=float) for m in dR]
