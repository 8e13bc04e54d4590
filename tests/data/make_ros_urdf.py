"""Write ROS-Industrial-style URDFs of DH robots by hand-composing link frames (tests/data/UR5.urdf, HSR-JR680.urdf).

    PYTHONPATH=. python tests/data/make_ros_urdf.py        # rewrites both files

As ROS descriptions do (not as robocal's DH export does): each link frame sits on its joint's axis but is turned
so the joint turns about the link's x or y (some about −y), moved along the axis (UR's shoulder and elbow offsets),
the root ``base_link`` is 20 mm below DH frame 0 and turned 180° about it (UR's base_link vs base), a fixed
``base_link_inertia`` is folded in before joint 1, a fixed side branch ``base`` is ignored, the ``flange`` link
has x out of the flange and ``tool0`` z out of it (REP 199). Link i's frame is F_{i-1}(q)·Rz(q_i)·C_i, with F the
DH frames and C_i = Tz(s_i)·Rz(φ_i)·R_i, R_i taking the written axis onto z, so joint i's origin is
C_{i-1}⁻¹·A_{i-1}(0)·C_i and the URDF's q = 0 is the DH table's. Independent of robocal.urdf_in (the reader
under test): 4×4 products here, angles written at full precision.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from robocal.export.urdf import _f, rpy_of
from robocal.kinematics import PRESETS, RobotModel

HERE = Path(__file__).resolve().parent


def rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    R = {"x": [[1, 0, 0], [0, c, -s], [0, s, c]], "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
         "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    T = np.eye(4)
    T[:3, :3] = R
    return T


def trans(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def dh(model: RobotModel, i: int, beta_deg: float = 0.0) -> np.ndarray:
    """A_i at q = 0 (0-based i): Rz(θoff)·Tz(d)·Tx(a)·Rx(α)·Ry(β)."""
    return (rot("z", model.theta_offset_deg[i]) @ trans(0, 0, model.d_mm[i]) @ trans(model.a_mm[i], 0, 0)
            @ rot("x", model.alpha_deg[i]) @ rot("y", beta_deg))


# the written axis → a rotation taking it onto z (C_i's R_i)
ONTO_Z = {"0 1 0": rot("x", 90.0), "0 -1 0": rot("x", -90.0), "1 0 0": rot("y", -90.0), "0 0 1": np.eye(4)}


def origin(T: np.ndarray) -> str:
    r, p, y = rpy_of(T[:3, :3])
    t = T[:3, 3] / 1000.0
    return f'<origin xyz="{_f(t[0])} {_f(t[1])} {_f(t[2])}" rpy="{_f(r)} {_f(p)} {_f(y)}"/>'


def link(name: str) -> str:
    return (f'  <link name="{name}">\n    <visual><geometry><mesh filename="package://robot_description/meshes/'
            f'{name}.dae"/></geometry></visual>\n    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" '
            'ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>\n  </link>')


def joint(name: str, kind: str, parent: str, child: str, T: np.ndarray, axis: str | None = None) -> str:
    out = f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    out += f"    {origin(T)}\n"
    if axis is not None:
        out += f'    <axis xyz="{axis}"/>\n    <limit lower="{_f(-2 * math.pi)}" upper="{_f(2 * math.pi)}" effort="150" velocity="3.15"/>\n'
    return out + "  </joint>"


ROOT_IN_F0 = trans(0, 0, -20.0) @ rot("z", 180.0)  # base_link in DH frame 0: 20 mm below it, turned 180°


def ros_urdf(model: RobotModel, names: list[str], axes: list[str], spins_deg: list[float], shifts_mm: list[float],
             root_in_f0: np.ndarray = ROOT_IN_F0, beta_deg: list[float] | None = None) -> str:
    """The URDF text; ``beta_deg`` (6,) adds Hayati tilts Ry(β_i) to the DH transforms (the test of tilted axes)."""
    beta = [0.0] * 6 if beta_deg is None else beta_deg
    C = [trans(0, 0, s) @ rot("z", phi) @ ONTO_Z[ax] for ax, phi, s in zip(axes, spins_deg, shifts_mm, strict=True)]
    inertia_in_root = rot("z", 180.0)
    out = ['<?xml version="1.0"?>', f"<!-- ROS-Industrial-style description of the {model.name} preset, written by "
           "tests/data/make_ros_urdf.py -->", f'<robot name="{model.name}">']
    links = ["base_link", "base_link_inertia", *names, "flange", "tool0", "base"]
    out += [link(n) for n in links]
    out.append(joint("base_link-base", "fixed", "base_link", "base", rot("z", 180.0)))
    out.append(joint("base_link-base_link_inertia", "fixed", "base_link", "base_link_inertia", inertia_in_root))
    parent = "base_link_inertia"
    f0_in_parent = np.linalg.inv(root_in_f0 @ inertia_in_root)
    for i in range(6):
        O = f0_in_parent @ C[0] if i == 0 else np.linalg.inv(C[i - 1]) @ dh(model, i - 1, beta[i - 1]) @ C[i]
        out.append(joint(f"{names[i]}_joint", "revolute", parent, names[i], O, axes[i]))
        parent = names[i]
    flange_in_f6 = rot("y", -90.0)  # x out of the flange
    out.append(joint(f"{names[5]}-flange", "fixed", names[5], "flange", np.linalg.inv(C[5]) @ dh(model, 5, beta[5]) @ flange_in_f6))
    out.append(joint("flange-tool0", "fixed", "flange", "tool0", np.linalg.inv(flange_in_f6)))  # z out, = DH frame 6
    out.append("</robot>")
    return "\n".join(out) + "\n"


def ur5() -> str:
    return ros_urdf(PRESETS["UR5"], ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
                                   "wrist_3_link"],
                  axes=["0 0 1", "0 1 0", "0 1 0", "0 -1 0", "1 0 0", "0 1 0"], spins_deg=[0.0, 90.0, 0.0, 180.0, -90.0, 0.0],
                  shifts_mm=[0.0, 135.85, -119.7, 0.0, 0.0, 0.0])


def hsr() -> str:
    return ros_urdf(PRESETS["HSR-JR680"], [f"link_{i}" for i in range(1, 7)],
                   axes=["0 0 1", "0 1 0", "0 -1 0", "1 0 0", "0 1 0", "1 0 0"], spins_deg=[90.0, 0.0, 90.0, 0.0, 180.0, -90.0],
                   shifts_mm=[-300.0, 120.0, 0.0, -450.0, 0.0, 60.0])


def main() -> None:
    (HERE / "UR5.urdf").write_text(ur5())
    (HERE / "HSR-JR680.urdf").write_text(hsr())


if __name__ == "__main__":
    main()
