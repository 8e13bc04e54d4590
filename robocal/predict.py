"""Score a RESULT.json on any rows: predicted cable length and dial reading per sample (drift included).

The RESULT.json is validated first (:func:`check_result`): every malformed field gives one ValueError line naming
the file (``where``) and the field, e.g. ``r.json: anchors[0].position_mm must be 3 finite numbers, got 5``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .geometry import drift_basis, scaled_order
from .kinematics import RobotModel, fk_jacobian
from .result import MAX_DRIFT_ORDER, FittedSetup

FloatArray = NDArray[np.float64]
__all__ = ["MAX_DRIFT_ORDER", "check_result", "predict_arrays", "predict_rows", "prediction_columns"]


@dataclass(frozen=True)
class _Setup:
    robot: RobotModel
    anchor_of: dict[str, tuple[FloatArray, float]]  # plane → (anchor position (3,) mm, cable offset mm)
    plane_of: dict[str, tuple[FloatArray, float]]  # plane → (unit-length normal (3,), offset mm)
    drift_order: int
    drift_coef: dict[str, FloatArray]  # plane → (K,) mm
    drift_span: dict[str, tuple[float, float]]  # plane → (lo, hi) of the sample order


def check_result(result: Any, where: str = "RESULT.json") -> _Setup:
    """Validate the parts of a RESULT.json that prediction uses (``dh``, ``anchors``, ``planes`` and ``drift``,
    read as :class:`robocal.result.FittedSetup`: the same records and messages as the whole result)."""
    fs = FittedSetup.from_json(result, where)
    robot = fs.robot_model(str(result.get("robot", "robot")))
    plane_of: dict[str, tuple[FloatArray, float]] = {}
    for pl in fs.planes:
        normal = np.asarray(pl.normal, dtype=float)
        norm = float(np.linalg.norm(normal))
        plane_of[pl.label] = (normal / norm, pl.offset_mm / norm)
    anchor_of: dict[str, tuple[FloatArray, float]] = {}
    for a in fs.anchors:
        for lab in a.planes:
            anchor_of[lab] = (np.asarray(a.position_mm, dtype=float), a.cable_offset_mm)
    dr = fs.drift
    order = dr.order if dr is not None else 0
    coef: dict[str, FloatArray] = {}
    span: dict[str, tuple[float, float]] = {}
    if dr is not None and order:
        assert dr.coefficients_mm is not None and dr.order_span is not None  # Drift.check
        for label, c in dr.coefficients_mm.items():
            coef[label] = np.asarray(c, dtype=float)
            lo, hi = dr.order_span[label]
            span[label] = (lo, hi)
    return _Setup(robot, anchor_of, plane_of, order, coef, span)


def predict_arrays(result: Any, ds: Dataset, where: str = "RESULT.json") -> tuple[FloatArray, FloatArray]:
    """(L_pred, D_pred) in mm, each (N,), for every row of ``ds`` from a RESULT.json dictionary."""
    st = check_result(result, where)
    labels = ds.plane.astype(str)
    missing = sorted(set(ds.planes) - set(st.anchor_of))
    if missing:
        raise ValueError(
            f"{where}: planes {', '.join(missing)} of {ds.source or 'the data'} are not in the calibration result "
            f"(it has {', '.join(st.anchor_of)})"
        )
    p, z, _, _ = fk_jacobian(st.robot, ds.q_deg)
    a = np.stack([st.anchor_of[lab][0] for lab in labels]) if len(ds) else np.zeros((0, 3))
    off = np.array([st.anchor_of[lab][1] for lab in labels])
    n = np.stack([st.plane_of[lab][0] for lab in labels]) if len(ds) else np.zeros((0, 3))
    c = np.array([st.plane_of[lab][1] for lab in labels])
    drift = np.zeros(len(ds))
    K = st.drift_order
    for pl, coef in st.drift_coef.items():
        sel = labels == pl
        if not K or not sel.any():
            continue
        lo, hi = st.drift_span[pl]
        drift[sel] = drift_basis(scaled_order(ds.order[sel], lo, hi), K) @ coef
    L_pred = np.linalg.norm(p - a, axis=1) - off - drift
    D_pred = (np.einsum("ij,ij->i", n, p) - c) / np.einsum("ij,ij->i", n, z)
    return L_pred, D_pred


def prediction_columns(result: Any, ds: Dataset, where: str = "RESULT.json") -> dict[str, NDArray[Any]]:
    """Columns row, line, [sheet], plane, q1..q6, L, D, L_pred, D_pred, L_residual, D_residual (each (N,))."""
    L_pred, D_pred = predict_arrays(result, ds, where)
    cols: dict[str, NDArray[Any]] = {"row": ds.row, "line": ds.line}
    if ds.sheet.any():
        cols["sheet"] = ds.sheet
    cols["plane"] = ds.plane
    for i in range(6):
        cols[f"q{i + 1}"] = ds.q_deg[:, i]
    cols.update(L=ds.L_mm, D=ds.D_mm, L_pred=L_pred, D_pred=D_pred, L_residual=L_pred - ds.L_mm,
                D_residual=D_pred - ds.D_mm)
    return cols


def predict_rows(result: Any, ds: Dataset, where: str = "RESULT.json") -> Any:
    """:func:`prediction_columns` as a pandas DataFrame (built in the I/O package, the only user of pandas)."""
    from .io.writers import columns_frame

    return columns_frame(prediction_columns(result, ds, where))
