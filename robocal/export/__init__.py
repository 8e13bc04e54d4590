"""Exports a controller can use from a calibration result: URDF, joint zero offsets, the DH table as CSV.

Pure functions: :func:`parse_result` (RESULT.json dict → :class:`CalibratedKinematics`), :func:`gate` (the
significance rule), then :func:`urdf_text`, :func:`joint_offsets_csv`, :func:`dh_csv` → text. :func:`export_text`
does all of it for one format (the CLI and the app call it).
"""

from __future__ import annotations

from .gate import FIXED, NO_SIGMA, NOT_SIGNIFICANT, SIGNIFICANT, UNGATED, Gate, gate
from .result import (
    CalibratedKinematics,
    NoCalibratedKinematics,
    ResultError,
    check_robot,
    parse_result,
    robot_extras,
    rpy_matrix,
    tool_matrix,
    with_robot,
)
from .tables import SIGN_CONVENTION, dh_csv, joint_offsets_csv, provenance
from .urdf import to_urdf

FORMATS = ("urdf", "joint-offsets", "dh-csv")

__all__ = [
    "FIXED", "FORMATS", "NOT_SIGNIFICANT", "NO_SIGMA", "SIGNIFICANT", "UNGATED", "SIGN_CONVENTION", "CalibratedKinematics", "Gate", "NoCalibratedKinematics", "ResultError",
    "base_frame_note", "check_robot", "dh_csv", "export_text", "gate", "joint_offsets_csv", "parse_result", "provenance",
    "robot_extras", "rpy_matrix", "to_urdf", "tool_matrix", "urdf_text", "with_robot",
]


def base_frame_note(kin: CalibratedKinematics, g: Gate) -> str:
    """One line for every export: the exported model's rigid offset against the nominal base frame over the measured
    poses (which ``robocal compensate`` leaves out), or that RESULT.json does not say."""
    from ..compensate import gauge_base_frame

    frame = gauge_base_frame(kin, g.model(kin))
    if frame is None:
        return ("Base frame: RESULT.json has no accuracy.gauge, so the rigid offset of this model against the nominal "
                "base frame is not known.")
    x, y, z = frame.xyz_mm
    r, p, w = frame.rpy_deg
    return (f"Base frame: this model is the calibration in its own base frame; against the nominal one it is offset "
            f"by {frame.shift_mm:.3f} mm at the work-zone centre and {frame.rotation_deg:.4f} deg (over {frame.over}; "
            f"xyz = {x:.3f}, {y:.3f}, {z:.3f} mm, rpy = {r:.4f}, {p:.4f}, {w:.4f} deg), a rigid offset a "
            "cable-and-dial rig cannot observe: robocal compensate leaves it out; register the base frame on the "
            "controller if needed.")


def urdf_text(kin: CalibratedKinematics, g: Gate, notes: tuple[str, ...] = ()) -> str:
    """The calibrated robot of ``g`` (gate off: as calibrated) as URDF, tool and limits included, with a provenance
    comment."""
    model = g.model(kin)
    return to_urdf(model, kin.tool, kin.limits_deg, name=kin.robot,
                   notes=(*provenance(kin), g.describe(), *notes,
                          "Joint values are the joint readings q the controller reports (rad); link<i> is DH frame "
                          "i-1 rotated by q_i about its z; tcp is the tool centre point.",
                          *(("Joint limits from the robot file; effort and velocity are placeholders (0): robocal "
                             "does not know them.",) if kin.limits_deg is not None else
                            ("No joint limits in the robot file: joints are continuous.",))))


def export_text(kin: CalibratedKinematics, fmt: str, n_sigma: float = 0.0) -> str:
    """The export of ``fmt`` (one of FORMATS) as text: the calibrated model (``n_sigma`` > 0: significance-gated)."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    g = gate(kin, n_sigma)
    notes = (base_frame_note(kin, g),)
    if fmt == "urdf":
        return urdf_text(kin, g, notes)
    if fmt == "joint-offsets":
        return joint_offsets_csv(kin, g, notes)
    if fmt == "dh-csv":
        return dh_csv(kin, g, notes)
    raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
