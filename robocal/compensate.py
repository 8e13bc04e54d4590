"""Corrected program targets: joints for which the calibrated robot reaches the pose the program meant.

A joint target q (deg) was taught or generated on the nominal model, so its intended TCP pose is
T* = FK_nominal(q)·tool. A Cartesian target gives T* directly (x_mm, y_mm, z_mm and rx_deg, ry_deg, rz_deg in the
robot base frame, R = Rz(rz)·Ry(ry)·Rx(rx): fixed-axis X-Y-Z, the same matrix as URDF rpy, KUKA A/B/C = rz/ry/rx
and Fanuc W/P/R = rx/ry/rz); the joints the nominal controller would use are its nominal IK solution, seeded by the
row's q1..q6 when given (they choose the configuration), else by the robot's home pose.

Base frame (what the data cannot see stays at nominal): a cable-and-dial rig cannot observe where the robot base
is (the anchor and the planes move with it), so the calibrated model is determined only up to a rigid motion of
the whole work zone. Compensation therefore works in the base frame closest to the nominal one over the work zone:
G (4, 4), the rigid transform with G·FK_model(q)·tool ≈ FK_nominal(q)·tool in the least-squares sense over the TCP
positions of the calibration's measured poses (RESULT.json ``accuracy.gauge``: the rigid part of the calibrated
change over those poses, to first order), or over the targets when the result has no gauge (Kabsch). The corrected
joints solve G·FK_model(q)·tool = T*, so only the non-rigid part of the calibrated change is corrected; the rigid
part, G⁻¹, is reported as the base frame offset (:class:`BaseFrame`: mm and deg) to register on the controller if
needed. ``base="calibrated"`` keeps the calibrated model's own base frame instead (G = identity).

The corrected joints are found by damped least squares on the 6×6 geometric Jacobian, vectorised over all
targets (batch axis first), started at the taught joints. The pose error is weighted as [Δp (mm), L·Δφ (rad)]
with L = ``length_mm`` (1000 mm: 1 mrad counts as 1 mm).

A target is not compensated (``ok`` False, with the reason) when
- the IK does not converge to ``tol_mm`` / ``tol_deg`` within ``max_iter`` iterations (unreachable target);
- the pose is near a singularity: σ_min/σ_max of the weighted Jacobian at the solution below ``min_sv_ratio``, or
  a joint would move more than ``max_correction_deg`` (corrections are small unless the IK is ill-conditioned);
- a corrected (or taught) joint is outside the robot's joint limits, when the robot file has limits; without
  limits this check is skipped (:attr:`Compensation.limits_checked` is False).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .export.result import CalibratedKinematics, rpy_matrix
from .kinematics import DEG, KIN_NAMES, N_JOINTS, RobotModel, frames, rpy_of

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

JOINT_COLUMNS = tuple(f"q{i + 1}" for i in range(N_JOINTS))
BASE_FRAMES = ("nominal", "calibrated")
POSE_COLUMNS = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")


@dataclass(frozen=True)
class Targets:
    """Program targets, batch axis first.

    ``rows`` (N,) 1-based data rows of the source file; ``q_deg`` (N, 6) joint targets, NaN in rows without joints;
    ``pose`` (N, 6) x, y, z (mm), rx, ry, rz (deg), NaN in rows that are joint targets; ``extra`` columns passed
    through to the output (name → N strings).
    """

    rows: IntArray
    q_deg: FloatArray
    pose: FloatArray
    extra: dict[str, tuple[str, ...]] = field(default_factory=dict)
    source: str = "targets"

    def __post_init__(self) -> None:
        n = self.rows.shape[0]
        if self.q_deg.shape != (n, N_JOINTS) or self.pose.shape != (n, 6):
            raise ValueError(f"targets: q_deg and pose must be ({n}, 6), got {self.q_deg.shape}, {self.pose.shape}")
        has_q, has_p = self.has_joints, self.is_cartesian
        if np.any(~has_q & ~has_p):
            r = int(self.rows[np.flatnonzero(~has_q & ~has_p)[0]])
            raise ValueError(f"{self.source}: row {r}: neither joints q1..q6 nor a Cartesian pose")
        for name, col in self.extra.items():
            if len(col) != n:
                raise ValueError(f"targets: extra column {name!r} has {len(col)} values for {n} rows")

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    @property
    def has_joints(self) -> BoolArray:
        return np.asarray(np.all(np.isfinite(self.q_deg), axis=1))

    @property
    def is_cartesian(self) -> BoolArray:
        return np.asarray(np.all(np.isfinite(self.pose), axis=1))

    @staticmethod
    def from_joints(q_deg: FloatArray, source: str = "targets") -> Targets:
        """Joint targets (N, 6) deg, rows numbered 1..N."""
        q = np.asarray(q_deg, dtype=float).reshape(-1, N_JOINTS)
        return Targets(np.arange(1, q.shape[0] + 1, dtype=np.int64), q, np.full((q.shape[0], 6), np.nan),
                       source=source)


@dataclass(frozen=True)
class IKOptions:
    """Damped least-squares settings and the acceptance tests (see the module docstring)."""

    max_iter: int = 100
    tol_mm: float = 1e-6
    tol_deg: float = 5e-8  # 0.87e-9 rad: with length_mm = 1000 no coarser than tol_mm (1e-6 mm ↔ 1e-9 rad)
    accept_mm: float = 1e-3  # a target is converged when its final residual is within these
    accept_deg: float = 1e-4
    damping_mm: float = 1.0  # λ of the weighted problem (mm); singular values are ~10²–10³ mm/rad
    length_mm: float = 1000.0
    max_step_deg: float = 10.0
    min_sv_ratio: float = 1e-3
    max_correction_deg: float = 5.0


@dataclass(frozen=True)
class IKResult:
    q_deg: FloatArray  # (N, 6)
    residual_mm: FloatArray  # (N,)
    residual_deg: FloatArray  # (N,)
    sv_ratio: FloatArray  # (N,) σ_min/σ_max of the weighted Jacobian at q
    converged: BoolArray  # (N,)
    iterations: int


@dataclass(frozen=True)
class BaseFrame:
    """The base frame compensation works in: ``G`` (4, 4), mm, with G·FK_model(q)·tool ≈ FK_nominal(q)·tool over
    the work zone (least squares over TCP positions); identity when the model's own base frame is kept.

    ``offset`` = G⁻¹ is the base frame offset of the calibrated model against the nominal one (FK_model ≈
    offset·FK_nominal there): the rigid part of the calibrated change, which a cable-and-dial rig cannot observe
    and compensation therefore leaves out. ``centre_mm`` (3,) is the centre of the work zone; ``over`` says which
    poses the work zone is (``"none"`` when G is the identity by choice or for want of poses).
    """

    G: FloatArray
    centre_mm: FloatArray
    over: str

    @property
    def offset(self) -> FloatArray:
        """G⁻¹ (4, 4), mm."""
        return np.asarray(np.linalg.inv(self.G), dtype=float)

    @property
    def shift_mm(self) -> float:
        """How far the offset moves the centre of the work zone (mm)."""
        H = self.offset
        return float(np.linalg.norm(H[:3, :3] @ self.centre_mm + H[:3, 3] - self.centre_mm))

    @property
    def rotation_deg(self) -> float:
        """Rotation angle of the offset (deg)."""
        return float(np.linalg.norm(rotation_log(self.G[None, :3, :3])[0]) / DEG)

    @property
    def xyz_mm(self) -> FloatArray:
        """Translation of the offset at the base origin (3,), mm."""
        return np.asarray(self.offset[:3, 3], dtype=float)

    @property
    def rpy_deg(self) -> FloatArray:
        """Rotation of the offset as URDF roll, pitch, yaw (3,), deg: R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
        return np.asarray(np.degrees(rpy_of(self.offset[:3, :3])), dtype=float)

    def describe(self) -> str:
        """One sentence: the base frame offset left out, or that none was."""
        if self.over == "none":
            return "Base frame: the calibrated model's own (no base frame offset left out)."
        x, y, z = self.xyz_mm
        r, p, w = self.rpy_deg
        return (f"Base frame offset (not compensated: a cable-and-dial rig cannot observe it): {self.shift_mm:.3f} mm "
                f"at the work-zone centre and {self.rotation_deg:.4f} deg rotation (over {self.over}; as a base "
                f"transform xyz = {x:.3f}, {y:.3f}, {z:.3f} mm, rpy = {r:.4f}, {p:.4f}, {w:.4f} deg); register the "
                "base frame on the controller if needed.")


