"""Results → Export of the wizard (no streamlit): the calibrated robot as URDF, the joint zero-offset changes, the
DH table as CSV, and "Compensate a program" (uploaded targets → corrected joints), all through the core's one
path (``robocal.export.export_text``, ``robocal.compensate.compensate`` / ``corrected_csv``,
``robocal.targets_io.parse_targets``). The session's robot supplies the tool and joint limits (as ``robocal
export --robot`` does); messages are the core's one-line messages.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from robocal.compensate import Compensation, Targets, compensate, corrected_csv, predicted_sigma_mm, summary
from robocal.export import CalibratedKinematics, export_text, parse_result, with_robot
from robocal.targets_io import parse_targets

MAX_TARGETS_BYTES = 20_000_000
EXPORTS = {  # format → (button label, file suffix, mime type, what it is)
    "urdf": ("URDF (ROS, simulators)", "robot.urdf", "application/xml",
             "the calibrated robot: DH frames as joint origins, the tool as a fixed joint"),
    "joint-offsets": ("Joint zero offsets (CSV)", "joint-offsets.csv", "text/csv",
                      "per joint, the change to enter in the controller's zero (mastering) offset, in degrees"),
    "dh-csv": ("DH table (CSV)", "dh.csv", "text/csv", "the calibrated DH table with the changes and their 1σ"),
}


def kinematics(result: Mapping[str, Any], robot: Mapping[str, Any] | None, run: str) -> CalibratedKinematics:
    """The calibrated kinematics of a run, with the session robot's tool and joint limits; ValueError (one line)
    when the run has none (nominal kinematics kept) or the result does not match the robot."""
    kin = parse_result(dict(result), where=f"results/{run}.json")
    if robot is not None:
        kin = with_robot(kin, dict(robot), "the session's robot")
    return kin


def export_file(result: Mapping[str, Any], robot: Mapping[str, Any] | None, run: str, fmt: str) -> bytes:
    """The export of ``fmt`` (URDF, joint offsets, DH CSV): the calibrated model as it is, as ``robocal export``
    (no significance gate: the same robot the compensated program uses)."""
    return export_text(kinematics(result, robot, run), fmt).encode("utf-8")


@dataclass(frozen=True)
class CompensatedProgram:
    """An uploaded program compensated: the targets, the per-target result, and the corrected file (None when a
    target cannot be compensated: then ``failures`` says which and why, and no file is offered)."""

    targets: Targets
    comp: Compensation
    corrected: bytes | None
    failures: tuple[str, ...]
    summary: tuple[str, ...] = ()  # what it gives, in sentences (robocal.compensate.summary)


def compensate_upload(result: Mapping[str, Any], robot: Mapping[str, Any] | None, run: str, data: bytes,
                      filename: str) -> CompensatedProgram:
    """Corrected joints for an uploaded TARGETS.csv (joint targets q1..q6, or Cartesian x_mm..rz_deg) on the run's
    calibrated model in the base frame closest to the nominal one (as ``robocal compensate``); ValueError naming
    file, row and column for a bad file."""
    if len(data) > MAX_TARGETS_BYTES:
        raise ValueError(f"{filename}: {len(data) / 1e6:.1f} MB is larger than the {MAX_TARGETS_BYTES // 1_000_000} "
                         "MB limit for a program")
    kin = kinematics(result, robot, run)
    targets = parse_targets(data, filename)
    comp = compensate(kin, targets)
    failures = tuple(f"{filename}: {line}" for line in comp.failures())
    text = corrected_csv(comp, targets) if not failures else None
    return CompensatedProgram(targets, comp, None if text is None else text.encode("utf-8"), failures,
                              tuple(summary(comp, predicted_sigma_mm(kin, comp.q))))
