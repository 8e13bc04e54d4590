"""Standard DH → URDF, with the joint value equal to the joint reading q_i the controller reports.

DH: F_i = F_{i-1}·Rz(q_i + θoff_i)·Tz(d_i)·Tx(a_i)·Rx(α_i). URDF link ``link<i>`` is F_{i-1}·Rz(q_i): joint i
rotates about the z axis of DH frame i−1, and its origin (from ``link<i-1>``, ``base_link`` = F_0 for i = 1) is
the rest of the previous DH transform, Rz(θoff_{i-1})·Tz(d_{i-1})·Tx(a_{i-1})·Rx(α_{i-1}). Since Rz commutes with
Tz, that origin is exactly xyz = (a·cos θoff, a·sin θoff, d), rpy = (α, 0, θoff) in URDF's fixed-axis roll-pitch-
yaw, so no Euler conversion (and no gimbal case) is involved. A Hayati tilt β (robocal.kinematics) appends
Ry(β) to that origin, which is then written through :func:`rpy_of`; a base frame is joint 1's origin (from
``base_link``). So the URDF is the calibrated model exactly, tilts included. Fixed joints: ``flange`` (link6 → DH frame 6) and
``tool`` (flange → ``tcp``, the tool transform; identity when the robot has no tool). Units: m and rad.

Joints are ``revolute`` with the robot file's limits, or ``continuous`` (URDF's revolute joint without limits)
when there are none; robocal knows no effort or velocity limits, so those attributes are placeholders.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from ..kinematics import N_JOINTS, RobotModel, rpy_matrix
from ..kinematics import rpy_of as rpy_of  # re-exported: the URDF writer's name for it (tests/data use it)

FloatArray = NDArray[np.float64]


def _f(v: float) -> str:
    """Shortest round-trip float text (full double precision)."""
    r = repr(float(v))
    return "0" if r in ("0.0", "-0.0") else r


def _comment(text: str) -> str:
    return "<!-- " + text.replace("--", "- -") + " -->"


def to_urdf(model: RobotModel, tool: FloatArray | None = None, limits_deg: FloatArray | None = None,
            name: str | None = None, notes: tuple[str, ...] = ()) -> str:
    """URDF text of ``model`` (DH in deg/mm) with the tool (4, 4, mm) as a fixed joint and optional limits (6, 2) deg.

    ``notes`` are written as XML comments at the top (provenance, significance gate).
    """
    al, a, d, off = (np.radians(model.alpha_deg), model.a_mm / 1000.0, model.d_mm / 1000.0,
                     np.radians(model.theta_offset_deg))
    robot_name = name or model.name
    out = ['<?xml version="1.0"?>']
    out += [_comment(n) for n in notes]
    out.append(f"<robot name={quoteattr(robot_name)}>")
    links = ["base_link"] + [f"link{i + 1}" for i in range(N_JOINTS)] + ["flange", "tcp"]
    out += [f"  <link name={quoteattr(n)}/>" for n in links]

    def origin(i: int) -> str:
        """Rz(θoff_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)·Ry(β_i) of DH joint i (0-based)."""
        xyz = (a[i] * math.cos(off[i]), a[i] * math.sin(off[i]), d[i])
        if model.beta_deg[i] == 0.0:
            rpy = (float(al[i]), 0.0, float(off[i]))
        else:
            R = rpy_matrix(np.array([model.alpha_deg[i], 0.0, model.theta_offset_deg[i]])) \
                @ rpy_matrix(np.array([0.0, model.beta_deg[i], 0.0]))
            rpy = rpy_of(R)
        return (f'<origin xyz="{_f(xyz[0])} {_f(xyz[1])} {_f(xyz[2])}" '
                f'rpy="{_f(rpy[0])} {_f(rpy[1])} {_f(rpy[2])}"/>')

    def base() -> str:
        if not model.has_base:
            return '<origin xyz="0 0 0" rpy="0 0 0"/>'
        t = model.base_xyz_mm / 1000.0
        r, p, y = np.radians(model.base_rpy_deg)
        return f'<origin xyz="{_f(t[0])} {_f(t[1])} {_f(t[2])}" rpy="{_f(r)} {_f(p)} {_f(y)}"/>'

    for i in range(N_JOINTS):
        parent = links[i]
        org = base() if i == 0 else origin(i - 1)
        if limits_deg is not None:
            lo, hi = np.radians(limits_deg[i])
            kind = "revolute"
            lim = f'\n    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="0" velocity="0"/>'
        else:
            kind, lim = "continuous", ""
        out.append(f'  <joint name="joint{i + 1}" type="{kind}">\n    <parent link="{parent}"/>\n'
                   f'    <child link="link{i + 1}"/>\n    {org}\n    <axis xyz="0 0 1"/>{lim}\n  </joint>')
    out.append(f'  <joint name="flange" type="fixed">\n    <parent link="link6"/>\n    <child link="flange"/>\n'
               f'    {origin(N_JOINTS - 1)}\n  </joint>')
    T = np.eye(4) if tool is None else np.asarray(tool, dtype=float)
    r, p, y = rpy_of(T[:3, :3])
    t = T[:3, 3] / 1000.0
    out.append(f'  <joint name="tool" type="fixed">\n    <parent link="flange"/>\n    <child link="tcp"/>\n'
               f'    <origin xyz="{_f(t[0])} {_f(t[1])} {_f(t[2])}" rpy="{_f(r)} {_f(p)} {_f(y)}"/>\n  </joint>')
    out.append("</robot>")
    return "\n".join(out) + "\n"
