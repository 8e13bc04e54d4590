"""Pose planning: N reachable joint configurations spread over the rig's planes (``robocal rig poses``).

* Simulated rig (``[simulation]`` and no taught corners): ``robocal.sim.SimRig.plan_poses`` on the nominal model
  (TCP on a 300 mm patch per plane, dial mid-stroke, tool tilted up to ±12°), kept inside the dial stroke and
  the cable range of RIG.toml with a margin (:func:`margin_mm`: 0.25 mm of stroke, 1 mm of cable), so sensor
  noise never pushes a planned pose's reading out of range (a pose read 0.499 mm on a 0.5 mm stroke start).
* Real rig: each ``[[planes]]`` entry has three taught ``corners`` (joint values touching the plane). Their TCPs
  (nominal FK) span a parallelogram (corner 1 + u·(c2 − c1) + v·(c3 − c1), u, v ∈ [0, 1]) or a triangle;
  random points in it are reached by IK (``robocal.sim.ik_position_z``) with the corners' mean tool axis and
  mean q6. The dial reading is affine over the region, so it stays between the corners' readings (triangle) or
  those of the four vertices (parallelogram). With ``[cable] anchor_mm`` the nominal cable length
  ‖p − anchor‖ − cable_offset_mm is kept within ``range_mm``.

Poses are listed plane by plane (one recording per plane), ids ``<label>-<k>`` (k from 001).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robocal.kinematics import RobotModel, fk_jacobian, get_robot
from robocal.sim import SimRig, ik_position_z, make_rig

from .config import PlaneConfig, RigConfig
from .joints import Pose

FloatArray = NDArray[np.float64]


STROKE_MARGIN_MM = 0.25  # ≫ the dial's noise (σ 0.005 mm simulated) and its settle spread (0.03 mm)
CABLE_MARGIN_MM = 1.0  # ≫ the cable's noise (σ 0.02 mm) and settle spread (0.1 mm)


def margin_mm(limits: tuple[float, float], margin: float) -> tuple[float, float]:
    """``limits`` shrunk by ``margin`` at both ends (by at most a quarter of the span each)."""
    lo, hi = float(limits[0]), float(limits[1])
    m = min(margin, 0.25 * (hi - lo)) if hi > lo else 0.0
    return lo + m, hi - m


def split_counts(n: int, k: int) -> list[int]:
    """n poses over k planes, as evenly as possible (first planes get the remainder)."""
    return [n // k + (1 if i < n % k else 0) for i in range(k)]


def _ids(label: str, q: FloatArray) -> list[Pose]:
    return [Pose(f"{label}-{k + 1:03d}", label, tuple(float(v) for v in row)) for k, row in enumerate(q)]


def _cable_ok(cfg: RigConfig, p: FloatArray, anchor: FloatArray | None, offset: float) -> NDArray[np.bool_]:
    if anchor is None:
        return np.ones(p.shape[0], dtype=bool)
    L = np.linalg.norm(p - anchor, axis=1) - offset
    lo, hi = margin_mm(cfg.cable.limits_mm, CABLE_MARGIN_MM)
    return np.asarray((L >= lo) & (L <= hi))


def plan_simulated(cfg: RigConfig, n: int, seed: int = 0, rig: SimRig | None = None) -> list[Pose]:
    """Poses for a simulated rig (``rig``; default ``make_rig([simulation] seed, robot=[rig] robot)``, the rig
    ``rig simulate --robot`` serves), planned on its nominal model."""
    if cfg.simulation is None:
        raise ValueError("not a simulated rig: RIG.toml has no [simulation] section")
    rig = rig if rig is not None else make_rig(cfg.simulation.seed, robot=get_robot(cfg.robot))
    labels = cfg.plane_labels or rig.plane_labels
    unknown = [lab for lab in labels if lab not in rig.plane_labels]
    if unknown:
        raise ValueError(f"planes {', '.join(unknown)} are not planes of the simulated rig ({', '.join(rig.plane_labels)})")
    counts = split_counts(n, len(labels))
    rng = np.random.default_rng(seed)
    lo, hi = margin_mm(cfg.cable.limits_mm, CABLE_MARGIN_MM)
    d_lo, d_hi = margin_mm(cfg.dial.limits_mm, STROKE_MARGIN_MM)
    m = max(counts) + max(2, max(counts) // 5)
    for attempt in range(3):  # candidates outside the margins are dropped: plan more if a plane runs short
        q, lab = rig.plan_poses(m, rng)
        L, D = rig.true_readings(q, lab)
        ok = (L >= lo) & (L <= hi) & (D >= d_lo) & (D <= d_hi)
        have = {label: int(np.count_nonzero((lab == label) & ok)) for label in labels}
        short = [(label, have[label], c) for label, c in zip(labels, counts, strict=True) if have[label] < c]
        if not short:
            break
        if attempt == 2:
            label, got, c = short[0]
            raise ValueError(f"plane {label}: only {got} poses within the cable range and the dial stroke "
                             f"(with margins) of {c} wanted")
        m *= 2
    out: list[Pose] = []
    for label, c in zip(labels, counts, strict=True):
        out += _ids(label, q[(lab == label) & ok][:c])
    return out


def plan_from_corners(
    model: RobotModel,
    plane: PlaneConfig,
    n: int,
    rng: np.random.Generator,
    cfg: RigConfig | None = None,
) -> FloatArray:
    """(n, 6) joint configurations inside the region spanned by the plane's three taught corner poses."""
    if plane.corners is None:
        raise ValueError(f"plane {plane.label}: no taught corners (add corners = [[q1..q6] ×3] to its [[planes]])")
    C = np.asarray(plane.corners, dtype=float)
    p, z, _, _ = fk_jacobian(model, C)
    e1, e2 = p[1] - p[0], p[2] - p[0]
    n1, n2 = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
    if min(n1, n2) < 1.0 or np.linalg.norm(np.cross(e1, e2)) < 0.05 * n1 * n2:
        raise ValueError(f"plane {plane.label}: the three taught corners are (nearly) collinear")
    zdir = z.mean(axis=0)
    zdir /= np.linalg.norm(zdir)
    q6 = float(C[:, 5].mean())
    seed = C.mean(axis=0)
    anchor = None if cfg is None or cfg.cable.anchor_mm is None else np.asarray(cfg.cable.anchor_mm)
    offset = 0.0 if cfg is None else cfg.cable.cable_offset_mm
    got: list[FloatArray] = []
    for _ in range(20):
        m = 2 * n + 4
        uv = rng.random((m, 2))
        if plane.region == "triangle":
            flip = uv.sum(axis=1) > 1.0
            uv[flip] = 1.0 - uv[flip]
        tcp = p[0] + uv[:, :1] * e1 + uv[:, 1:] * e2
        q, ok = ik_position_z(model, tcp, np.tile(zdir, (m, 1)), np.full(m, q6), seed=seed)
        ok &= np.all(np.abs(q - seed) < 120.0, axis=1)  # same arm configuration as the corners
        if cfg is not None:
            ok &= _cable_ok(cfg, tcp, anchor, offset)
        got.append(q[ok])
        if sum(g.shape[0] for g in got) >= n:
            break
    allq = np.concatenate(got)
    if allq.shape[0] < n:
        raise ValueError(f"plane {plane.label}: found only {allq.shape[0]} reachable poses of {n}")
    return np.asarray(allq[:n])


