"""The next measurement, planned before anything is measured, with the TCP accuracy it would give.

When a calibration could not support a kinematic correction (one tool orientation per plane, small patches, a
moved anchor…), the remedy is more informative poses. :func:`plan_next` plans them on the set-up the last
calibration found (its planes and one anchor): per plane, contact points spread over a patch around (and beyond)
the measured one, the tool tilted up to ``tilt_deg`` in varied directions, the dial aimed mid-stroke, joint
angles by IK on the nominal model from the nearest measured pose (reachable, converged, inside the stroke with
a margin). :func:`predicted_plan_accuracy` then forms the calibration problem those poses would give (readings
predicted by the nominal model: only their geometry matters), with the noise levels the last calibration
estimated and the prior, and states the predicted 1σ TCP error over the poses (:mod:`robocal.accuracy`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .accuracy import parameter_covariance, predicted_accuracy
from .data import Dataset
from .estimate import free_mask
from .geometry import tangent_basis
from .identifiability import analyse
from .kinematics import DEG, RobotModel, fk_jacobian
from .noise import NoiseLevels
from .problem import CalibrationProblem, ProblemConfig
from .result import CalibrationResult
from .sim import ik_position_z

FloatArray = NDArray[np.float64]

DEFAULT_STROKE_MM = (0.5, 12.0)


@dataclass(frozen=True)
class PlannedMeasurement:
    """Planned poses: joint angles (N, 6) deg, plane labels (N,), the dial readings the nominal model predicts
    (N,), and the predicted accuracy (RESULT.json ``accuracy`` layout) with what it assumed."""

    q_deg: FloatArray
    plane: NDArray[np.str_]
    dial_mm: FloatArray
    accuracy: dict[str, Any]
    assumptions: dict[str, Any]

    def poses_csv(self) -> str:
        """POSES.csv as ``robocal capture`` and the wizard's capture step read it: q1..q6, plane, pose_id."""
        lines = ["q1,q2,q3,q4,q5,q6,plane,pose_id"]
        count: dict[str, int] = {}
        for q, pl in zip(self.q_deg, self.plane, strict=True):
            count[str(pl)] = count.get(str(pl), 0) + 1
            lines.append(",".join(f"{v:.6f}" for v in q) + f",{pl},plan-{pl}-{count[str(pl)]:03d}")
        return "\n".join(lines) + "\n"


def _typed(result: Mapping[str, Any] | CalibrationResult) -> CalibrationResult:
    """The result typed (a RESULT.json dict is read here: RecordError naming the key that is missing or wrong)."""
    return result if isinstance(result, CalibrationResult) else CalibrationResult.from_json(result)


