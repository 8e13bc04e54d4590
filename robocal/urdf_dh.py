"""URDF → the project's DH model: the standard DH table of a URDF chain (read by robocal.urdf_in).

Conversion (:func:`chain_to_dh`), from the joint axes' lines at q = 0 (URDF joint i turns its child link by q_i
about ``axis`` through the joint frame's origin; T_child = T_parent · origin · Rot(axis, q)):

- DH z_{i-1} is joint i's axis *direction as written*, so a positive q turns the same way as in the URDF, and the
  URDF's q = 0 is the DH model's q = 0 (θ offsets = the angle from x_{i-1} to x_i about z_{i-1} at q = 0).
- x_i is the common normal of axes i and i+1 (from the foot on axis i to the foot on axis i+1; a_i is signed):
  its direction is ±(z_{i-1} × z_i), the sign the one that keeps |θ offset_i| ≤ 90° (a URDF written from a DH
  table with zero offsets gives that table back). Intersecting axes: a_i = 0.
- Axes parallel within :data:`PARALLEL_DEG` whose common normal is undefined (exactly parallel) or far away
  (more than :data:`FAR_MM` from frame i−1's origin: a tilt about y, not x): Hayati's form is used: x_i through the origin of frame i−1 (d_i = 0) in the plane perpendicular to axis
  i, to where axis i+1 crosses that plane; α_i and β_i (A_i = RotZ·TransZ·TransX·RotX(α)·RotY(β)) turn z_{i-1}
  into axis i+1. Exactly parallel axes give β_i = 0 and the usual DH d_i = 0 convention.
- Frame 0: z_0 on axis 1, its origin where the root origin projects onto axis 1, x_0 the root's x (else y)
  perpendicular to z_0: a root link with z along axis 1 gives an identity rotation and d_1 = the height of
  joint 1 above the root. The base transform is frame 0 in the root link.
- Frame 6: frame 5 turned by q_6 about axis 6 (θ offset_6 = α_6 = a_6 = 0), at the first link fixed to the last
  moving link (the flange of robocal's own URDF export and of ROS-Industrial descriptions; the last moving link
  when none is fixed to it) projected onto axis 6 (d_6). The tool transform is the end link in frame 6.

Then T_root→tool(q) = Base · A_1(q_1) … A_6(q_6) · Tool exactly (tests: 1e-9 mm over random q).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .fileio import read_input
from .rotations import rpy_of as rpy_rad
from .urdf_in import DEG, MAX_URDF_BYTES, N_JOINTS, UrdfChain, parse_urdf

FloatArray = NDArray[np.float64]

PARALLEL_DEG = 2.0  # consecutive axes closer than this to parallel: Hayati's α, β instead of a far common normal
FAR_MM = 100.0  # ... whose common normal is farther than this from frame i−1's origin (else the normal is used)
COINCIDENT_MM = 1e-6  # parallel axes closer than this are the same line: a degenerate arm


# ------------------------------------------------------------------------------------------- DH from the axes


def rpy_of(R: FloatArray) -> FloatArray:
    """Fixed-axis roll, pitch, yaw (3,) deg with R = Rz(y)·Ry(p)·Rx(r) (inverse of robocal.kinematics.rpy_matrix)."""
    out: FloatArray = np.array(rpy_rad(R)) / DEG
    return out


def dh_transform(theta_deg: float, d_mm: float, a_mm: float, alpha_deg: float, beta_deg: float = 0.0) -> FloatArray:
    """A_i = RotZ(θ)·TransZ(d)·TransX(a)·RotX(α)·RotY(β), (4, 4) mm."""
    t, al, be = theta_deg * DEG, alpha_deg * DEG, beta_deg * DEG
    ct, st, ca, sa, cb, sb = math.cos(t), math.sin(t), math.cos(al), math.sin(al), math.cos(be), math.sin(be)
    Rz = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    Ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Rx @ Ry
    T[:3, 3] = Rz @ np.array([a_mm, 0.0, d_mm])
    return T


def _angle(u: FloatArray, v: FloatArray, axis: FloatArray) -> float:
    """Signed angle (deg) from u to v about ``axis`` (u, v ⊥ axis, unit)."""
    return math.atan2(float(np.cross(u, v) @ axis), float(u @ v)) / DEG


def _unit_perp(v: FloatArray, z: FloatArray) -> FloatArray | None:
    w = v - (v @ z) * z
    n = float(np.linalg.norm(w))
    return w / n if n > 1e-9 else None


@dataclass(frozen=True)
class DhOfChain:
    """The DH parameters of a chain (deg, mm; each (6,)), Hayati tilts ``beta_deg`` (6,), ``base`` (4, 4): DH frame
    0 in the root link and ``tool`` (4, 4): the end link in DH frame 6 (mm)."""

    alpha_deg: FloatArray
    a_mm: FloatArray
    d_mm: FloatArray
    theta_offset_deg: FloatArray
    beta_deg: FloatArray
    base: FloatArray
    tool: FloatArray


def dh_of_chain(chain: UrdfChain, where: str = "URDF", parallel_deg: float = PARALLEL_DEG) -> DhOfChain:
    """The DH frames of ``chain`` (module docstring); ValueError naming the joints where two axes are one line."""
    pts, dirs = chain.joint_lines()
    names = chain.joint_names
    z = dirs[0]
    o = pts[0] + ((np.zeros(3) - pts[0]) @ z) * z  # the root origin projected onto axis 1
    x = _unit_perp(np.array([1.0, 0.0, 0.0]), z)
    if x is None:
        x = _unit_perp(np.array([0.0, 1.0, 0.0]), z)
    assert x is not None
    F = np.eye(4)
    F[:3, 0], F[:3, 1], F[:3, 2], F[:3, 3] = x, np.cross(z, x), z, o
    base = F.copy()
    alpha, a, d, theta, beta = (np.zeros(N_JOINTS) for _ in range(5))
    sin_par = math.sin(parallel_deg * DEG)
    for i in range(N_JOINTS - 1):  # frame i from axis i (z of frame i−1) and axis i+1
        x_prev, z, o = F[:3, 0], F[:3, 2], F[:3, 3]
        p, w = pts[i + 1], dirs[i + 1]
        c = np.cross(z, w)
        s = float(np.linalg.norm(c))
        d0 = p - o
        # the foot on axis i (round-off |d0|·eps/s² along z, so below s = 1e-7 the axes count as parallel)
        t = float(np.cross(d0, w) @ c) / s**2 if s > 1e-7 else math.inf
        normal = s >= sin_par or abs(t) <= FAR_MM
        if normal:  # common normal: feet o + t z and p + r w
            r = float(np.cross(d0, z) @ c) / s**2
            xi = c / s
            foot_prev, foot_next = o + t * z, p + r * w
        else:  # (nearly) parallel: Hayati, x through o in the plane ⊥ z, to where axis i+1 crosses it
            r = -float((p - o) @ z) / float(w @ z)
            foot_prev, foot_next = o, p + r * w
            n = foot_next - o
            nn = float(np.linalg.norm(n))
            if nn < COINCIDENT_MM:
                raise ValueError(f"{where}: joints {names[i]!r} and {names[i + 1]!r} turn about the same line; their "
                                 "angles cannot be told apart (a degenerate arm)")
            xi = n / nn
        if float(xi @ x_prev) < -1e-12 or (abs(float(xi @ x_prev)) <= 1e-12 and _angle(x_prev, xi, z) < 0):
            xi = -xi  # |θ offset| ≤ 90°
        theta[i] = _angle(x_prev, xi, z)
        d[i] = float((foot_prev - o) @ z)
        a[i] = float((foot_next - foot_prev) @ xi)
        if normal:
            alpha[i] = math.atan2(float(w @ np.cross(xi, z)), float(w @ z)) / DEG
        else:  # w = (sin β, −sin α cos β, cos α cos β) in (x_i, z × x_i, z)
            beta[i] = math.asin(max(-1.0, min(1.0, float(w @ xi)))) / DEG
            alpha[i] = math.atan2(-float(w @ np.cross(z, xi)), float(w @ z)) / DEG
        F = F @ dh_transform(theta[i], d[i], a[i], alpha[i], beta[i])
    flange0, tool0 = chain.at_zero()
    d[N_JOINTS - 1] = float((flange0[:3, 3] - F[:3, 3]) @ F[:3, 2])
    F = F @ dh_transform(0.0, d[N_JOINTS - 1], 0.0, 0.0)
    tool = np.linalg.inv(F) @ tool0
    tool[3] = (0.0, 0.0, 0.0, 1.0)
    return DhOfChain(alpha_deg=alpha, a_mm=a, d_mm=d, theta_offset_deg=theta, beta_deg=beta, base=base, tool=tool)


@dataclass(frozen=True)
class UrdfRobot:
    """A URDF's arm in the project's terms: ``dh`` (its frames, :class:`DhOfChain`), ``limits_deg`` (6, 2)
    [lower, upper] (±inf: continuous), ``name``, ``chain`` (the URDF chain) and ``where`` (the file, for messages)."""

    name: str
    dh: DhOfChain
    limits_deg: FloatArray
    chain: UrdfChain
    where: str = "URDF"

    def model_fields(self) -> dict[str, Any]:
        """The keyword arguments of ``robocal.kinematics.RobotModel`` (deg, mm): the DH table with the tilts β, the
        base (DH frame 0 in the root link) and the tool (the end link in DH frame 6), so that its FK is the URDF's."""
        g = self.dh
        return {
            "name": self.name, "alpha_deg": _clean(_wrap(g.alpha_deg)), "a_mm": _clean(g.a_mm), "d_mm": _clean(g.d_mm),
            "theta_offset_deg": _clean(_wrap(g.theta_offset_deg)), "beta_deg": _clean(g.beta_deg),
            "tool_xyz_mm": _clean(g.tool[:3, 3]), "tool_rpy_deg": _clean(rpy_of(g.tool[:3, :3])),
            "base_xyz_mm": _clean(g.base[:3, 3]), "base_rpy_deg": _clean(rpy_of(g.base[:3, :3])),
        }

    def limits_json(self) -> dict[str, Any]:
        """``{"limits_deg": [[lo, hi] × 6]}`` for a robot JSON when every joint is limited, else ``{}``."""
        if not np.all(np.isfinite(self.limits_deg)):
            return {}
        return {"limits_deg": [[float(lo), float(hi)] for lo, hi in self.limits_deg]}


