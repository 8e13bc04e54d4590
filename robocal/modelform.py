"""The calibrated model in forms other tools read: its joint chain, and the nearest standard DH table.

A calibrated model may carry Hayati tilts β (robocal.kinematics) that a standard DH table cannot hold. Every format
that can hold any joint placement (URDF, RESULT.json ``model.chain``) carries the model exactly; a format that holds
only DH (a DH CSV, a controller's DH table) gets the *nearest* standard DH: the 24 parameters whose TCP positions and
tool axes come closest (least squares) to the model's over the measured poses, and the TCP position difference that
remains there is what leaving the tilts out costs (computed on those poses, not estimated).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .kinematics import KIN_NAMES, KIN_UNITS, N_DH, N_JOINTS, RobotModel, fk_jacobian, frames, rpy_of

FloatArray = NDArray[np.float64]

AXIS_WEIGHT_MM = 500.0  # weight of the tool-axis difference (mm per unit): 1 mrad counts as 0.5 mm
REG_LEN_MM, REG_ANG_DEG = 5.0, 2.0  # the pull to the start: the plausibility bounds of a calibration (ProblemConfig)


def nearest_standard_dh(model: RobotModel, q_deg: FloatArray, iters: int = 20) -> tuple[RobotModel, dict[str, Any]]:
    """The standard DH model (β = 0) closest to ``model`` over the poses q (N, 6) deg, and what it costs there:
    ``{"tcp_rms_mm", "tcp_max_mm", "poses"}`` (TCP position difference, mm).

    Gauss–Newton started at the model's DH part, with a weak pull to that start (1 mm of residual per
    ``REG_LEN_MM`` / ``REG_ANG_DEG`` of change): where two axes are parallel a tilt is what standard DH can only
    mimic with an ill-conditioned, huge common-normal offset d (Hayati's reason for β), and the pull keeps the table
    physical; exactly dependent parameters (d2/d3 on parallel joints) are held by it too."""
    q = np.asarray(q_deg, dtype=float)
    p_ref, z_ref, _, _ = fk_jacobian(model, q)
    start = model.params.copy()
    cur = model.with_params(np.r_[start, np.zeros(N_JOINTS)])
    reg = 1.0 / np.where(np.asarray(KIN_UNITS[:N_DH]) == "deg", REG_ANG_DEG, REG_LEN_MM)
    for _ in range(iters):
        p, z, Jp, Jz = fk_jacobian(cur, q)
        r = np.concatenate([(p_ref - p).reshape(-1), AXIS_WEIGHT_MM * (z_ref - z).reshape(-1),
                            reg * (start - cur.params)])
        J = np.concatenate([Jp[:, :, :N_DH].reshape(-1, N_DH), AXIS_WEIGHT_MM * Jz[:, :, :N_DH].reshape(-1, N_DH),
                            np.diag(reg)])
        step = np.linalg.lstsq(J, r, rcond=None)[0]
        cur = cur.with_params(cur.params + step)
        if np.max(np.abs(step)) < 1e-10:
            break
    e = np.linalg.norm(fk_jacobian(cur, q)[0] - p_ref, axis=1)
    return cur, {"tcp_rms_mm": float(np.sqrt(np.mean(e**2))), "tcp_max_mm": float(e.max()), "poses": int(q.shape[0])}


def _frame(T: FloatArray) -> dict[str, Any]:
    r, p, y = rpy_of(T[:3, :3])
    return {"xyz_mm": [float(v) for v in T[:3, 3]], "rpy_deg": [float(np.degrees(v)) for v in (r, p, y)]}


def chain(model: RobotModel) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The joint frames at q = 0 in the robot's base frame, per joint ``{"joint", "xyz_mm", "rpy_deg", "axis"}`` (the
    frame the joint turns in: origin on its axis, z along it; fixed-axis roll-pitch-yaw; the axis as a unit vector),
    and the flange frame at q = 0 ``{"xyz_mm", "rpy_deg"}``. Any tool computes the forward kinematics from them
    (product of exponentials): T(q) = C_1·Rz(q_1)·C_1⁻¹ · C_2·Rz(q_2)·C_2⁻¹ ⋯ C_6·Rz(q_6)·C_6⁻¹ · C_flange · tool."""
    F = frames(model, np.zeros((1, N_JOINTS)))[0]  # (7, 4, 4): T_0 … T_6 at q = 0; joint i+1 turns about z of T_i
    joints = [{"joint": i + 1, **_frame(F[i]), "axis": [float(v) for v in F[i][:3, 2]]} for i in range(N_JOINTS)]
    return joints, _frame(F[N_JOINTS])


def model_section(model: RobotModel, std: FloatArray | None, free: NDArray[np.bool_] | None) -> dict[str, Any]:
    """RESULT.json ``model``: ``kind``, ``parameters`` [{name, joint, value, std, unit, estimated}] (the 30 kinematic
    parameters, KIN_NAMES order), ``chain`` and ``flange`` (:func:`chain`), ``tool`` {xyz_mm, rpy_deg}, ``base`` {xyz_mm, rpy_deg}."""
    vals = model.kin_params
    joints, flange = chain(model)
    params = []
    for k, name in enumerate(KIN_NAMES):
        s = None if std is None or not np.isfinite(std[k]) else float(std[k])
        params.append({"name": name, "joint": k % N_JOINTS + 1, "value": float(vals[k]), "std": s, "unit": KIN_UNITS[k],
                       "estimated": bool(free[k]) if free is not None else None})
    return {
        "kind": "dh+hayati" if model.has_tilt or (free is not None and bool(free[N_DH:].any())) else "dh",
        "meaning": "T = base · Π_i RotZ(q_i + theta_offset_i)·TransZ(d_i)·TransX(a_i)·RotX(alpha_i)·RotY(beta_i) · "
                   "tool (deg, mm); beta is Hayati's tilt of the next axis, 0 in a standard DH table",
        "parameters": params,
        "chain": joints,
        "flange": flange,
        "tool": {"xyz_mm": [float(v) for v in model.tool_xyz_mm], "rpy_deg": [float(v) for v in model.tool_rpy_deg]},
        "base": {"xyz_mm": [float(v) for v in model.base_xyz_mm], "rpy_deg": [float(v) for v in model.base_rpy_deg]},
    }


__all__ = ["AXIS_WEIGHT_MM", "chain", "model_section", "nearest_standard_dh"]