def plan_next(robot: RobotModel, result: Mapping[str, Any] | CalibrationResult, measured: Dataset, *, n_per_plane: int = 40,
              tilt_deg: float = 20.0, patch_scale: float = 1.5, stroke_mm: tuple[float, float] = DEFAULT_STROKE_MM,
              margin_mm: float = 1.5, seed: int = 0) -> tuple[FloatArray, NDArray[np.str_], FloatArray]:
    """Poses (q (N, 6), plane (N,), predicted dial reading (N,)) per plane of ``result`` with varied tool
    orientation, planned on the nominal model from the measured poses of that plane."""
    if n_per_plane < 1:
        raise ValueError(f"n_per_plane must be at least 1, got {n_per_plane}")
    rng = np.random.default_rng(seed)
    lo, hi = stroke_mm[0] + margin_mm, stroke_mm[1] - margin_mm
    if hi <= lo:
        raise ValueError(f"dial stroke {stroke_mm} leaves no room for a {margin_mm} mm margin")
    qs, labels, dials = [], [], []
    for pl in _typed(result).planes:
        label = pl.label
        sel = measured.plane == label
        if not sel.any():
            continue
        n = np.asarray(pl.normal, dtype=float)
        n /= np.linalg.norm(n)
        c = pl.offset_mm
        q_meas = measured.q_deg[sel]
        p, z, _, _ = fk_jacobian(robot, q_meas)
        contact = p - measured.D_mm[sel, None] * z
        e1, e2 = tangent_basis(n)
        uv = np.stack([(contact - contact.mean(axis=0)) @ e1, (contact - contact.mean(axis=0)) @ e2], axis=1)
        half = np.maximum(np.percentile(np.abs(uv), 95, axis=0), 20.0) * patch_scale
        centre = contact.mean(axis=0)
        centre = centre - (n @ centre - c) * n  # on the fitted plane
        got_q: list[FloatArray] = []
        got_d: list[FloatArray] = []
        for _ in range(20):  # batches until the plane has its poses
            if sum(len(g) for g in got_q) >= n_per_plane:
                break
            m = 3 * n_per_plane
            w = rng.uniform(-1.0, 1.0, (m, 2)) * half
            tilt = rng.uniform(0.0, tilt_deg, m) * DEG
            phi = rng.uniform(0.0, 2 * np.pi, m)
            zdir = -n[None] * np.cos(tilt)[:, None] + np.sin(tilt)[:, None] * (
                np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
            d_target = rng.uniform(lo, hi, m)
            target_contact = centre + w[:, :1] * e1 + w[:, 1:] * e2
            tcp = target_contact + d_target[:, None] * zdir
            near = np.argmin(np.linalg.norm(contact[None] - target_contact[:, None], axis=2), axis=1)
            seeds = q_meas[near]
            q, ok = ik_position_z(robot, tcp, zdir, seeds[:, 5] + rng.uniform(-20.0, 20.0, m), seed=seeds, iters=60)
            q, tcp_ok = q[ok], tcp[ok]
            if not len(q):
                continue
            p_new, z_new, _, _ = fk_jacobian(robot, q)
            D = (p_new @ n - c) / (z_new @ n)
            inside = (D > lo) & (D < hi) & (np.abs(q - seeds[ok]).max(axis=1) < 90.0)
            got_q.append(q[inside])
            got_d.append(D[inside])
            del tcp_ok
        if not got_q or sum(len(g) for g in got_q) < n_per_plane:
            found = sum(len(g) for g in got_q)
            raise ValueError(f"plane {label}: only {found} of {n_per_plane} planned poses are reachable with the tool "
                             f"tilted up to {tilt_deg:g}° inside the dial stroke; lower the tilt or the count")
        qs.append(np.concatenate(got_q)[:n_per_plane])
        dials.append(np.concatenate(got_d)[:n_per_plane])
        labels.append(np.full(n_per_plane, label))
    if not qs:
        raise ValueError("no plane of the result has measured poses to plan from")
    return np.concatenate(qs), np.concatenate(labels), np.concatenate(dials)


def predicted_plan_accuracy(robot: RobotModel, result: Mapping[str, Any] | CalibrationResult, q_deg: FloatArray, plane: NDArray[np.str_],
                            dial_mm: FloatArray, config: ProblemConfig | None = None,
                            noise: NoiseLevels | None = None) -> dict[str, Any]:
    """The TCP accuracy (RESULT.json ``accuracy`` layout) a calibration on these poses would reach: the
    problem's covariance with readings predicted by the nominal model on the result's set-up (one anchor: the
    first of the result), the given (or the result's estimated) noise levels and the result's prior."""
    r = _typed(result)
    anchor = r.anchors[0]
    a = np.asarray(anchor.position_mm, dtype=float)
    p, _, _, _ = fk_jacobian(robot, q_deg)
    L = np.linalg.norm(p - a, axis=1) - anchor.cable_offset_mm
    ds = Dataset.from_arrays(q_deg, L, dial_mm, plane, source="planned measurement")
    nz = r.noise
    if noise is None and nz is not None:
        # with nominal kinematics the estimated levels include the kinematic misfit: use the stated noise then
        lv = nz.stated if not r.corrected else nz
        noise = NoiseLevels(lv.sigma_L_mm, lv.sigma_D_mm, tuple(lv.sigma_q_deg))
    prior = r.model_selection.prior
    cfg = config or ProblemConfig()
    cfg = replace(cfg, anchor="shared", drift_order=0, auto_weights=False,
                  prior_len_mm=prior.prior_len_mm if prior is not None else cfg.prior_len_mm,
                  prior_ang_deg=prior.prior_ang_deg if prior is not None else cfg.prior_ang_deg)
    refs = {pl.label: np.asarray(pl.normal, dtype=float) for pl in r.planes}
    prob = CalibrationProblem(ds, robot, cfg, plane_refs=refs)
    if noise is not None:
        prob = prob.with_noise(*noise.astuple())
    x = prob.x0
    prob = prob.with_free(free_mask(prob, analyse(prob, x), "identifiable"))
    cov = parameter_covariance(prob, x, scaled=False)  # no residuals yet: the noise levels are the whole story
    return predicted_accuracy(prob, x, cov, q_deg)


def plan_measurement(robot: RobotModel, result: Mapping[str, Any] | CalibrationResult, measured: Dataset,
                     **kw: Any) -> PlannedMeasurement:
    """:func:`plan_next` and :func:`predicted_plan_accuracy` together (``result``: a RESULT.json dict or the typed
    result)."""
    r = _typed(result)
    accuracy_kw = {k: kw.pop(k) for k in ("config", "noise") if k in kw}
    q, plane, dial = plan_next(robot, r, measured, **kw)
    acc = predicted_plan_accuracy(robot, r, q, plane, dial, **accuracy_kw)
    assumptions = {
        "planes": [p.label for p in r.planes], "anchor": "one, at the last calibration's first anchor",
        "tilt_deg": kw.get("tilt_deg", 20.0), "poses_per_plane": kw.get("n_per_plane", 40),
        "noise": ("the stated sensor noise" if r.noise is None or not r.corrected
                  else "the levels the last calibration estimated"),
        "readings": "predicted by the nominal model (only the poses' geometry enters the covariance)",
    }
    return PlannedMeasurement(q, plane, dial, acc, assumptions)
