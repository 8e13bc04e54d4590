"""Predicted accuracy: how well the calibrated model places the TCP, from the parameter covariance.

The covariance of the free parameters is (J̃ᵀJ̃)⁻¹ of the weighted problem (priors included) at the solution,
times the a-posteriori variance factor of the clean rows (≈ 1 once the variance components have settled). Its
DH block, pushed through the TCP Jacobian A(q) = ∂p/∂θ (N, 3, k), gives the 1σ TCP position error per pose.

Gauge: a cable-and-plane rig cannot see where the robot base is (anchor and planes move with it), so a rigid
motion of all TCP positions is unobservable and not an error of the calibration. Errors are therefore stated
after the best rigid fit over the measured poses (the region): with R(q) the rigid-motion basis at the TCP
(δp = t + ω × p), the gauge-free error of any pose is B(q)·δθ with B(q) = A(q) − R(q)·C, C = (R_mᵀR_m)⁻¹R_mᵀA_m
over the measured poses m. C (6, k) is stored with the result so a prediction on new poses uses the same gauge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .kinematics import KIN_NAMES, RobotModel, fk_jacobian
from .noise import robust_mask
from .problem import CalibrationProblem

FloatArray = NDArray[np.float64]

# a parameter whose posterior variance is above this share of its prior variance is "set by the prior"
PRIOR_DOMINATED = 0.5


@dataclass(frozen=True)
class ParameterCovariance:
    """Covariance (k, k) of the free parameters ``names`` (natural units: deg, mm) at the solution."""

    names: tuple[str, ...]
    matrix: FloatArray
    variance_factor: float

    def std(self) -> FloatArray:
        return np.sqrt(np.maximum(np.diag(self.matrix), 0.0))

    def dh_block(self) -> tuple[list[int], FloatArray]:
        """Indices into KIN_NAMES and the DH sub-block of the covariance."""
        sel = [i for i, n in enumerate(self.names) if n in KIN_NAMES]
        return [KIN_NAMES.index(self.names[i]) for i in sel], self.matrix[np.ix_(sel, sel)]

    def to_dict(self) -> dict[str, Any]:
        return {"names": list(self.names), "matrix": self.matrix.tolist(), "variance_factor": self.variance_factor,
                "units": "deg for angles, mm for lengths"}


def parameter_covariance(prob: CalibrationProblem, x: FloatArray, clip: float = 5.0,
                         scaled: bool = True) -> ParameterCovariance:
    """(J̃ᵀJ̃)⁻¹ over the free parameters, scaled by the variance factor of the rows within ``clip`` robust σ
    (``scaled=False``: not scaled — a planned measurement has no residuals yet)."""
    r, J = prob.residual_and_jacobian(x)
    idx = np.flatnonzero(prob.free)
    Jf = J[:, idx]
    Ninv = np.linalg.pinv(Jf.T @ Jf, hermitian=True)
    if not scaled:
        return ParameterCovariance(tuple(prob.names[i] for i in idx), np.asarray(Ninv, dtype=float), 1.0)
    m = prob.data_rows
    keep = robust_mask(prob, r[:m], clip)  # readings left out are not kept
    h = np.sum((Jf[:m] @ Ninv) * Jf[:m], axis=1)
    red = float(np.sum(1.0 - h[keep]))
    s0 = float(np.sum(r[:m][keep] ** 2) / red) if red > 1 else 1.0
    return ParameterCovariance(tuple(prob.names[i] for i in idx), np.asarray(Ninv * s0, dtype=float), s0)


def with_prior_variance(cov: ParameterCovariance, names: list[str], prob: CalibrationProblem) -> ParameterCovariance:
    """The covariance with parameters held at nominal added, each with its prior variance (they are not
    estimated, so their error is what the prior says it is), uncorrelated with the rest. Only kinematic parameters
    have a prior (and reach the TCP): a weakly determined set-up parameter held at its start is left out."""
    extra = [n for n in names if n not in cov.names and n in KIN_NAMES]
    if not extra:
        return cov
    k = len(cov.names)
    M = np.zeros((k + len(extra), k + len(extra)))
    M[:k, :k] = cov.matrix
    for i, n in enumerate(extra):
        M[k + i, k + i] = float(prob.prior_sigma[prob.names.index(n)]) ** 2
    return ParameterCovariance(cov.names + tuple(extra), M, cov.variance_factor)


def rigid_basis(p: FloatArray) -> FloatArray:
    """δp = t + ω × p: basis (N, 3, 6) of the rigid motions at TCP positions p (N, 3) mm (ω in rad)."""
    n = p.shape[0]
    B = np.zeros((n, 3, 6))
    B[:, :, :3] = np.eye(3)
    # ω × p = −[p]× ω
    B[:, 0, 4], B[:, 0, 5] = p[:, 2], -p[:, 1]
    B[:, 1, 3], B[:, 1, 5] = -p[:, 2], p[:, 0]
    B[:, 2, 3], B[:, 2, 4] = p[:, 1], -p[:, 0]
    return B


def tcp_jacobian(robot: RobotModel, q_deg: FloatArray, dh_index: list[int]) -> tuple[FloatArray, FloatArray]:
    """TCP positions (N, 3) mm and ∂p/∂θ (N, 3, k) for the DH parameters ``dh_index``."""
    p, _, Jp, _ = fk_jacobian(robot, q_deg)
    return p, Jp[:, :, dh_index]


def gauge_map(robot: RobotModel, q_region: FloatArray, dh_index: list[int]) -> FloatArray:
    """C (6, k): the rigid motion that best absorbs a DH perturbation over the poses ``q_region``."""
    p, A = tcp_jacobian(robot, q_region, dh_index)
    R = rigid_basis(p - p.mean(axis=0)).reshape(-1, 6)
    C, *_ = np.linalg.lstsq(R, A.reshape(-1, len(dh_index)), rcond=None)
    return np.asarray(C, dtype=float)


def pose_covariance(robot: RobotModel, q_deg: FloatArray, dh_index: list[int], cov_dh: FloatArray,
                    C: FloatArray | None, centre: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """TCP positions (N, 3) and their gauge-free 1σ covariance (N, 3, 3) mm² for DH covariance ``cov_dh``."""
    p, A = tcp_jacobian(robot, q_deg, dh_index)
    if C is not None and centre is not None:
        A = A - rigid_basis(p - centre) @ C
    return p, np.asarray(A @ cov_dh @ A.transpose(0, 2, 1), dtype=float)


def predicted_accuracy(prob: CalibrationProblem, x: FloatArray, cov: ParameterCovariance,
                       q_region: FloatArray) -> dict[str, Any]:
    """RESULT.json ``accuracy``: predicted 1σ TCP position error over the measured poses, gauge removed."""
    dh_index, cov_dh = cov.dh_block()
    lo, hi = q_region.min(axis=0), q_region.max(axis=0)
    over = {"poses": int(q_region.shape[0]), "joint_range_deg": [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)],
            "meaning": "1σ TCP position error predicted over the measured poses, after the best rigid fit (the "
                       "base-frame position a cable-and-plane rig cannot observe)"}
    if not dh_index:
        return {"tcp_rms_mm": None, "tcp_p95_mm": None, "over": over,
                "reason": "no kinematic parameter was estimated: the TCP accuracy is that of the nominal model, which "
                          "these data do not determine; the set-up alone was calibrated"}
    robot = prob.robot_of(x)
    C = gauge_map(robot, q_region, dh_index)
    centre = tcp_jacobian(robot, q_region, dh_index)[0].mean(axis=0)
    _, S = pose_covariance(robot, q_region, dh_index, cov_dh, C, centre)
    per_pose = np.sqrt(np.maximum(np.einsum("nii->n", S), 0.0))
    prior_var = prob.prior_sigma[dh_index] ** 2
    share = np.diag(cov_dh) / prior_var
    by_prior = [KIN_NAMES[i] for i, s in zip(dh_index, share, strict=True) if s > PRIOR_DOMINATED]
    out: dict[str, Any] = {
        "tcp_rms_mm": float(np.sqrt(np.mean(per_pose**2))),
        "tcp_p95_mm": float(np.percentile(per_pose, 95)),
        "tcp_max_mm": float(per_pose.max()),
        "over": over,
        "set_by_prior": by_prior,
        "gauge": {"dh_names": [KIN_NAMES[i] for i in dh_index], "rigid_from_params": C.tolist(),
                  "centre_mm": [float(v) for v in centre],
                  "meaning": "δ(rigid motion: t mm, ω rad about centre) = rigid_from_params · δθ; subtracted from "
                             "every pose's TCP error"},
    }
    if by_prior:
        out["note"] = ("the prediction for " + ", ".join(by_prior) + " rests mainly on the prior (the data determine "
                       "them weakly): measuring with more varied tool orientations would tighten it")
    return out


def predict_tcp(result: dict[str, Any], q_deg: FloatArray, where: str = "RESULT.json") -> tuple[FloatArray, FloatArray | None]:
    """Calibrated TCP positions (N, 3) mm in the robot base frame for joint angles q (N, 6) deg, and their 1σ
    (N, 3) mm from the result's covariance in the result's gauge (None when no kinematic parameter was
    estimated). Uses RESULT.json ``dh`` (and the robot's tool), ``covariance`` and ``accuracy.gauge``."""
    q = np.asarray(q_deg, dtype=float)
    tool = result.get("tool", result.get("robot_tool"))
    robot = RobotModel.from_dict({"name": str(result.get("robot", "robot")), "dh": result["dh"],
                                  **({"tool": tool} if tool is not None else {}),
                                  **({"base": result["robot_base"]} if "robot_base" in result else {})}, where=where)
    acc = result.get("accuracy") or {}
    gauge = acc.get("gauge")
    cov = result.get("covariance")
    p = fk_jacobian(robot, q)[0]
    if not gauge or not cov:
        return p, None
    names = [str(n) for n in gauge["dh_names"]]
    cov_names = [str(n) for n in cov["names"]]
    missing = [n for n in names if n not in cov_names]
    if missing:
        raise ValueError(f"{where}: covariance has no entry for {', '.join(missing)}")
    sel = [cov_names.index(n) for n in names]
    C_all = np.asarray(cov["matrix"], dtype=float)
    cov_dh = C_all[np.ix_(sel, sel)]
    dh_index = [KIN_NAMES.index(n) for n in names]
    C = np.asarray(gauge["rigid_from_params"], dtype=float)
    centre = np.asarray(gauge["centre_mm"], dtype=float)
    _, S = pose_covariance(robot, q, dh_index, cov_dh, C, centre)
    return p, np.sqrt(np.maximum(np.einsum("nii->ni", S), 0.0))