def chain_to_dh(chain: UrdfChain, where: str = "URDF", parallel_deg: float = PARALLEL_DEG) -> UrdfRobot:
    """The DH frames of ``chain`` with its name and limits; ``where`` names the file in messages."""
    return UrdfRobot(name=chain.name, dh=dh_of_chain(chain, where, parallel_deg), limits_deg=chain.limits_deg.copy(),
                     chain=chain, where=where)


def _wrap(v: FloatArray) -> FloatArray:
    """Angles (deg) into (−180, 180]."""
    out: FloatArray = 180.0 - np.mod(180.0 - v, 360.0)
    return out


def _clean(v: FloatArray) -> FloatArray:
    """Round-off below 1e-12 (deg or mm) to exactly 0 (a tool at the flange stays 'no tool')."""
    out: FloatArray = np.where(np.abs(v) < 1e-12, 0.0, v)
    return out


def load_urdf(path: str | Path) -> UrdfRobot:
    """Read a URDF file (at most 10 MB) and find its DH frames; every problem is one ValueError line naming the
    file (``RobotModel(**load_urdf(path).model_fields())`` is the model: robocal.kinematics.get_robot)."""
    p = Path(path)
    data = read_input(p, "URDF file", max_bytes=MAX_URDF_BYTES, size_hint="; a URDF is a few hundred kB")
    return chain_to_dh(parse_urdf(data, str(p)), str(p))