@dataclass(frozen=True)
class Compensation:
    """Per target (N rows): taught and corrected joints (deg), residual and uncorrected pose errors, status.

    ``q_taught`` are the nominal controller's joints (the row's q, or the nominal IK solution of a Cartesian
    target); ``uncorrected_mm``/``_deg``: pose error of the calibrated model (in the base frame ``base``) at
    ``q_taught`` against the intended pose (what the correction removes, as far as the calibration knows);
    ``residual_mm``/``_deg``: the same at the corrected joints. ``reason[i]`` is empty when ``ok[i]``.
    """

    rows: IntArray
    cartesian: BoolArray
    q_taught: FloatArray
    q: FloatArray
    residual_mm: FloatArray
    residual_deg: FloatArray
    uncorrected_mm: FloatArray
    uncorrected_deg: FloatArray
    ok: BoolArray
    reason: tuple[str, ...]
    limits_checked: bool
    iterations: int
    base: BaseFrame

    @property
    def dq(self) -> FloatArray:
        return np.asarray(self.q - self.q_taught, dtype=float)

    def failures(self) -> list[str]:
        """One line per target that cannot be compensated: ``row N: reason``."""
        return [f"row {int(self.rows[i])}: {self.reason[i]}" for i in np.flatnonzero(~self.ok)]


