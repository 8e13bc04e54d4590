"""A simulated calibration rig with known (hidden) errors: the project's own ground truth.

Any 6-joint robot: a virtual arm whose true DH parameters differ from nominal, a drawstring sensor anchored at a
point (shared by all planes, or moved per plane), and reference planes at 0°, 45° and 90° placed in the robot's
own workspace (:func:`work_zone`: found from its forward kinematics, not assumed). ``measure`` gives the cable
length L and dial reading D a real rig would report for commanded joint angles; ``plan_poses`` finds joint
configurations (by inverse kinematics on the nominal model, as a technician teaching poses would) that touch
each plane within the dial stroke, with the tool orientation varied.

Realistic by default, as a real rig is: the robot's repeatability (the joint angles it reports differ from where
it really is by σ_q per joint), a slow drift of the cable reading along each recording, and a few gross glitches
(cable snag or slack, 5–20 mm). ``make_rig(..., sigma_q_deg=0, drift_mm=0, glitch_rate=0)`` is the ideal rig.
The live devices' physics (drivers/sim_server.py keeps their clock): ``SimRig.read`` for a reading,
:func:`motion_profile` for the arm between poses, :func:`settling_wander` for readings not yet settled after a move.
All lengths mm, angles degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .geometry import tangent_basis
from .kinematics import DEFAULT_ROBOT, DEG, N_DH, PRESETS, RobotModel, fk_jacobian, fk_points, perturbed

FloatArray = NDArray[np.float64]

CONTACT_ANGLE_DEG = 30.0  # the dial's spindle must face the plate within this angle to read it
PATCH_HALF_MM = 500.0  # half the side of a reference plate

# The working zone of HSR-P (TCP about here, tool pointing down), from the recorded poses: where the simulated
# devices start.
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


@dataclass(frozen=True)
class WorkZone:
    """Where a robot can do the calibration: a tool-down pose ``seed_q`` with good dexterity at about 60 % of the
    reach in front of the base, its TCP ``tcp_mm``, the reach (mm) and the base's vertical axis."""

    seed_q: FloatArray
    tcp_mm: FloatArray
    reach_mm: float


def _manipulability(model: RobotModel, q: FloatArray) -> FloatArray:
    """Smallest singular value of the (position, tool axis) joint Jacobian (N,), axis rows scaled by the reach."""
    p, z, Jp, Jz = fk_jacobian(model, q)
    reach = max(float(np.max(np.linalg.norm(p, axis=1))), 1.0)
    J = np.concatenate([Jp[:, :, 18:23], reach * Jz[:, :, 18:23]], axis=1)
    return np.asarray(np.linalg.svd(J, compute_uv=False)[:, -1], dtype=float)


def work_zone(model: RobotModel, samples: int = 20000) -> WorkZone:
    """The robot's calibration zone: the robot file's ``work_zone`` when it has one (the HSR-JR680's is where
    HSR-P was recorded), else derived from its forward kinematics (deterministic):

    Joint configurations are sampled within ±120° of the home pose; among those with the tool pointing roughly
    down (within 35°) and the TCP at 35–80 % of the reach from the base axis, within 45° of the base's +x
    direction, the one with the best dexterity (smallest singular value of the joint Jacobian, preferring 60 %
    of the reach) is refined by IK to the tool pointing straight down: the zone's centre pose.
    """
    if model.work_zone is not None:
        seed = np.asarray(model.work_zone["seed_q_deg"], dtype=float)
        p0, _ = fk_points(model, seed[None])
        reach = float(np.percentile(np.linalg.norm(fk_points(model, model.home_deg + np.random.default_rng(
            20240615).uniform(-120.0, 120.0, (2000, 6)))[0], axis=1), 99))
        return WorkZone(seed, np.asarray(p0[0], dtype=float), reach)
    rng = np.random.default_rng(20240615)
    q = model.home_deg + rng.uniform(-120.0, 120.0, (samples, 6))
    p, z = fk_points(model, q)
    radial = np.linalg.norm(p[:, :2], axis=1)
    reach = float(np.percentile(np.linalg.norm(p, axis=1), 99))
    ok = ((z[:, 2] < -np.cos(35 * DEG)) & (radial > 0.35 * reach) & (radial < 0.8 * reach)
          & (p[:, 0] > np.cos(45 * DEG) * radial))
    if not ok.any():
        raise RuntimeError(f"robot {model.name}: no tool-down pose found in its workspace (reach {reach:.0f} mm)")
    cand = np.flatnonzero(ok)
    score = _manipulability(model, q[cand]) * np.exp(-((radial[cand] / reach - 0.6) / 0.15) ** 2)
    best = cand[np.argsort(-score)[:40]]
    # refine to the tool straight down, TCP straight in front of the base at the same radius and height
    r_b = radial[best]
    target = np.stack([r_b, np.zeros_like(r_b), p[best, 2]], axis=1)
    zdown = np.tile([0.0, 0.0, -1.0], (best.size, 1))
    qr, good = ik_position_z(model, target, zdown, q[best, 5], seed=q[best], iters=80)
    if not good.any():
        raise RuntimeError(f"robot {model.name}: no tool-down pose found in its workspace (reach {reach:.0f} mm)")
    cand_q = qr[good]
    seed_q = cand_q[int(np.argmax(_manipulability(model, cand_q)))]
    tcp = fk_points(model, seed_q[None])[0][0]
    return WorkZone(np.asarray(seed_q, dtype=float), np.asarray(tcp, dtype=float), reach)


