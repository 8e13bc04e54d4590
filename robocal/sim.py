"""A simulated calibration rig with known (hidden) errors: the project's own ground truth.

A virtual HSR-JR680 whose true DH parameters differ from nominal, a drawstring sensor anchored at a point
(shared by all planes, or moved per plane), and reference planes at 0°, 45° and 90°. ``measure`` gives the
cable length L and dial reading D a real rig would report for commanded joint angles; ``plan_poses`` finds
joint configurations (by inverse kinematics on the nominal model, as a technician teaching poses would) that
touch each plane within the dial stroke, with the tool orientation varied.

Optional drift (mm over a recording, linear in sample order) and gross glitches model what HSR-P shows.
All lengths mm, angles degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .kinematics import DEG, PRESETS, RobotModel, fk_jacobian, perturbed

FloatArray = NDArray[np.float64]

# The working zone of HSR-P (TCP about here, tool pointing down), from the recorded poses.
HSRP_SEED_Q = np.array([1.0, -50.0, 177.0, 0.0, 52.0, 20.0])


@dataclass(frozen=True)
class SimPlane:
    """Plane n·x = c (n unit normal pointing towards the robot's tool side) and a patch centre on it."""

    label: str
    normal: FloatArray
    offset_mm: float
    centre_mm: FloatArray
    tilt_deg: float


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True), dtype=float)


def default_planes(centre: FloatArray | None = None, spacing_mm: float = 150.0) -> tuple[SimPlane, ...]:
    """Three planes at 0°, 45° and 90° to the ground, patches side by side in front of the robot."""
    c0 = np.array([1700.0, 80.0, 690.0]) if centre is None else np.asarray(centre, dtype=float)
    planes = []
    for j, tilt in enumerate((0.0, 45.0, 90.0)):
        t = tilt * DEG
        n = np.array([-np.sin(t), 0.0, np.cos(t)])  # tilted towards the robot (−x)
        centre = c0 + np.array([0.0, (j - 1) * spacing_mm, 0.0])
        planes.append(SimPlane(f"P{j + 1}", n, float(n @ centre), centre, tilt))
    return tuple(planes)