# --------------------------------------------------------------------------- kinematics on poses
def tcp_pose(model: RobotModel, tool: FloatArray, q_deg: FloatArray) -> FloatArray:
    """TCP pose (N, 4, 4), mm: FK(q)·tool."""
    return np.asarray(frames(model, q_deg)[:, -1] @ tool, dtype=float)


def pose_matrix(pose: FloatArray) -> FloatArray:
    """(N, 6) x, y, z (mm), rx, ry, rz (deg) → (N, 4, 4), R = Rz(rz)·Ry(ry)·Rx(rx)."""
    T = np.zeros((pose.shape[0], 4, 4))
    T[:, :3, :3] = rpy_matrix(pose[:, 3:6])
    T[:, :3, 3] = pose[:, :3]
    T[:, 3, 3] = 1.0
    return T


def rotation_log(R: FloatArray) -> FloatArray:
    """Rotation vectors (N, 3), rad, of rotation matrices (N, 3, 3): axis·angle with angle in [0, π]."""
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1) / 2.0
    s = np.linalg.norm(v, axis=1)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.arctan2(s, c)
    scale = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 1.0)
    out = v * scale[:, None]
    near_pi = (s < 1e-6) & (c < 0)
    if np.any(near_pi):  # axis from the symmetric part: R ≈ 2aaᵀ − I
        B = (R[near_pi] + np.eye(3)) / 2.0
        diag = np.diagonal(B, axis1=1, axis2=2)
        j = np.argmax(diag, axis=1)
        col = B[np.arange(B.shape[0]), :, j]
        axis = col / np.linalg.norm(col, axis=1, keepdims=True)
        out[near_pi] = axis * ang[near_pi, None]
    return np.asarray(out, dtype=float)


def rotation_exp(w: FloatArray) -> FloatArray:
    """Rotation matrix (3, 3) of the rotation vector w (3,), rad (Rodrigues)."""
    ang = float(np.linalg.norm(w))
    if ang < 1e-15:
        return np.eye(3)
    k = w / ang
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + np.sin(ang) * K + (1.0 - np.cos(ang)) * (K @ K), dtype=float)


