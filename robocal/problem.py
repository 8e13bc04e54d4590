"""The calibration problem: named, packed parameters and weighted residual blocks with an analytic Jacobian.

(One module over 500 lines on purpose: it is one state object — the parameter layout, the residual rows, their
Jacobian and their weighting share every index — and splitting it would scatter that layout over files.)

Parameters (full vector ``x``, natural units deg / mm), in this order:

- the 30 kinematic parameters: the 24 DH ones (``alpha1`` … ``theta6``) and the six tilts ``beta1`` … ``beta6``
  (deg; free only where two consecutive joint axes are nominally parallel, see RobotModel.parallel_links);
- per anchor group g: ``anchor[g].x|y|z`` (mm) and ``cable_offset[g]`` (mm);
- per plane j: ``plane[j].t1``, ``plane[j].t2`` (deg, tilt of the normal about a fixed reference normal
  n0_j in its tangent basis: n = normalize(n0 + t1·e1 + t2·e2) with t in rad) and ``plane[j].offset`` (mm);
  two angles and an offset: a plane has three degrees of freedom, so no redundancy;
- per plane j and order k = 1..K: ``drift[j].k`` (mm), the Legendre coefficients of a cable-length drift
  along the recording (sample order scaled to [-1, 1]); K = 0 means no drift term.

Residual blocks (rows):

- ``cable`` (N): (‖TCP − anchor_g‖ − cable_offset_g − drift_j(s) − L) / σ_c,i;
- ``plane`` (N): Φ = n_j·(TCP − D·z_tool) − c_j, divided by σ_p,i;
- ``prior`` (one per free DH parameter): (x − x_nominal) / σ_prior — keeps the kinematics physically
  plausible where the data say little;
- ``drift_prior`` (one per drift coefficient): coefficient / σ_drift.

Noise model (per-sample effective variance): the joint readings carry the robot's repeatability σ_q (deg per
joint), which reaches both residuals through their joint Jacobians g = ∂r/∂q, so sample i's rows are divided by
σ_c,i = √(σ_L² + Σ_j (g_c,ij σ_q,j)²) and σ_p,i = √(σ_D² + Σ_j (g_p,ij σ_q,j)²), with g evaluated at the
problem's noise reference (the nominal robot unless :meth:`CalibrationProblem.with_noise` moved it). The
same joint error moves both readings, so the two residuals of a sample are correlated (covariance
c_i = Σ_j g_c,ij g_p,ij σ_q,j²); the cable row is whitened conditionally on the plane row: it becomes
(r_c − β_i r_p) / σ_c|p,i with β_i = c_i / σ_p,i² and σ_c|p,i² = σ_c,i² − c_i²/σ_p,i², so the plane rows stay the
pure constraint Φ/σ_p (what AMPC's multipliers act on) while the pair is exactly whitened.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .geometry import drift_basis, scaled_order, tangent_basis
from .kinematics import DEG, DH_THETA, KIN_NAMES, KIN_UNITS, N_DH, N_KIN, RobotModel, fk_batch, fk_jacobian
from .metrics import GLITCH_SIGMA, within_robust

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SHARED = "shared"



class _FkCache(threading.local):
    """The last few forward-kinematics evaluations of this thread, by (joint data, DH vector, tool).

    Fits re-evaluate the same kinematics often: a set-up-only fit keeps the DH at nominal (every iteration has
    the same FK), LM evaluates the Jacobian at the point whose residual it just computed, and the model choice
    refits candidates that share kinematics. Keys hash the joint data's bytes (and the entry keeps a copy to
    compare with), so a reused or modified array can never return stale numbers.
    """

    SIZE = 8

    def __init__(self) -> None:
        self.entries: OrderedDict[tuple[int, bytes, bytes], tuple[FloatArray, FloatArray, FloatArray,
                                                                  FloatArray | None, FloatArray | None]] = OrderedDict()

    def get(self, robot: RobotModel, q_deg: FloatArray, tool_T: FloatArray | None,
            jac: bool) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
        """TCP p (N, 3), tool axis z (N, 3) and, with ``jac``, their kinematic Jacobians (N, 3, 30) for ``robot``
        at q."""
        dh = robot.kin_params
        base_T = robot.base_transform() if robot.has_base else None
        key = (hash(q_deg.tobytes()), dh.tobytes() + (b"" if base_T is None else base_T.tobytes()),
               b"" if tool_T is None else tool_T.tobytes())
        e = self.entries.get(key)
        if e is not None and (not jac or e[3] is not None) and np.array_equal(e[0], q_deg):
            self.entries.move_to_end(key)
            return e[1], e[2], e[3], e[4]
        if jac:
            p, z, Jp, Jz = fk_jacobian(robot, q_deg)
        else:  # residual only: the vectorised FK without the DH Jacobian (same numbers, several times faster)
            pb, zb = fk_batch(dh[None, :], q_deg, tool_T, base_T)
            p, z, Jp, Jz = pb[0], zb[0], None, None
        for a in (p, z, Jp, Jz):
            if a is not None:
                a.flags.writeable = False  # shared between callers: read-only
        self.entries[key] = (q_deg.copy(), p, z, Jp, Jz)
        while len(self.entries) > self.SIZE:
            self.entries.popitem(last=False)
        return p, z, Jp, Jz


_FK = _FkCache()

@dataclass(frozen=True)
class ProblemConfig:
    """Modelling choices (documented defaults).

    σ_L, σ_D: stated sensor noise (mm), the floor of the estimated variance components; σ_q: repeatability per
    joint (deg). Priors toward nominal: σ 2 mm on lengths, 0.5° on
    angles (a manufacturing tolerance: weak against good data, decisive where the data say nothing). Plausibility bounds |Δa|, |Δd| ≤ 5 mm, |Δα|, |Δθ| ≤ 2° are hard box bounds for every solver.
    """

    anchor: str = "per-plane"  # "shared" | "per-plane"
    sigma_L_mm: float = 0.02
    sigma_D_mm: float = 0.005
    prior_len_mm: float = 2.0
    prior_ang_deg: float = 0.5
    bound_len_mm: float = 5.0
    bound_ang_deg: float = 2.0
    use_plane: bool = True
    drift_order: int = 0
    sigma_drift_mm: float = 1.0
    sigma_P_mm: float = 0.05  # 3D point (laser tracker) noise per coordinate
    sigma_q_deg: float | tuple[float, ...] = 0.001  # robot repeatability per joint (deg), one value or six
    # None: the 24 DH parameters and the tilts β of the parallel joint pairs (identifiability decides later); 24
    # values: those DH parameters, every β fixed (standard DH); 30 values: KIN_NAMES order
    dh_free: tuple[bool, ...] | None = None
    auto_weights: bool = True  # variance components (σ_L, σ_D, σ_q scale) estimated on the final fit
    tilts: bool = True  # Hayati's β at the parallel joint pairs (False: the paper's standard DH, 24 parameters)
    # prior σ of a tilt (deg): its own, not the DH angles' (the empirical-Bayes spread of the DH deviations says
    # nothing about how far a real pair is from parallel, and shrank a true 0.2° tilt by a quarter)
    prior_tilt_deg: float = 0.5

    def __post_init__(self) -> None:
        if self.anchor not in ("shared", "per-plane"):
            raise ValueError(f"anchor must be 'shared' or 'per-plane', got {self.anchor!r}")
        for name in ("sigma_L_mm", "sigma_D_mm", "prior_len_mm", "prior_ang_deg", "bound_len_mm", "bound_ang_deg",
                     "prior_tilt_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        sq = self.sigma_q_deg
        vals = (float(sq),) * 6 if isinstance(sq, (int, float)) else tuple(float(v) for v in sq)
        if len(vals) != 6 or not all(np.isfinite(v) and v >= 0 for v in vals):
            raise ValueError(f"sigma_q_deg must be one value or six values >= 0 (deg), got {sq!r}")
        object.__setattr__(self, "sigma_q_deg", vals)
        if self.drift_order < 0 or self.drift_order > 8:
            raise ValueError(f"drift_order must be between 0 and 8, got {self.drift_order}")


@dataclass(frozen=True)
class SetupState:
    """The sensor set-up part of a solution, readable by humans."""

    anchors: tuple[dict[str, Any], ...]
    planes: tuple[dict[str, Any], ...]
    drift: dict[str, list[float]] = field(default_factory=dict)
    base: dict[str, Any] | None = None  # tracker-frame base transform when 3D points were measured


def fit_anchor_linear(p: FloatArray, L: FloatArray) -> tuple[FloatArray, float]:
    """Closed-form anchor and cable offset from ‖p − a‖ = L + o (linearised: ‖p‖² − L² = 2p·a + 2Lo + k)."""
    A = np.column_stack([2 * p, 2 * L, np.ones_like(L)])
    b = np.einsum("ij,ij->i", p, p) - L**2
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    return sol[:3], float(sol[3])


def fit_plane_svd(pts: FloatArray, up_hint: FloatArray | None = None) -> tuple[FloatArray, float]:
    """Least-squares plane through points (N,3): unit normal (sign towards ``up_hint``) and offset c = n·x."""
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    n = vt[-1]
    if up_hint is not None and n @ up_hint < 0:
        n = -n
    return n, float(n @ centre)


class CalibrationProblem:
    """Residuals and Jacobian for one data set under one :class:`ProblemConfig`.

    ``x0`` is the nominal robot with linearly initialised set-up parameters; ``free`` marks the parameters
    solvers may change; ``lower``/``upper`` are box bounds (natural units).
    """

    def __init__(self, data: Dataset, robot: RobotModel, config: ProblemConfig | None = None,
                 plane_refs: dict[str, FloatArray] | None = None,
                 order_span: dict[str, tuple[float, float]] | None = None,
                 base_ref: FloatArray | None = None) -> None:
        self.data = data
        self.robot = robot
        self.tool_T: FloatArray | None = robot.tool_transform() if robot.has_tool else None
        self.config = config or ProblemConfig()
        cfg = self.config
        if len(data) == 0:
            raise ValueError("no samples to calibrate")
        self.plane_labels: tuple[str, ...] = data.planes
        self.n_samples = len(data)
        u, inv = np.unique(np.asarray(data.plane).astype(str), return_inverse=True)
        self.plane_index = np.array([self.plane_labels.index(str(v)) for v in u])[inv.reshape(-1)]
        if cfg.anchor == "shared":
            self.groups: tuple[tuple[str, ...], ...] = (self.plane_labels,)
            self.group_names: tuple[str, ...] = (SHARED,)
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
        self.names: tuple[str, ...] = tuple(names)
        self.units: tuple[str, ...] = tuple(units)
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
        self.order_span: dict[str, tuple[float, float]] = {}
        s = np.zeros(self.n_samples)
        for j, pl in enumerate(self.plane_labels):
            sel = self.plane_index == j
            o = data.order[sel]
            lo, hi = order_span[pl] if order_span and pl in order_span else (float(o.min()), float(o.max()))
            self.order_span[pl] = (lo, hi)
            s[sel] = scaled_order(o, lo, hi)
        self.s = s
        self.drift_basis = drift_basis(s, K)  # (N, K)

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
        self.free: BoolArray = free
        lower = np.full(self.n_params, -np.inf)
        upper = np.full(self.n_params, np.inf)
        bound = np.where(np.array([u == "deg" for u in KIN_UNITS]), cfg.bound_ang_deg, cfg.bound_len_mm)
        lower[:N_KIN] = robot.kin_params - bound
        upper[:N_KIN] = robot.kin_params + bound
        self.lower: FloatArray = lower
        self.upper: FloatArray = upper
        self.prior_mult: FloatArray = np.ones(N_KIN)  # prior variance multiples (a parameter absorbing a fixed twin)
        self.prior_sigma = self._prior_base(cfg.prior_len_mm, cfg.prior_ang_deg)

        # row layout
        n = self.n_samples
        n_prior = int(free[:N_KIN].sum())
        n_dp = npl * K
        self.blocks: dict[str, slice] = {"cable": slice(0, n)}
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

        # noise model: per-row σ from the stated sensor noise and repeatability, gains at the nominal robot
        self.gain_c, self.gain_p = self.joint_gains(x0)
        self.noise: tuple[float, float, FloatArray] = (cfg.sigma_L_mm, cfg.sigma_D_mm, np.asarray(cfg.sigma_q_deg))
        self.row_sigma: FloatArray = np.zeros(0)
        self._set_noise(*self.noise)
        self.row_weight: FloatArray = np.ones(self.data_rows)  # robust (IRLS) weights of the data rows
        self.row_out: NDArray[np.bool_] = np.zeros(self.data_rows, dtype=bool)  # readings left out (weight 0 always)

    # ----------------------------------------------------------------- noise model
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
            self.cross: FloatArray = C[:, 0, 1] / C[:, 1, 1]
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

    def with_noise(self, sigma_L: float, sigma_D: float, sigma_q: Any, x: FloatArray | None = None) -> CalibrationProblem:
        """Same problem with other noise levels (mm, mm, deg per joint); ``x`` moves the point where the joint
        gains are evaluated (default: keep it)."""
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        sq = np.broadcast_to(np.asarray(sigma_q, dtype=float), (6,)).copy()
        if x is not None:
            other.gain_c, other.gain_p = self.joint_gains(x)
        other._set_noise(float(sigma_L), float(sigma_D), sq)
        return other

    def with_prior(self, prior_len_mm: float, prior_ang_deg: float) -> CalibrationProblem:
        """Same problem with another DH prior spread (σ of the lengths in mm, of the angles in deg)."""
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        other.config = replace(self.config, prior_len_mm=float(prior_len_mm), prior_ang_deg=float(prior_ang_deg))
        other.prior_sigma = other._prior_base(float(prior_len_mm), float(prior_ang_deg)) * np.sqrt(self.prior_mult)
        return other

    def with_prior_multiples(self, mult: FloatArray) -> CalibrationProblem:
        """Same problem with the prior variance of each DH parameter multiplied by ``mult`` (30,): a parameter that
        absorbs the error of an exactly dependent one held at nominal (d2 for d3 on parallel joints) carries the
        spread of both."""
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        other.prior_mult = np.asarray(mult, dtype=float).copy()
        base = self._prior_base(self.config.prior_len_mm, self.config.prior_ang_deg)
        other.prior_sigma = base * np.sqrt(other.prior_mult)
        return other

    def _prior_base(self, len_mm: float, ang_deg: float) -> FloatArray:
        """Prior σ per kinematic parameter (30,): ``len_mm`` on the DH lengths, ``ang_deg`` on the DH angles, the
        configuration's prior_tilt_deg on the tilts."""
        base = np.where(np.array([u == "deg" for u in KIN_UNITS]), float(ang_deg), float(len_mm))
        base[N_DH:N_KIN] = self.config.prior_tilt_deg
        return base

    def decorrelated(self) -> CalibrationProblem:
        """Same problem with each cable and plane row weighted by its own marginal σ (the L–D correlation of the
        joint noise dropped): for solvers that treat the cable and plane blocks apart (AMPC)."""
        if not self.config.use_plane or not np.any(self.cross):
            return self
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        C = self.sample_covariance(*self.noise)
        other.cross = np.zeros(self.n_samples)
        sig = self.row_sigma.copy()
        sig[: self.n_samples] = np.sqrt(C[:, 0, 0])
        other.row_sigma = sig
        return other

    def with_row_weights(self, w: FloatArray) -> CalibrationProblem:
        """Same problem with robust weights (data_rows,) in [0, 1] on the weighted data rows (IRLS)."""
        w = np.asarray(w, dtype=float)
        if w.shape != (self.data_rows,):
            raise ValueError(f"row weights: expected shape ({self.data_rows},), got {w.shape}")
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        other.row_weight = np.clip(w, 0.0, 1.0)
        return other

    @property
    def effective_weight(self) -> FloatArray:
        """The weight each data row enters with: the robust weight, 0 for a reading left out."""
        return np.where(self.row_out, 0.0, self.row_weight)

    def with_cable_readings_out(self, samples: NDArray[np.bool_]) -> CalibrationProblem:
        """Same problem with the cable readings of the samples ``samples`` (N,) left out (the sample's dial reading
        stays): the gross cable glitches ``--exclude-outliers`` removes."""
        samples = np.asarray(samples, dtype=bool)
        if samples.shape != (self.n_samples,):
            raise ValueError(f"samples: expected shape ({self.n_samples},), got {samples.shape}")
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        out = self.row_out.copy()
        out[: self.n_samples] |= samples
        other.row_out = out
        return other

    def row_sample(self) -> NDArray[np.int64]:
        """Sample index (N) of every data row (cable, plane and point rows)."""
        n = self.n_samples
        parts = [np.arange(n)] + ([np.arange(n)] if self.config.use_plane else [])
        if self.n_points:
            parts.append(np.repeat(self.point_idx, 3))
        return np.concatenate(parts).astype(np.int64)

    # ----------------------------------------------------------------- helpers
    def with_free(self, free: BoolArray) -> CalibrationProblem:
        """Same problem with another free mask (the prior block follows the free DH parameters)."""
        cfg = replace(self.config, dh_free=tuple(bool(b) for b in free[:N_KIN]))
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        other.config = cfg
        other.free = np.asarray(free, dtype=bool).copy()
        n_prior = int(other.free[:N_KIN].sum())
        start = self.blocks["prior"].start
        npl, K = len(self.plane_labels), cfg.drift_order
        other.blocks = dict(self.blocks)
        other.blocks["prior"] = slice(start, start + n_prior)
        other.blocks["drift_prior"] = slice(start + n_prior, start + n_prior + npl * K)
        other.n_rows = start + n_prior + npl * K
        return other

    def sample_subset(self, idx: Any) -> CalibrationProblem:
        """Same parameter vector, bounds, free mask and plane references, only the samples ``idx`` (index array
        or mask): the mini-batch of sequential solvers (EKF/UKF/PF). The prior blocks are kept."""
        idx = np.flatnonzero(np.asarray(idx)) if np.asarray(idx).dtype == bool else np.asarray(idx, dtype=int)
        if idx.size == 0:
            raise ValueError("no samples to calibrate")
        n0 = self.n_samples
        keep = np.zeros(0, dtype=bool)
        other = CalibrationProblem.__new__(CalibrationProblem)
        other.__dict__.update(self.__dict__)
        other.data = self.data.subset(idx)
        other.n_samples = int(idx.size)
        for name in ("plane_index", "group_index", "s", "drift_basis", "gain_c", "gain_p", "cross"):
            setattr(other, name, getattr(self, name)[idx])
        n, n_prior, n_dp = other.n_samples, int(self.free[:N_KIN].sum()), len(self.plane_labels) * self.config.drift_order
        other.blocks = {"cable": slice(0, n)}
        off = n
        if self.config.use_plane:
            other.blocks["plane"] = slice(off, off + n)
            off += n
        if self.n_points:
            keep = np.isin(self.point_idx, idx)
            pos = {int(v): i for i, v in enumerate(idx.tolist())}
            other.point_idx = np.array([pos[int(v)] for v in self.point_idx[keep]], dtype=int)
            other.point_meas = self.point_meas[keep]
            other.n_points = int(other.point_idx.size)
            if other.n_points:
                other.blocks["point"] = slice(off, off + 3 * other.n_points)
                off += 3 * other.n_points
        other.blocks["prior"] = slice(off, off + n_prior)
        other.blocks["drift_prior"] = slice(off + n_prior, off + n_prior + n_dp)
        other.n_rows = off + n_prior + n_dp
        other.data_rows = off
        other._set_noise(*self.noise)
        w = [self.row_weight[:n0][idx]] + ([self.row_weight[n0:2 * n0][idx]] if self.config.use_plane else [])
        if other.n_points:
            w.append(self.row_weight[self.blocks["point"]].reshape(-1, 3)[keep].reshape(-1))
        other.row_weight = np.concatenate(w)
        out = [self.row_out[:n0][idx]] + ([self.row_out[n0:2 * n0][idx]] if self.config.use_plane else [])
        if other.n_points:
            out.append(self.row_out[self.blocks["point"]].reshape(-1, 3)[keep].reshape(-1))
        other.row_out = np.concatenate(out)
        return other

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

    # ----------------------------------------------------------------- model
    def sample_residuals(self, x: FloatArray, data: Dataset | None = None) -> tuple[FloatArray, FloatArray]:
        """Unweighted cable and plane residuals (mm) per sample, (L_hat − L, Φ) (the predicted readings themselves are
        :func:`robocal.predict.predict_arrays`'s); ``data`` defaults to own."""
        if data is None:
            r = self._eval(x, jac=False, scaled=False)[0]
            n = self.n_samples
            rc = r[:n]
            rp = r[n: 2 * n] if self.config.use_plane else np.zeros(n)
            return rc, rp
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

    def block_rms(self, x: FloatArray) -> dict[str, float]:
        """Unweighted RMS (mm) of the data blocks; ``cable_kept``: the cable RMS without the gross glitches (beyond
        GLITCH_SIGMA robust σ of the raw residual), the number a robust fit lowers; close to the training metric, which
        screens the standardised residual."""
        rc, rp = self.sample_residuals(x)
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