def default_planes(centre: FloatArray | None = None, spacing_mm: float = 150.0,
                   zone: WorkZone | None = None) -> tuple[SimPlane, ...]:
    """Three planes at 0°, 45° and 90° to the ground, patches side by side across the radial direction, tilted
    towards the robot. ``zone`` (default: the HSR-JR680's, for callers of the earlier API) places them; the
    middle patch centre is ``centre`` or the zone's TCP lowered by a mid-stroke dial reach."""
    if zone is None:
        zone = work_zone(PRESETS[DEFAULT_ROBOT])
    c0 = zone.tcp_mm - np.array([0.0, 0.0, 6.0]) if centre is None else np.asarray(centre, dtype=float)
    radial = np.array([c0[0], c0[1], 0.0])
    radial = radial / max(float(np.linalg.norm(radial)), 1e-9)
    side = np.cross([0.0, 0.0, 1.0], radial)
    planes = []
    for j, tilt in enumerate((0.0, 45.0, 90.0)):
        t = tilt * DEG
        n = np.cos(t) * np.array([0.0, 0.0, 1.0]) - np.sin(t) * radial  # tilted towards the robot
        centre_j = c0 + (j - 1) * spacing_mm * side
        planes.append(SimPlane(f"P{j + 1}", n, float(n @ centre_j), centre_j, tilt))
    return tuple(planes)


