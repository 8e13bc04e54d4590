"""Score a RESULT.json on any rows: predicted cable length and dial reading per sample (drift included)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from numpy.polynomial import legendre

from .data import Dataset
from .kinematics import RobotModel, fk_jacobian


def predict_arrays(result: dict[str, Any], ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """(L_pred, D_pred) in mm for every row of ``ds`` from a RESULT.json dictionary."""
    for key in ("dh", "anchors", "planes"):
        if key not in result:
            raise KeyError(f"missing key '{key}' (not a robocal RESULT.json?)")
    robot = RobotModel.from_dict({"name": str(result.get("robot", "robot")), "dh": result["dh"]}, where="RESULT.json")
    p, z, _, _ = fk_jacobian(robot, ds.q_deg)
    anchor_of: dict[str, tuple[np.ndarray, float]] = {}
    for a in result["anchors"]:
        for pl in a["planes"]:
            anchor_of[str(pl)] = (np.asarray(a["position_mm"], dtype=float), float(a["cable_offset_mm"]))
    plane_of = {str(pl["label"]): (np.asarray(pl["normal"], dtype=float), float(pl["offset_mm"])) for pl in result["planes"]}
    missing = sorted(set(ds.planes) - set(anchor_of))
    if missing:
        raise ValueError(f"planes {', '.join(missing)} are not in the calibration result (it has {', '.join(plane_of)})")
    labels = ds.plane.astype(str)
    a = np.stack([anchor_of[lab][0] for lab in labels])
    off = np.array([anchor_of[lab][1] for lab in labels])
    n = np.stack([plane_of[lab][0] for lab in labels])
    c = np.array([plane_of[lab][1] for lab in labels])
    drift = np.zeros(len(ds))
    dr = result.get("drift") or {}
    K = int(dr.get("order", 0) or 0)
    if K:
        for pl, coef in dr["coefficients_mm"].items():
            sel = labels == pl
            if not sel.any():
                continue
            lo, hi = dr["order_span"][pl]
            s = 2.0 * (ds.order[sel] - lo) / max(hi - lo, 1e-12) - 1.0
            drift[sel] = legendre.legvander(s, K)[:, 1:] @ np.asarray(coef, dtype=float)
    L_pred = np.linalg.norm(p - a, axis=1) - off - drift
    D_pred = (np.einsum("ij,ij->i", n, p) - c) / np.einsum("ij,ij->i", n, z)
    return L_pred, D_pred


def predict_rows(result: dict[str, Any], ds: Dataset) -> pd.DataFrame:
    """Table with row, plane, q1..q6, L, D, L_pred, D_pred (and the residuals)."""
    L_pred, D_pred = predict_arrays(result, ds)
    df = pd.DataFrame({"row": ds.row, "plane": ds.plane})
    if ds.sheet.any():
        df.insert(1, "sheet", ds.sheet)
    for i in range(6):
        df[f"q{i + 1}"] = ds.q_deg[:, i]
    df["L"] = ds.L_mm
    df["D"] = ds.D_mm
    df["L_pred"] = L_pred
    df["D_pred"] = D_pred
    df["L_residual"] = L_pred - ds.L_mm
    df["D_residual"] = D_pred - ds.D_mm
    return df
