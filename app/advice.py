"""What the Results page tells a technician when no kinematic correction is supported: why, in words, from the
data and the identifiability / model-choice results, and the next measurement, planned before measuring
(``robocal.nextplan.plan_measurement``: poses per plane with varied tool orientation and one anchor, by IK on the
nominal model, with the TCP accuracy that measurement is predicted to give). No streamlit here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from robocal.data import Dataset
from robocal.kinematics import DH_NAMES, RobotModel, fk_jacobian
from robocal.nextplan import PlannedMeasurement, plan_measurement
from robocal.result import CalibrationResult

ONE_ORIENTATION_DEG = 3.0  # the tool axis varied less than this within every plane: "one tool orientation"
PARALLEL_DEG = 15.0  # plane normals all within this of each other: "the planes are nearly parallel"
SMALL_PATCH = 0.1  # touched patch (largest extent) below this share of the robot's reach: "small patches"
PLAN_PER_PLANE = 40
PLAN_TILT_DEG = 20.0


def reach_mm(robot: RobotModel) -> float:
    """A rough reach: the sum of the DH lengths |a| + |d| (mm)."""
    return float(np.sum(np.abs(robot.a_mm)) + np.sum(np.abs(robot.d_mm)))


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    c = abs(float(u @ v)) / max(float(np.linalg.norm(u) * np.linalg.norm(v)), 1e-12)
    return float(np.degrees(np.arccos(min(c, 1.0))))


def _mean(vals: tuple[float | None, ...]) -> float:
    """Mean of a ``cv_rmse_mm`` list (a fold without a value counts as NaN)."""
    return float(np.mean(np.asarray(vals, dtype=float)))


def _typed(result: Mapping[str, Any] | CalibrationResult) -> CalibrationResult:
    return result if isinstance(result, CalibrationResult) else CalibrationResult.from_json(result)


def why_no_correction(result: Mapping[str, Any] | CalibrationResult, ds: Dataset, robot: RobotModel,
                      anchor_said: bool = False) -> list[str]:
    """Reasons, in words and with the measured numbers, why these data support no kinematic correction (the
    causes a technician can change first; an empty list when none of the known causes applies). ``anchor_said``:
    the verdict already says that the anchor moved (it is not repeated)."""
    out: list[str] = []
    r = _typed(result)
    planes = r.planes
    used = ds.plane_subset([p.label for p in planes]) if planes else ds
    if len(used):
        p, z, _, _ = fk_jacobian(robot, used.q_deg)
        spreads, extents = [], []
        for lab in used.planes:
            m = used.plane == lab
            zm = z[m]
            mean = zm.mean(axis=0)
            mean /= max(float(np.linalg.norm(mean)), 1e-12)
            spreads.append(float(np.percentile(np.degrees(np.arccos(np.clip(zm @ mean, -1.0, 1.0))), 95)))
            c = p[m] - used.D_mm[m, None] * zm
            c0 = c - c.mean(axis=0)
            if len(c0) >= 3:
                axes = np.linalg.svd(c0, full_matrices=False)[2][:2]
                extents.append(float(np.ptp(c0 @ axes.T, axis=0).max()))
        if spreads and max(spreads) < ONE_ORIENTATION_DEG:
            by = f"by {max(spreads):.1f}° at most" if max(spreads) >= 0.1 else "by less than 0.1°"
            out.append(f"One tool orientation per plane: in every plane the tool pointed the same way (its axis varied "
                       f"{by} over 95 % of the poses). Poses with the tool tilted 10–20° in different directions "
                       "are what separates the wrist and arm errors from the set-up.")
        reach = reach_mm(robot)
        if extents and max(extents) < SMALL_PATCH * reach:
            out.append(f"Small patches: the touched areas are at most {max(extents):.0f} mm across, against a reach "
                       f"of about {reach:.0f} mm; larger patches see more of the arm's geometry.")
    normals = [np.asarray(p.normal, dtype=float) for p in planes]
    if len(normals) >= 2:
        worst = max(_angle(a, b) for i, a in enumerate(normals) for b in normals[i + 1:])
        if worst < PARALLEL_DEG:
            out.append(f"Nearly parallel planes: the fitted planes differ in orientation by {worst:.1f}° at most, so "
                       "the dial constrains the tool tip in almost one direction only; planes at clearly different "
                       "angles (e.g. 0°, 45°, 90°) constrain it in three.")
    evidence = r.model_selection.evidence
    anchor = evidence.anchor
    if anchor is not None and anchor.choice == "per-plane" and not anchor_said:
        cv = anchor.cv_rmse_mm or {}
        nums = ""
        if cv.get("per-plane") and cv.get("shared"):
            nums = (f" (one anchor per plane predicts held-out cable lengths to {_mean(cv['per-plane']):.3f} mm, "
                    f"one shared anchor to {_mean(cv['shared']):.3f} mm)")
        out.append("The drawstring anchor moved between the planes" + nums + ": every plane then needs its own "
                   "anchor position, which absorbs much of what the cable says about the arm. Keep the sensor fixed "
                   "for all planes of the next measurement.")
    verdicts = [v for v in r.identifiability.verdicts if v.name in DH_NAMES]
    weak = [v.name for v in verdicts if v.status == "weak"]
    fixed = [v.name for v in verdicts if v.status == "fixed"]
    if weak or fixed:
        out.append(f"Of the 24 DH parameters, {len(weak)} are only weakly determined by these data and {len(fixed)} "
                   "not at all (each is compensated by others: changing it changes no reading).")
    cv = (evidence.kinematics.cv_rmse_mm if evidence.kinematics is not None else None) or {}
    if "nominal" in cv and len(cv) > 1:
        best = min((k for k in cv if k != "nominal"), key=lambda k: _mean(cv[k]))
        which = "all determinable" if best == "identifiable" else "the well-determined"
        out.append(f"On held-out folds the best correction ({which} parameters) predicted the cable lengths to "
                   f"{_mean(cv[best]):.3f} mm against "
                   f"{_mean(cv['nominal']):.3f} mm with the nominal robot: not a reliable improvement, so the "
                   "nominal kinematics were kept.")
    return out


@dataclass(frozen=True)
class NextMeasurement:
    """The planned measurement (POSES.csv for the Capture step) and what it is predicted to give."""

    plan: PlannedMeasurement
    per_plane: int
    tilt_deg: float

    @property
    def predicted_rms_mm(self) -> float | None:
        v = self.plan.accuracy.get("tcp_rms_mm")
        return None if v is None else float(v)

    def poses_csv(self) -> bytes:
        return self.plan.poses_csv().encode("utf-8")

    def sentence(self) -> str:
        acc = self.plan.accuracy
        planes = ", ".join(dict.fromkeys(str(p) for p in self.plan.plane.tolist()))
        head = (f"Measure {self.per_plane} poses on each plane ({planes}) with the tool tilted up to "
                f"{self.tilt_deg:g}° in varied directions, the drawstring anchor in one place for all planes")
        if acc.get("tcp_rms_mm") is None:
            return head + "."
        return (head + f": the calibration is predicted to place the tool tip to {acc['tcp_rms_mm']:.3f} mm RMS "
                f"({acc['tcp_p95_mm']:.3f} mm for 95 % of these poses), before anything is measured.")


def next_measurement(result: Mapping[str, Any] | CalibrationResult, ds: Dataset, robot: RobotModel, per_plane: int = PLAN_PER_PLANE,
                     tilt_deg: float = PLAN_TILT_DEG) -> NextMeasurement:
    """The next measurement planned on the run's fitted planes from the measured poses (ValueError when the
    planner finds no such poses: its message says which plane and what to lower)."""
    plan = plan_measurement(robot, _typed(result), ds, n_per_plane=int(per_plane), tilt_deg=float(tilt_deg))
    return NextMeasurement(plan, int(per_plane), float(tilt_deg))