@dataclass(frozen=True)
class SimRig:
    """Ground truth of a simulated rig.

    ``anchors`` maps plane label → anchor position (mm); the same point for all planes means one shared anchor.
    ``cable_offset_mm``: L reads ‖TCP − anchor‖ − cable_offset. ``sigma_q_deg``: repeatability — the robot stands
    at the reported joint angles plus N(0, σ_q) per joint. ``drift_mm``: linear drift of L over each recording
    (plane), from −drift_mm/2 at its first sample to +drift_mm/2 at its last (a wander about the sensor's zero).
    ``glitch_rate``: fraction of samples with a gross cable error of ``glitch_mm``·(1…4) (random sign).
    ``seed_q``: per plane, the IK start pose for that plane (:func:`plane_seed`).
    """

    nominal: RobotModel
    true: RobotModel
    planes: tuple[SimPlane, ...]
    anchors: dict[str, FloatArray]
    cable_offset_mm: float = 100.0
    sigma_L_mm: float = 0.02
    sigma_D_mm: float = 0.005
    sigma_q_deg: float = 0.0
    drift_mm: dict[str, float] = field(default_factory=dict)
    glitch_rate: float = 0.0
    glitch_mm: float = 5.0
    stroke_mm: tuple[float, float] = (0.5, 12.0)
    patch_mm: float = 300.0
    seed_q: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def plane_labels(self) -> tuple[str, ...]:
        return tuple(p.label for p in self.planes)

    def plane(self, label: str) -> SimPlane:
        for p in self.planes:
            if p.label == label:
                return p
        raise KeyError(f"unknown plane {label!r}; rig planes: {', '.join(self.plane_labels)}")

    def true_readings(self, q_deg: FloatArray, plane: NDArray[np.str_]) -> tuple[FloatArray, FloatArray]:
        """Noise-free (L, D) for the robot standing exactly at joint angles q (N,6) touching the given planes (N,)."""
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
        """Simulated sensor readings (L, D) for reported joint angles q: the robot really stands at q plus its
        repeatability error; sensor noise, drift and glitches on top. Also the glitch mask (N,)."""
        q_deg = np.asarray(q_deg, dtype=float)
        n = q_deg.shape[0]
        q_true = q_deg + rng.normal(0.0, self.sigma_q_deg, q_deg.shape) if self.sigma_q_deg > 0 else q_deg
        L, D = self.true_readings(q_true, plane)
        L = L + rng.normal(0.0, self.sigma_L_mm, n)
        D = D + rng.normal(0.0, self.sigma_D_mm, n)
        if self.drift_mm and order is not None:
            frac = np.asarray(order, dtype=float)
            for lab, mm in self.drift_mm.items():
                sel = plane == lab
                if sel.any():
                    o = frac[sel]
                    span = max(float(o.max() - o.min()), 1e-12)
                    L[sel] += mm * ((o - o.min()) / span - 0.5)
        glitch = np.asarray(rng.random(n) < self.glitch_rate, dtype=bool)
        L = L + glitch * rng.choice([-1.0, 1.0], n) * self.glitch_mm * (1.0 + 3.0 * rng.random(n))
        return L, D, glitch

    def contact(self, q_deg: FloatArray) -> tuple[str | None, float, FloatArray]:
        """Where the robot standing exactly at q (6,) deg touches: (plane label or None, true dial reading D (0
        without contact), TCP position (3,)). The dial touches a plane when its spindle faces the plate within
        ``CONTACT_ANGLE_DEG``, the reading is within the stroke and the contact point on the plate (within
        ``PATCH_HALF_MM`` of its centre); of several, the one it faces most squarely."""
        p, z, _, _ = fk_jacobian(self.true, np.asarray(q_deg, dtype=float)[None, :])
        p, z = p[0], z[0]
        best: tuple[str | None, float, float] = (None, 0.0, -1.0)
        for pl in self.planes:  # loop over a handful of planes
            nz = float(pl.normal @ z)
            if -nz < np.cos(CONTACT_ANGLE_DEG * DEG):
                continue
            d = (float(pl.normal @ p) - pl.offset_mm) / nz
            if not 0.0 < d <= self.stroke_mm[1]:
                continue
            c = p - d * z - pl.centre_mm
            if np.max(np.abs(c - (c @ pl.normal) * pl.normal)) > PATCH_HALF_MM:
                continue
            if -nz > best[2]:
                best = (pl.label, d, -nz)
        return best[0], best[1], p

    def pose_error(self, rng: np.random.Generator) -> FloatArray:
        """Where a move really ends against where the robot reports it (6,) deg: its repeatability, drawn once per
        move and constant while it stands."""
        return rng.normal(0.0, self.sigma_q_deg, 6) if self.sigma_q_deg > 0 else np.zeros(6)

    def read(self, q_reported: FloatArray, rng: np.random.Generator,
             q_error: FloatArray | None = None) -> tuple[str | None, float, float]:
        """One live reading as the devices report it for a robot reporting q (6,) deg: (plane touched or None,
        L, D) — the robot really stands at q + ``q_error`` (:meth:`pose_error` of its last move); sensor noise on top
        (D = 0 without contact). Gross glitches and drift are recording effects (:meth:`measure`), not modelled."""
        q = np.asarray(q_reported, dtype=float)
        if q_error is not None:
            q = q + q_error
        label, D, p = self.contact(q)
        anchor = self.anchors[label or self.planes[0].label]
        noise = rng.normal(0.0, 1.0, 2)
        L = float(np.linalg.norm(p - anchor)) - self.cable_offset_mm + self.sigma_L_mm * noise[0]
        if label is not None:
            D = D + self.sigma_D_mm * noise[1]
        return label, L, float(D)

    def plan_poses(
        self,
        n_per_plane: int,
        rng: np.random.Generator,
        patch_mm: float | None = None,
        tilt_deg: float = 12.0,
        model: RobotModel | None = None,
        margin_mm: float = 1.5,
    ) -> tuple[FloatArray, NDArray[np.str_]]:
        """Joint configurations (n_per_plane·P, 6) touching each plane mid-stroke, with tool tilts up to ±tilt_deg.

        Uses IK on ``model`` (default: nominal), like poses taught from a nominal model; the first batch measures
        how far the true dial readings sit from the plan and later batches aim off by that much (as a technician
        adjusts a taught pose until the dial reads mid-stroke); poses whose true reading falls outside the stroke
        shrunk by ``margin_mm`` at both ends are replaced until each plane has ``n_per_plane``.
        """
        model = model or self.nominal
        patch = self.patch_mm if patch_mm is None else patch_mm
        lo, hi = self.stroke_mm[0] + margin_mm, self.stroke_mm[1] - margin_mm
        if hi <= lo:
            raise ValueError(f"dial stroke {self.stroke_mm} leaves no room for a {margin_mm} mm margin")
        qs, labels = [], []
        for pl in self.planes:
            got: list[FloatArray] = []
            seed = self.seed_q.get(pl.label)
            if seed is None:
                seed = plane_seed(model, pl)
            e1, e2 = tangent_basis(pl.normal, first="y")
            tries = 0
            bias = 0.0  # how far the true dial reading sits from the nominal plan: aimed off, like a taught pose
            while sum(len(g) for g in got) < n_per_plane and tries < 20:
                tries += 1
                m = 2 * n_per_plane
                uv = rng.uniform(-0.5, 0.5, (m, 2)) * patch
                d_target = rng.uniform(lo, hi, m) - bias
                tilt = rng.uniform(-tilt_deg, tilt_deg, (m, 2)) * DEG
                zdir = _unit(-pl.normal + np.tan(tilt[:, :1]) * e1 + np.tan(tilt[:, 1:]) * e2)
                contact = pl.centre_mm + uv[:, :1] * e1 + uv[:, 1:] * e2
                tcp = contact + d_target[:, None] * zdir  # contact = TCP − D·z
                q6 = seed[5] + rng.uniform(-30.0, 30.0, m)
                q, ok = ik_position_z(model, tcp, zdir, q6, seed=seed)
                q = q[ok]
                if q.shape[0] == 0:
                    continue
                _, D = self.true_readings(q, np.full(q.shape[0], pl.label))
                if tries == 1:
                    bias = float(np.median(D - d_target[ok]))
                good = (D > lo) & (D < hi)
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