def pose_error(T: FloatArray, T_target: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Position error (N, 3) mm and rotation vector (N, 3) rad of R_target·Rᵀ, both in the base frame."""
    dp = T_target[:, :3, 3] - T[:, :3, 3]
    dR = T_target[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2)
    return dp, rotation_log(dR)


def geometric_jacobian(model: RobotModel, tool: FloatArray, q_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """TCP pose (N, 4, 4) and geometric Jacobian (N, 6, 6): rows [v (mm/rad); ω (1)], columns joints (per rad)."""
    F = frames(model, q_deg)
    T = F[:, -1] @ tool
    z = F[:, :-1, :3, 2]  # (N, 6, 3) joint axes z_{i-1}
    o = F[:, :-1, :3, 3]
    p = T[:, None, :3, 3]
    J = np.concatenate([np.cross(z, p - o), z], axis=2).transpose(0, 2, 1)
    return np.asarray(T, dtype=float), np.asarray(J, dtype=float)


def solve_ik(model: RobotModel, tool: FloatArray, T_target: FloatArray, q0_deg: FloatArray,
             opts: IKOptions | None = None) -> IKResult:
    """Damped least squares for FK(q)·tool = T_target (N, 4, 4), from q0 (N, 6) deg; all targets at once."""
    o = opts or IKOptions()
    q = np.array(q0_deg, dtype=float, copy=True)
    n = q.shape[0]
    w = np.array([1.0, 1.0, 1.0, o.length_mm, o.length_mm, o.length_mm])
    lam2 = o.damping_mm**2 * np.eye(6)
    active = np.ones(n, dtype=bool)
    it = 0
    while it < o.max_iter:  # iterations, not targets: every step is one batched solve
        it += 1
        idx = np.flatnonzero(active)
        T, J = geometric_jacobian(model, tool, q[idx])
        dp, dphi = pose_error(T, T_target[idx])
        done = (np.linalg.norm(dp, axis=1) <= o.tol_mm) & (np.linalg.norm(dphi, axis=1) <= o.tol_deg * DEG)
        active[idx[done]] = False
        if not np.any(~done):
            break
        keep = ~done
        idx, Jw = idx[keep], J[keep] * w[None, :, None]
        e = np.concatenate([dp[keep], dphi[keep]], axis=1) * w
        A = Jw @ np.swapaxes(Jw, 1, 2) + lam2
        step = np.einsum("nji,nj->ni", Jw, np.linalg.solve(A, e[..., None])[..., 0]) / DEG
        big = np.max(np.abs(step), axis=1, keepdims=True)
        step *= np.minimum(1.0, o.max_step_deg / np.maximum(big, 1e-300))
        q[idx] += step
    T, J = geometric_jacobian(model, tool, q)
    dp, dphi = pose_error(T, T_target)
    res_mm = np.linalg.norm(dp, axis=1)
    res_deg = np.linalg.norm(dphi, axis=1) / DEG
    sv = np.linalg.svd(J * w[None, :, None], compute_uv=False)
    ratio = sv[:, -1] / np.maximum(sv[:, 0], 1e-300)
    conv = (res_mm <= o.accept_mm) & (res_deg <= o.accept_deg)
    return IKResult(q, res_mm, res_deg, ratio, np.asarray(conv), it)


# --------------------------------------------------------------------------- base frame
def rigid_fit(P: FloatArray, Q: FloatArray) -> FloatArray:
    """The rigid transform M (4, 4) minimising Σ‖R·p + t − q‖² over points P, Q (N, 3), mm (Kabsch, no reflection)."""
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - pc).T @ (Q - qc))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))])
    M = np.eye(4)
    M[:3, :3] = Vt.T @ D @ U.T
    M[:3, 3] = qc - M[:3, :3] @ pc
    return M


def _gauge(kin: CalibratedKinematics) -> tuple[list[str], FloatArray, FloatArray] | None:
    """RESULT.json ``accuracy.gauge`` checked: its DH names, C (6, k) and centre (3,) mm; None without one."""
    g = (kin.accuracy or {}).get("gauge")
    if not g:
        return None
    names = [str(n) for n in g["dh_names"]]
    bad = [n for n in names if n not in KIN_NAMES]
    C = np.asarray(g["rigid_from_params"], dtype=float)
    if bad or C.shape != (6, len(names)):
        raise ValueError(f"{kin.source}: accuracy.gauge: " + (f"unknown DH parameter {bad[0]!r}" if bad else
                         f"rigid_from_params must be 6 rows of {len(names)} numbers, got shape {C.shape}"))
    return names, C, np.asarray(g["centre_mm"], dtype=float)


def gauge_base_frame(kin: CalibratedKinematics, model: RobotModel) -> BaseFrame | None:
    """G from RESULT.json ``accuracy.gauge`` (None without one): the rigid motion ρ = C·Δθ (t mm, ω rad about the
    centre c) that best absorbs the change ``model`` − nominal over the calibration's measured poses, to first
    order; offset = Trans(c + t)·Rot(ω)·Trans(−c), G = offset⁻¹."""
    gauge = _gauge(kin)
    if gauge is None:
        return None
    names, C, c = gauge
    d = np.asarray(model.kin_params - kin.nominal.kin_params, dtype=float)[[KIN_NAMES.index(n) for n in names]]
    rho = C @ d
    H = np.eye(4)
    H[:3, :3] = rotation_exp(rho[3:])
    H[:3, 3] = c + rho[:3] - H[:3, :3] @ c
    poses = (kin.accuracy or {}).get("over", {}).get("poses")
    over = f"the calibration's {poses} measured poses" if poses else "the calibration's measured poses"
    return BaseFrame(np.asarray(np.linalg.inv(H), dtype=float), c, over)


def base_frame(kin: CalibratedKinematics, model: RobotModel | None = None, q_zone: FloatArray | None = None,
               base: str = "nominal") -> BaseFrame:
    """The base frame compensation with ``model`` (default: the calibrated one) works in (see the module docstring).

    ``base="nominal"``: the frame closest to the nominal one over the calibration's measured poses (RESULT.json
    ``accuracy.gauge``), else over the TCP positions of ``q_zone`` (N, 6) deg (Kabsch; needs ≥ 3 poses spread in two
    directions); with neither, the model's own frame (``over`` = "none"). ``base="calibrated"``: the model's own.
    """
    if base not in BASE_FRAMES:
        raise ValueError(f"base must be one of {', '.join(BASE_FRAMES)}, got {base!r}")
    model = model or kin.calibrated
    if base == "nominal":
        g = gauge_base_frame(kin, model)
        if g is not None:
            return g
        if q_zone is not None and q_zone.shape[0] >= 3:
            p_nom = tcp_pose(kin.nominal, kin.tool, q_zone)[:, :3, 3]
            sv = np.linalg.svd(p_nom - p_nom.mean(axis=0), compute_uv=False)
            if sv[1] / np.sqrt(q_zone.shape[0]) >= 1.0:  # ≥ 1 mm RMS spread in a second direction
                G = rigid_fit(tcp_pose(model, kin.tool, q_zone)[:, :3, 3], p_nom)
                return BaseFrame(G, p_nom.mean(axis=0), f"the {q_zone.shape[0]} targets")
    return BaseFrame(np.eye(4), np.zeros(3), "none")


# --------------------------------------------------------------------------- compensation
def intended_poses(kin: CalibratedKinematics, targets: Targets,
                   opts: IKOptions | None = None) -> tuple[FloatArray, FloatArray, list[str]]:
    """Intended TCP poses (N, 4, 4), the nominal controller's joints (N, 6) and a reason per row ('' if fine).

    Joint rows: T* = FK_nominal(q)·tool, joints q. Cartesian rows: T* from the pose, joints from nominal IK.
    """
    n = len(targets)
    cart = targets.is_cartesian
    q_taught = np.where(np.isfinite(targets.q_deg), targets.q_deg, 0.0)
    T_star = np.empty((n, 4, 4))
    reasons = [""] * n
    jr = ~cart
    if np.any(jr):
        T_star[jr] = tcp_pose(kin.nominal, kin.tool, q_taught[jr])
    if np.any(cart):
        T_star[cart] = pose_matrix(targets.pose[cart])
        seed = np.where(targets.has_joints[cart, None], q_taught[cart], kin.nominal.home_deg[None, :])
        nom = solve_ik(kin.nominal, kin.tool, T_star[cart], seed, opts)
        q_taught[cart] = nom.q_deg
        for j, i in enumerate(np.flatnonzero(cart)):
            if not nom.converged[j]:
                src = "the row's q1..q6" if targets.has_joints[i] else "the home pose (give q1..q6 as a seed)"
                reasons[i] = (f"Cartesian target not reachable by the nominal model from {src}: IK left "
                              f"{nom.residual_mm[j]:.3g} mm / {nom.residual_deg[j]:.3g}° (no convergence)")
    return T_star, q_taught, reasons


def compensate(kin: CalibratedKinematics, targets: Targets, model: RobotModel | None = None,
               opts: IKOptions | None = None, base: str = "nominal") -> Compensation:
    """Corrected joints for every target on ``model`` (default: the calibrated model of ``kin``) in the base frame
    of :func:`base_frame` (``base``): G·FK_model(q)·tool = T*."""
    o = opts or IKOptions()
    model = model or kin.calibrated
    T_star, q_taught, reasons = intended_poses(kin, targets, o)
    frame = base_frame(kin, model, q_taught[[not r for r in reasons]], base)
    T_goal = np.linalg.inv(frame.G) @ T_star  # FK_model(q)·tool = G⁻¹·T*
    T0 = tcp_pose(model, kin.tool, q_taught)
    dp0, dphi0 = pose_error(T0, T_goal)
    ik = solve_ik(model, kin.tool, T_goal, q_taught, o)
    dq = ik.q_deg - q_taught
    lim = kin.limits_deg
    for i in range(len(targets)):  # building messages only; the numerics above are batched
        if reasons[i]:
            continue
        r = ""
        jmax = int(np.argmax(np.abs(dq[i])))
        if ik.sv_ratio[i] < o.min_sv_ratio:  # the cause first: near a singularity the IK also fails to converge
            r = (f"near a singularity: Jacobian conditioning σmin/σmax = {ik.sv_ratio[i]:.2g} < {o.min_sv_ratio:g} "
                 "(e.g. wrist straight, q5 ≈ 0)")
        elif not ik.converged[i]:
            r = (f"no convergence: the calibrated model misses the intended pose by {ik.residual_mm[i]:.3g} mm / "
                 f"{ik.residual_deg[i]:.3g}° after {o.max_iter} iterations (target out of reach?)")
        elif abs(dq[i, jmax]) > o.max_correction_deg:
            r = (f"near a singularity or another IK branch: joint {jmax + 1} would move {dq[i, jmax]:+.3g}° "
                 f"(more than {o.max_correction_deg:g}°)")
        elif lim is not None:
            for which, qq in (("taught", q_taught[i]), ("corrected", ik.q_deg[i])):
                bad = np.flatnonzero((qq < lim[:, 0]) | (qq > lim[:, 1]))
                if bad.size:
                    j = int(bad[0])
                    r = (f"outside the joint limits: {which} q{j + 1} = {qq[j]:.4f}° is not in "
                         f"[{lim[j, 0]:g}, {lim[j, 1]:g}]°")
                    break
        reasons[i] = r
    ok = np.array([not r for r in reasons], dtype=bool)
    return Compensation(
        rows=targets.rows, cartesian=targets.is_cartesian, q_taught=q_taught, q=ik.q_deg,
        residual_mm=ik.residual_mm, residual_deg=ik.residual_deg, uncorrected_mm=np.linalg.norm(dp0, axis=1),
        uncorrected_deg=np.linalg.norm(dphi0, axis=1) / DEG, ok=ok, reason=tuple(reasons),
        limits_checked=lim is not None, iterations=ik.iterations, base=frame,
    )


def predicted_sigma_mm(kin: CalibratedKinematics, q_deg: FloatArray) -> FloatArray | None:
    """Predicted 1σ TCP position error (N,) mm of the calibrated model at joints q (N, 6) deg: the parameter
    covariance through the TCP Jacobian, base-frame offset removed (RESULT.json ``accuracy.gauge``, as
    ``accuracy.tcp_rms_mm``); None when the result has no covariance or no gauge."""
    from .accuracy import pose_covariance

    gauge = _gauge(kin)
    if gauge is None or kin.cov is None or kin.cov_names is None or q_deg.shape[0] == 0:
        return None
    names, C, centre = gauge
    keep = [i for i, n in enumerate(names) if n in kin.cov_names]
    if not keep:
        return None
    ci = [kin.cov_names.index(names[i]) for i in keep]
    _, S = pose_covariance(kin.calibrated, q_deg, [KIN_NAMES.index(names[i]) for i in keep],
                           kin.cov[np.ix_(ci, ci)], C[:, keep], centre)
    return np.asarray(np.sqrt(np.maximum(np.einsum("nii->n", S), 0.0)), dtype=float)


def summary(comp: Compensation, predicted_mm: FloatArray | None) -> list[str]:
    """What a compensated program gives, in sentences (the CLI and the Results page): the joint changes, what the
    calibration sees the taught joints miss by (the non-rigid part, in the base frame of ``comp.base``), what it
    predicts for the real robot at the corrected targets (``predicted_mm`` (N,) 1σ, :func:`predicted_sigma_mm`),
    and the base frame offset left out."""
    ok = comp.ok
    n = int(np.sum(ok))
    if n == 0:
        return [comp.base.describe()]
    unc = comp.uncorrected_mm[ok]
    part = "the non-rigid part of the calibrated change" if comp.base.over != "none" else "the calibrated change"
    out = [f"{n} targets corrected: largest joint change {float(np.abs(comp.dq[ok]).max()):.4f} deg.",
           f"Taught joints: the calibration sees them miss the intended tool point by up to {float(unc.max()):.3f} "
           f"mm (RMS {float(np.sqrt(np.mean(unc**2))):.3f} mm; {part}); the corrected joints remove it (left on the "
           f"model: {float(comp.residual_mm[ok].max()):.2g} mm)."]
    if predicted_mm is not None:
        pm = predicted_mm[ok]
        out.append(f"On the real robot the calibration predicts the corrected targets within "
                   f"{float(np.sqrt(np.mean(pm**2))):.3f} mm (1 sigma RMS over the targets; up to {float(pm.max()):.3f} "
                   "mm), base frame offset aside.")
    else:
        out.append("RESULT.json has no parameter covariance and gauge: no accuracy can be predicted for the real "
                   "robot.")
    out.append(comp.base.describe())
    return out


def corrected_columns(comp: Compensation) -> dict[str, FloatArray]:
    """Output columns (name → (N,) values): q1..q6, dq1..dq6 (deg), residual_mm/_deg, uncorrected_mm/_deg."""
    cols: dict[str, FloatArray] = {f"q{j + 1}": comp.q[:, j] for j in range(N_JOINTS)}
    dq = comp.dq
    cols.update({f"dq{j + 1}": dq[:, j] for j in range(N_JOINTS)})
    cols.update(residual_mm=comp.residual_mm, residual_deg=comp.residual_deg,
                uncorrected_mm=comp.uncorrected_mm, uncorrected_deg=comp.uncorrected_deg)
    return cols


def corrected_csv(comp: Compensation, targets: Targets) -> str:
    """CORRECTED.csv text: row, the pass-through columns, then :func:`corrected_columns` (joints to 1e-9°)."""
    if not np.all(comp.ok):
        raise ValueError(f"{int(np.sum(~comp.ok))} target(s) cannot be compensated; no corrected file")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = corrected_columns(comp)
    w.writerow(["row", *targets.extra, *cols])
    fmt = {k: (".9f" if k.startswith(("q", "dq")) else ".6g") for k in cols}
    for i in range(len(targets)):
        w.writerow([int(comp.rows[i]), *(v[i] for v in targets.extra.values()),
                    *(format(float(v[i]), fmt[k]) for k, v in cols.items())])
    return buf.getvalue()