@dataclass(frozen=True)
class SimRig:
    """Ground truth of a simulated rig.

    ``anchors`` maps plane label → anchor position (mm); the same point for all planes means one shared anchor.
    ``cable_offset_mm``: L reads ‖TCP − anchor‖ − cable_offset. ``drift_mm``: linear drift of L over each
    recording (plane), from 0 at its first sample to ``drift_mm`` at its last. ``glitch_rate``: fraction of
    samples with a gross cable error of ``glitch_mm`` (random sign).
    """

    nominal: RobotModel
    true: RobotModel
    planes: tuple[SimPlane, ...]
    anchors: dict[str, FloatArray]
    cable_offset_mm: float = 100.0
    sigma_L_mm: float = 0.02
    sigma_D_mm: float = 0.005
    drift_mm: dict[str, float] = field(default_factory=dict)
    glitch_rate: float = 0.0
    glitch_mm: float = 3.0
    stroke_mm: tuple[float, float] = (0.5, 12.0)

    @property
    def plane_labels(self) -> tuple[str, ...]:
        return tuple(p.label for p in self.planes)

    def plane(self, label: str) -> SimPlane:
        for p in self.planes:
            if p.label == label:
                return p
        raise KeyError(f"unknown plane {label!r}; rig planes: {', '.join(self.plane_labels)}")

    def true_readings(self, q_deg: FloatArray, plane: NDArray[np.str_]) -> tuple[FloatArray, FloatArray]:
        """Noise-free (L, D) for joint angles q (N,6) touching the given planes (N,)."""
        p, z, _, _ = fk_jacobian(self.true, q_deg)
        n = np.stack([self.plane(str(lab)).normal for lab in plane])
        c = np.array([self.plane(str(lab)).offset_mm for lab in plane])
        a = np.stack([self.anchors[str(lab)] for lab in plane])
        D = (np.einsum("ij,ij->i", n, p) - c) / np.einsum("ij,ij->i", n, z)
        L = np.linalg.norm(p - a, axis=1) - self.cable_offset_mm
        return L, D

    def measure(
        self, q_deg: FloatArray, plane: NDArray[np.str_], rng: np.random.Generator, order: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Simulated sensor readings (L, D) with noise, drift and glitches; also the glitch mask (N,)."""
        L, D = self.true_readings(q_deg, plane)
        n = L.shape[0]
        L = L + rng.normal(0.0, self.sigma_L_mm, n)
        D = D + rng.normal(0.0, self.sigma_D_mm, n)
        if self.drift_mm:
            frac = np.zeros(n) if order is None else np.asarray(order, dtype=float)
            for lab, mm in self.drift_mm.items():
                sel = plane == lab
                if sel.any() and order is not None:
                    o = frac[sel]
                    span = max(float(o.max() - o.min()), 1e-12)
                    L[sel] += mm * (o - o.min()) / span
        glitch = np.asarray(rng.random(n) < self.glitch_rate, dtype=bool)
        L = L + glitch * rng.choice([-1.0, 1.0], n) * self.glitch_mm * (1.0 + rng.random(n))
        return L, D, glitch

    def plan_poses(
        self,
        n_per_plane: int,
        rng: np.random.Generator,
        patch_mm: float = 300.0,
        tilt_deg: float = 12.0,
        model: RobotModel | None = None,
    ) -> tuple[FloatArray, NDArray[np.str_]]:
        """Joint configurations (n_per_plane·P, 6) touching each plane mid-stroke, with tool tilts up to ±tilt_deg.

        Uses IK on ``model`` (default: nominal), like poses taught from a nominal model; poses whose true dial
        reading falls outside the stroke are replaced until each plane has ``n_per_plane``.
        """
        model = model or self.nominal
        qs, labels = [], []
        for pl in self.planes:
            got: list[FloatArray] = []
            tries = 0
            while sum(len(g) for g in got) < n_per_plane and tries < 20:
                tries += 1
                m = 2 * n_per_plane
                e1 = _unit(np.cross(pl.normal, [0.0, 1.0, 0.0]) if abs(pl.normal[1]) < 0.9 else np.array([1.0, 0, 0]))
                e2 = np.cross(pl.normal, e1)
                uv = rng.uniform(-0.5, 0.5, (m, 2)) * patch_mm
                d_target = rng.uniform(self.stroke_mm[0] + 1.5, self.stroke_mm[1] - 1.5, m)
                tilt = rng.uniform(-tilt_deg, tilt_deg, (m, 2)) * DEG
                zdir = _unit(-pl.normal + np.tan(tilt[:, :1]) * e1 + np.tan(tilt[:, 1:]) * e2)
                contact = pl.centre_mm + uv[:, :1] * e1 + uv[:, 1:] * e2
                tcp = contact + d_target[:, None] * zdir  # contact = TCP − D·z
                q6 = HSRP_SEED_Q[5] + rng.uniform(-30.0, 30.0, m)
                q, ok = ik_position_z(model, tcp, zdir, q6, seed=seed_for(model, pl))
                q = q[ok]
                if q.shape[0] == 0:
                    continue
                _, D = self.true_readings(q, np.full(q.shape[0], pl.label))
                good = (D > self.stroke_mm[0]) & (D < self.stroke_mm[1])
                got.append(q[good])
            allq = np.concatenate(got) if got else np.zeros((0, 6))
            if allq.shape[0] < n_per_plane:
                raise RuntimeError(f"plane {pl.label}: found only {allq.shape[0]} reachable poses of {n_per_plane}")
            qs.append(allq[:n_per_plane])
            labels.append(np.full(n_per_plane, pl.label))
        return np.concatenate(qs), np.concatenate(labels)

    def dataset(self, n_per_plane: int, seed: int = 0, **pose_kw: float) -> tuple[Dataset, NDArray[np.bool_]]:
        """A recorded data set: poses, noisy readings in recording order; also the glitch mask."""
        rng = np.random.default_rng(seed)
        q, lab = self.plan_poses(n_per_plane, rng, **pose_kw)  # type: ignore[arg-type]
        order = np.concatenate([np.arange(n_per_plane, dtype=float) for _ in self.planes])
        L, D, glitch = self.measure(q, lab, rng, order=order)
        ds = Dataset.from_arrays(q, L, D, lab, order=order, source="simulated rig")
        return ds, glitch


def seed_for(model: RobotModel, plane: SimPlane) -> FloatArray:
    """An IK start pose: the HSR-P working pose, with joint 5 leaned for tilted planes."""
    q = HSRP_SEED_Q.copy()
    q[4] += plane.tilt_deg * 0.9
    return q


def ik_position_z(
    model: RobotModel,
    tcp_mm: FloatArray,
    z_dir: FloatArray,
    q6_deg: FloatArray,
    seed: FloatArray,
    iters: int = 40,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Batch IK for TCP position (N,3) and tool z direction (N,3), q6 given (N,); returns q (N,6), converged (N,).

    Damped Gauss–Newton on q1..q5 (the θ-offset columns of the DH Jacobian are the joint Jacobian).
    """
    n = tcp_mm.shape[0]
    q = np.tile(np.asarray(seed, dtype=float), (n, 1))
    q[:, 5] = q6_deg
    w_z = 500.0  # weight of the z-axis error (mm per unit), so 1 mrad ≈ 0.5 mm
    for _ in range(iters):
        p, z, Jp, Jz = fk_jacobian(model, q)
        e = np.concatenate([tcp_mm - p, w_z * (z_dir - z)], axis=1)  # (N,6)
        J = np.concatenate([Jp[:, :, 18:23], w_z * Jz[:, :, 18:23]], axis=1)  # (N,6,5) per degree
        JtJ = np.einsum("nki,nkj->nij", J, J) + 1e-6 * np.eye(5)
        step = np.linalg.solve(JtJ, np.einsum("nki,nk->ni", J, e)[..., None])[..., 0]
        step = np.clip(step, -10.0, 10.0)
        q[:, :5] += step
        if np.max(np.abs(step)) < 1e-7:
            break
    p, z, _, _ = fk_jacobian(model, q)
    ok = (np.linalg.norm(p - tcp_mm, axis=1) < 1e-3) & (np.linalg.norm(z - z_dir, axis=1) < 1e-6)
    return q, ok


def make_rig(
    seed: int = 0,
    dh_error_mm: float = 1.0,
    dh_error_deg: float = 0.1,
    per_plane_anchors: bool = False,
    drift_mm: float = 0.0,
    glitch_rate: float = 0.0,
    sigma_L_mm: float = 0.02,
    sigma_D_mm: float = 0.005,
    robot: RobotModel | None = None,
) -> SimRig:
    """A rig with random true DH errors (lengths ~N(0, dh_error_mm), angles ~N(0, dh_error_deg)), seeded."""
    rng = np.random.default_rng(seed)
    nominal = robot or PRESETS["HSR-JR680"]
    delta = np.concatenate(
        [rng.normal(0, dh_error_deg, 6), rng.normal(0, dh_error_mm, 12), rng.normal(0, dh_error_deg, 6)]
    )
    true = perturbed(nominal, delta, name=f"{nominal.name} (simulated true)")
    planes = default_planes()
    base_anchor = np.array([1500.0, -400.0, 300.0]) + rng.normal(0, 20.0, 3)
    anchors = {}
    for j, pl in enumerate(planes):
        anchors[pl.label] = base_anchor + (np.array([0.0, 150.0 * j, 0.0]) if per_plane_anchors else 0.0)
    drift = {pl.label: drift_mm * (1.0 if j % 2 == 0 else -1.0) for j, pl in enumerate(planes)} if drift_mm else {}
    return SimRig(
        nominal=nominal,
        true=true,
        planes=planes,
        anchors=anchors,
        drift_mm=drift,
        glitch_rate=glitch_rate,
        sigma_L_mm=sigma_L_mm,
        sigma_D_mm=sigma_D_mm,
    )


def tcp_distance_error(model: RobotModel, truth: RobotModel, q_deg: FloatArray) -> FloatArray:
    """Error (mm) of all pairwise TCP-to-TCP distances predicted by ``model`` vs ``truth`` (gauge-free metric)."""
    p_m, _, _, _ = fk_jacobian(model, q_deg)
    p_t, _, _, _ = fk_jacobian(truth, q_deg)
    iu = np.triu_indices(q_deg.shape[0], k=1)
    dm = np.linalg.norm(p_m[:, None] - p_m[None], axis=-1)[iu]
    dt = np.linalg.norm(p_t[:, None] - p_t[None], axis=-1)[iu]
    return np.asarray(dm - dt, dtype=float)