def plan_poses_for_config(cfg: RigConfig, n: int, seed: int = 0, rig: SimRig | None = None) -> list[Pose]:
    """N poses for a rig: taught corners when every plane has them, else the simulated rig's planner (on ``rig``,
    the simulated rig the server runs, when given: e.g. one built for the session's robot)."""
    if n < 1:
        raise ValueError(f"--n must be a positive number of poses, got {n}")
    if not cfg.planes and cfg.simulation is None:
        raise ValueError(f"{cfg.path or 'RIG.toml'}: no [[planes]] to plan poses on")
    if cfg.planes and all(p.corners is not None for p in cfg.planes):
        model = get_robot(cfg.robot)
        rng = np.random.default_rng(seed)
        out: list[Pose] = []
        for plane, c in zip(cfg.planes, split_counts(n, len(cfg.planes)), strict=True):
            if c:
                out += _ids(plane.label, plan_from_corners(model, plane, c, rng, cfg))
        return out
    if cfg.simulation is not None:
        return plan_simulated(cfg, n, seed, rig)
    missing = [p.label for p in cfg.planes if p.corners is None]
    raise ValueError(
        f"{cfg.path or 'RIG.toml'}: plane(s) {', '.join(missing)} have no taught corners "
        "(corners = [[q1..q6], [q1..q6], [q1..q6]] in [[planes]])"
    )
