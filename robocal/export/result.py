"""What export and compensation need from a RESULT.json: calibrated and nominal DH, uncertainty, tool, limits.

:func:`parse_result` reads the RESULT.json dictionary with :meth:`robocal.result.CalibrationResult.from_json` (the
whole result is validated); everything downstream takes a :class:`CalibratedKinematics`.

Keys used:

- ``dh`` (robot JSON ``dh`` list, the calibrated model) and ``dh_table`` (per joint ``alpha_deg``,
  ``delta_alpha_deg``, ``std_alpha_deg`` … ``theta_offset_deg``; nominal = value − delta; std may be null);
- ``model_selection.kinematics``: ``"nominal"`` means no kinematic calibration (→ :class:`NoCalibratedKinematics`);
- ``fixed_parameters`` [{name, reason}]; ``robot`` (preset name, or a robot JSON object);
- optional ``covariance`` {names, matrix} (free parameters, natural units deg/mm; the DH block is used),
  ``accuracy`` {tcp_rms_mm, ...}, ``tool`` {xyz_mm, rpy_deg} and ``limits_deg`` [[lo, hi] × 6] (also read from a
  ``robot`` object or a robot file, see :func:`robot_extras`).

Tool: TCP = flange · Trans(xyz_mm) · R(rpy_deg), R = Rz(yaw)·Ry(pitch)·Rx(roll) (URDF's fixed-axis roll-pitch-yaw);
absent → identity (TCP at the flange origin, tool z = flange z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..kinematics import DH_NAMES, N_JOINTS, RobotModel
from ..result import TABLE_KEYS, CalibrationResult, RecordError

FloatArray = NDArray[np.float64]

__all__ = ["TABLE_KEYS", "CalibratedKinematics", "NoCalibratedKinematics", "ResultError", "check_robot", "parse_result",
           "robot_extras", "rpy_matrix", "tool_matrix", "with_robot"]


class ResultError(ValueError):
    """A RESULT.json (or robot file) that cannot be used; the message names the file and the key."""


class NoCalibratedKinematics(ResultError):
    """The calibration kept the nominal kinematics: there is nothing to export or compensate."""


@dataclass(frozen=True)
class CalibratedKinematics:
    """The kinematic part of a calibration result.

    ``std`` (24,): 1σ per DH parameter (deg/mm), NaN where not estimated; ``cov`` (k, k) the DH block of the
    parameter covariance for ``cov_names`` (k DH names), or None when RESULT.json has none; ``fixed`` maps the
    names of parameters held at nominal to the reason; ``tool`` (4, 4) flange → TCP (mm), identity when not
    given (``tool_given`` False); ``limits_deg`` (6, 2) joint limits [lo, hi] as the controller reports q, or None.
    """

    robot: str
    nominal: RobotModel
    calibrated: RobotModel
    kinematics: str
    fixed: dict[str, str]
    std: FloatArray
    cov_names: tuple[str, ...] | None
    cov: FloatArray | None
    tool: FloatArray
    tool_given: bool
    limits_deg: FloatArray | None
    accuracy: dict[str, Any] | None
    source: str
    # RESULT.json ``standard_dh`` (the nearest standard DH of a tilted model and what it costs), or None
    standard_dh: dict[str, Any] | None = None

    @property
    def delta(self) -> FloatArray:
        """Calibrated − nominal, packed (24,) in DH_NAMES order (deg, mm)."""
        return np.asarray(self.calibrated.params - self.nominal.params, dtype=float)


def rpy_matrix(rpy_deg: Any) -> FloatArray:
    """Rotation (..., 3, 3) from roll, pitch, yaw (..., 3) in degrees: Rz(yaw)·Ry(pitch)·Rx(roll) (URDF rpy)."""
    a = np.radians(np.asarray(rpy_deg, dtype=float))
    cr, sr = np.cos(a[..., 0]), np.sin(a[..., 0])
    cp, sp = np.cos(a[..., 1]), np.sin(a[..., 1])
    cy, sy = np.cos(a[..., 2]), np.sin(a[..., 2])
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def tool_matrix(xyz_mm: Any, rpy_deg: Any) -> FloatArray:
    """Homogeneous flange → TCP transform (4, 4), mm."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy_deg)
    T[:3, 3] = np.asarray(xyz_mm, dtype=float)
    return T


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ResultError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _numbers(v: Any, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise ResultError(f"{where} must be a list of {n} numbers, got {v!r}")
    return [_number(x, f"{where}[{i}]") for i, x in enumerate(v)]


def _obj(v: Any, where: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ResultError(f"{where} must be an object, got {type(v).__name__}")
    return v


def _key(obj: dict[str, Any], key: str, where: str) -> Any:
    if key not in obj:
        raise ResultError(f"{where}: missing key '{key}'")
    return obj[key]


def robot_extras(obj: dict[str, Any], where: str) -> tuple[FloatArray | None, FloatArray | None]:
    """Optional ``tool`` {xyz_mm, rpy_deg} → (4, 4) and ``limits_deg`` [[lo, hi] × 6] → (6, 2) of a JSON object."""
    tool = None
    if obj.get("tool") is not None:
        t = _obj(obj["tool"], f"{where}: 'tool'")
        xyz = _numbers(t.get("xyz_mm", [0.0, 0.0, 0.0]), 3, f"{where}: tool.xyz_mm")
        rpy = _numbers(t.get("rpy_deg", [0.0, 0.0, 0.0]), 3, f"{where}: tool.rpy_deg")
        tool = tool_matrix(xyz, rpy)
    limits = None
    if obj.get("limits_deg") is not None:
        lim = obj["limits_deg"]
        if not isinstance(lim, list) or len(lim) != N_JOINTS:
            raise ResultError(f"{where}: 'limits_deg' must be a list of {N_JOINTS} [lower, upper] pairs")
        rows = [_numbers(p, 2, f"{where}: limits_deg[{i}]") for i, p in enumerate(lim)]
        for i, (lo, hi) in enumerate(rows):
            if not lo < hi:
                raise ResultError(f"{where}: limits_deg[{i}]: lower {lo} must be below upper {hi}")
        limits = np.asarray(rows, dtype=float)
    return tool, limits


def parse_result(obj: Any, where: str = "RESULT.json") -> CalibratedKinematics:
    """Validate a RESULT.json dictionary (:meth:`robocal.result.CalibrationResult.from_json`) and extract its
    kinematics (messages name ``where`` and the key).

    ``robot`` may also be a robot JSON object (its ``tool`` and ``limits_deg`` are read). Raises
    :class:`NoCalibratedKinematics` when ``model_selection.kinematics`` is ``"nominal"`` and :class:`ResultError`
    for missing keys, wrong types and inconsistent tables.
    """
    res = _obj(obj, where)
    name_v = res.get("robot", "robot")
    extras_src: dict[str, Any] = res
    if isinstance(name_v, dict):  # a robot JSON object instead of a preset name
        extras_src = {**res, **name_v}
        name_v = name_v.get("name", "robot")
        res = {**res, "robot": name_v}
    if not isinstance(name_v, str):
        raise ResultError(f"{where}: 'robot' must be a string or a robot object, got {name_v!r}")
    try:
        typed = CalibrationResult.from_json(res, where)
    except RecordError as exc:
        raise ResultError(str(exc)) from None
    kin = typed.model_selection.kinematics
    if kin == "nominal":
        raise NoCalibratedKinematics(
            f"{where}: no calibrated kinematics (model_selection.kinematics is 'nominal': the calibration kept the "
            "nominal DH and fitted only the sensor set-up); there is nothing to export or compensate"
        )
    try:
        calibrated = typed.calibrated_robot(f"{name_v} (calibrated)")
    except ValueError as exc:
        raise ResultError(f"{where}: {exc}") from None
    nominal = calibrated.with_params(typed.nominal_kin_params(), name=name_v)
    cov_names, cov = typed.covariance.dh_block() if typed.covariance is not None else (None, None)
    tool, limits = robot_extras(extras_src, where)
    return CalibratedKinematics(
        robot=name_v, nominal=nominal, calibrated=calibrated, kinematics=kin,
        fixed={p.name: p.reason for p in typed.fixed_parameters}, std=typed.std_params(), cov_names=cov_names,
        cov=cov, tool=np.eye(4) if tool is None else tool, tool_given=tool is not None, limits_deg=limits,
        accuracy=typed.accuracy.to_json() if typed.accuracy is not None else None, source=where,
        standard_dh=res.get("standard_dh") if isinstance(res.get("standard_dh"), dict) else None,
    )


def check_robot(kin: CalibratedKinematics, robot: RobotModel, where: str) -> None:
    """The nominal DH of ``robot`` must be the one RESULT.json was calibrated against (to 1e-6 deg/mm)."""
    diff = np.abs(robot.params - kin.nominal.params)
    bad = np.flatnonzero(diff > 1e-6)
    if bad.size:
        k = int(bad[0])
        raise ResultError(
            f"{where}: nominal {DH_NAMES[k]} = {robot.params[k]:.6g} differs from the nominal of {kin.source} "
            f"({kin.nominal.params[k]:.6g}); give the robot file the calibration was run with"
        )


def with_robot(kin: CalibratedKinematics, obj: dict[str, Any], where: str) -> CalibratedKinematics:
    """Take the tool and joint limits from a robot JSON object (after checking its nominal DH matches)."""
    try:
        robot = RobotModel.from_dict(obj, where=where)
    except ValueError as exc:
        raise ResultError(str(exc)) from None
    check_robot(kin, robot, where)
    tool, limits = robot_extras(obj, where)
    return replace(
        kin,
        tool=kin.tool if tool is None else tool,
        tool_given=kin.tool_given or tool is not None,
        limits_deg=kin.limits_deg if limits is None else limits,
    )