def motion_profile(q_from: FloatArray, q_to: FloatArray, t_s: float | FloatArray, move_time_s: float) -> FloatArray:
    """Joint angles (deg) of a move from ``q_from`` to ``q_to`` (J,) at ``t_s`` seconds after it began: a smoothstep
    s²(3 − 2s) of s = t/move_time clipped to [0, 1], so the arm starts and stops at rest; at ``q_to`` from
    ``move_time_s`` on (at once if it is ≤ 0). ``t_s`` a scalar gives (J,), an array (N,) gives (N, J)."""
    t = np.asarray(t_s, dtype=float)
    s = np.ones_like(t) if move_time_s <= 0 else np.clip(t / move_time_s, 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    q0 = np.asarray(q_from, dtype=float)
    return np.asarray(q0 + (np.asarray(q_to, dtype=float) - q0) * s[..., None], dtype=float)


WANDER_PERIOD_S = 0.08  # period of an unsettled reading's oscillation (12.5 Hz)
WANDER_L_MM = 0.5  # its starting amplitude on the cable reading
WANDER_D_MM = 0.2  # and on the dial reading


def settling_wander(t_s: float, wander_s: float, phase: float, jitter: FloatArray,
                    on_plane: bool) -> tuple[float, float]:
    """How far the readings of a rig that has not settled after a move sit from the settled ones, ``t_s`` seconds
    after the wander began: (dL, dD) in mm. A ``WANDER_PERIOD_S`` oscillation of phase ``phase`` (rad) plus the
    sample's ``jitter`` (2,) in [−1, 1] (cable, dial), scaled by ``WANDER_L_MM`` / ``WANDER_D_MM`` and decaying
    linearly to 0 over ``wander_s`` seconds; (0, 0) outside [0, wander_s), dD = 0 when the dial touches no plane
    (``on_plane`` False: it reads 0)."""
    if wander_s <= 0 or not 0.0 <= t_s < wander_s:
        return 0.0, 0.0
    decay = 1.0 - t_s / wander_s
    osc = math.sin(2 * math.pi * t_s / WANDER_PERIOD_S + phase)
    dL = WANDER_L_MM * decay * (osc + float(jitter[0]))
    dD = WANDER_D_MM * decay * (osc + float(jitter[1])) if on_plane else 0.0
    return dL, dD


def plane_seed(model: RobotModel, plane: SimPlane, samples: int = 20000, near: FloatArray | None = None) -> FloatArray:
    """An IK start pose for touching ``plane`` at its patch centre with the tool along −normal, mid-stroke: the
    best of random configurations within ±60° of ``near`` (default: the work zone's pose, so every plane is
    touched in the same arm configuration, as an operator would), refined by IK (deterministic)."""
    rng = np.random.default_rng(7)
    zdir = -plane.normal
    target = plane.centre_mm + 6.0 * zdir
    ref = _zone(model).seed_q if near is None else np.asarray(near, dtype=float)
    q = ref + rng.uniform(-60.0, 60.0, (samples, 6))
    p, z = fk_points(model, q)
    reach = max(float(np.max(np.linalg.norm(p, axis=1))), 1.0)
    cost = (np.linalg.norm(p - target, axis=1) / reach + 2.0 * (1.0 - z @ zdir)
            + 0.1 * np.linalg.norm((q - ref) / 60.0, axis=1))
    best = np.argsort(cost)[:40]
    qr, ok = ik_position_z(model, np.tile(target, (best.size, 1)), np.tile(zdir, (best.size, 1)), q[best, 5],
                           seed=q[best], iters=60)
    if not ok.any():
        raise RuntimeError(f"plane {plane.label}: the robot {model.name} cannot reach its patch centre with the tool "
                           "normal to it")
    cand = qr[ok]
    score = _manipulability(model, cand) * np.exp(-np.linalg.norm((cand - ref) / 90.0, axis=1) ** 2)
    return np.asarray(cand[int(np.argmax(score))], dtype=float)


def seed_for(model: RobotModel, plane: SimPlane) -> FloatArray:
    """An IK start pose for a plane (kept for callers of the earlier API): :func:`plane_seed`."""
    return plane_seed(model, plane)


def ik_position_z(
    model: RobotModel,
    tcp_mm: FloatArray,
    z_dir: FloatArray,
    q6_deg: FloatArray,
    seed: FloatArray,
    iters: int = 40,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Batch IK for TCP position (N,3) and tool z direction (N,3), q6 given (N,); returns q (N,6), converged (N,).

    ``seed`` is one start pose (6,) or one per target (N, 6). Damped Gauss–Newton on q1..q5 (the θ-offset
    columns of the DH Jacobian are the joint Jacobian).
    """
    n = tcp_mm.shape[0]
    seed = np.asarray(seed, dtype=float)
    q = np.tile(seed, (n, 1)) if seed.ndim == 1 else seed.copy()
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
    drift_mm: float | None = None,
    glitch_rate: float | None = None,
    sigma_L_mm: float = 0.02,
    sigma_D_mm: float = 0.005,
    robot: RobotModel | None = None,
    sigma_q_deg: float | None = None,
    glitch_mm: float = 5.0,
    clean: bool = False,
    tilt_deg: float | tuple[float, float] | None = None,
) -> SimRig:
    """A realistic rig with random true DH errors (lengths ~N(0, dh_error_mm), angles ~N(0, dh_error_deg)), seeded.

    Defaults are those of a real rig: repeatability 0.002° per joint, a 0.1 mm cable drift along each recording
    (alternating sign), 1 % gross glitches of 5–20 mm, axis tilts of 0.2–0.4° at nominally parallel joints. The
    planes, patches and anchor come from the robot's own work zone (:func:`work_zone`), scaled by its reach. ``clean=True`` turns the repeatability, drift, glitches
    and tilts not given explicitly off (the sensor noise stays), for tests of one mechanism at a time.

    ``tilt_deg``: Hayati's tilt β of every nominally parallel joint pair of the true robot (the axis of joint i+1
    turned about link i's y axis, a model error standard DH cannot express): a magnitude in deg, or a (lo, hi)
    range drawn uniformly per pair, with a random sign; default REALISTIC["tilt_deg"] (0.2–0.4°: no real pair is
    exactly parallel), 0 with ``clean=True``. Drawn from a generator of its own, so the other draws of a seed do not
    change with it; ``tilt_deg=0`` gives the untilted rig of the same seed.
    """
    sigma_q_deg = (0.0 if clean else REALISTIC["sigma_q_deg"]) if sigma_q_deg is None else sigma_q_deg
    drift_mm = (0.0 if clean else REALISTIC["drift_mm"]) if drift_mm is None else drift_mm
    glitch_rate = (0.0 if clean else REALISTIC["glitch_rate"]) if glitch_rate is None else glitch_rate
    tilt_deg = (0.0 if clean else REALISTIC["tilt_deg"]) if tilt_deg is None else tilt_deg
    rng = np.random.default_rng(seed)
    nominal = robot or PRESETS[DEFAULT_ROBOT]
    delta = np.concatenate(
        [rng.normal(0, dh_error_deg, 6), rng.normal(0, dh_error_mm, 12), rng.normal(0, dh_error_deg, 6)]
    )
    true = perturbed(nominal, delta, name=f"{nominal.name} (simulated true)")
    if tilt_deg:
        lo, hi = (float(tilt_deg), float(tilt_deg)) if isinstance(tilt_deg, (int, float)) else map(float, tilt_deg)
        trng = np.random.default_rng([seed, 7_133])
        beta = np.zeros(6)
        for i in nominal.parallel_links():
            beta[i] = trng.uniform(lo, hi) * trng.choice([-1.0, 1.0])
        true = perturbed(true, np.r_[np.zeros(N_DH), beta], name=true.name)
    zone = _zone(nominal)
    spec = nominal.work_zone or {}
    scale = zone.reach_mm / 2800.0  # the HSR-JR680 (reach ≈ 2.8 m) is the reference size
    spacing = float(spec.get("spacing_mm", 150.0 * scale))
    centre = np.asarray(spec["centre_mm"], dtype=float) if "centre_mm" in spec else None
    planes = default_planes(centre=centre, spacing_mm=spacing, zone=zone)
    c0 = planes[1].centre_mm
    radial = np.array([c0[0], c0[1], 0.0])
    radial /= max(float(np.linalg.norm(radial)), 1e-9)
    side = np.cross([0.0, 0.0, 1.0], radial)
    # a drawstring sensor on the floor/table in front of and beside the work zone, below it
    if "anchor_mm" in spec:
        base_anchor = np.asarray(spec["anchor_mm"], dtype=float)
    else:
        base_anchor = c0 - scale * (200.0 * radial + 480.0 * side + np.array([0.0, 0.0, 400.0]))
    base_anchor = base_anchor + rng.normal(0, 20.0 * scale, 3)
    anchors = {}
    for j, pl in enumerate(planes):
        anchors[pl.label] = base_anchor + (spacing * j * side if per_plane_anchors else 0.0)
    drift = {pl.label: drift_mm * (1.0 if j % 2 == 0 else -1.0) for j, pl in enumerate(planes)} if drift_mm else {}
    seeds = _seeds(nominal, planes)
    return SimRig(
        nominal=nominal,
        true=true,
        planes=planes,
        anchors=anchors,
        drift_mm=drift,
        glitch_rate=glitch_rate,
        glitch_mm=glitch_mm,
        sigma_L_mm=sigma_L_mm,
        sigma_D_mm=sigma_D_mm,
        sigma_q_deg=sigma_q_deg,
        patch_mm=float(spec.get("patch_mm", 300.0 * scale)),
        seed_q=seeds,
    )


# what a real rig has (make_rig's defaults): repeatability per joint, cable drift per recording, glitch share
REALISTIC: dict[str, Any] = {"sigma_q_deg": 0.002, "drift_mm": 0.1, "glitch_rate": 0.01, "tilt_deg": (0.2, 0.4)}

_ZONES: dict[bytes, WorkZone] = {}
_SEEDS: dict[bytes, dict[str, FloatArray]] = {}


def _zone(model: RobotModel) -> WorkZone:
    """work_zone, cached per nominal model (it samples 20k configurations)."""
    key = model.params.tobytes() + model.home_deg.tobytes()
    if key not in _ZONES:
        _ZONES[key] = work_zone(model)
    return _ZONES[key]


def _seeds(model: RobotModel, planes: tuple[SimPlane, ...]) -> dict[str, FloatArray]:
    key = model.params.tobytes() + model.home_deg.tobytes() + b"".join(p.normal.tobytes() + p.centre_mm.tobytes()
                                                                       for p in planes)
    if key not in _SEEDS:
        _SEEDS[key] = {p.label: plane_seed(model, p) for p in planes}
    return {k: v.copy() for k, v in _SEEDS[key].items()}


def tcp_distance_error(model: RobotModel, truth: RobotModel, q_deg: FloatArray) -> FloatArray:
    """Error (mm) of all pairwise TCP-to-TCP distances predicted by ``model`` vs ``truth`` (gauge-free metric)."""
    p_m, _, _, _ = fk_jacobian(model, q_deg)
    p_t, _, _, _ = fk_jacobian(truth, q_deg)
    iu = np.triu_indices(q_deg.shape[0], k=1)
    dm = np.linalg.norm(p_m[:, None] - p_m[None], axis=-1)[iu]
    dt = np.linalg.norm(p_t[:, None] - p_t[None], axis=-1)[iu]
    return np.asarray(dm - dt, dtype=float)
