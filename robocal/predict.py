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

FloatArray = NDArray[np.float64]
MAX_DRIFT_ORDER = 8


@dataclass(frozen=True)
class _Setup:
    robot: RobotModel
    anchor_of: dict[str, tuple[FloatArray, float]]  # plane → (anchor position (3,) mm, cable offset mm)
    plane_of: dict[str, tuple[FloatArray, float]]  # plane → (unit-length normal (3,), offset mm)
    drift_order: int
    drift_coef: dict[str, FloatArray]  # plane → (K,) mm
    drift_span: dict[str, tuple[float, float]]  # plane → (lo, hi) of the sample order


def _shown(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "an object"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, str):
        return repr(v[:40])
    return repr(v)


def _number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and bool(np.isfinite(v))


def _label(v: Any) -> bool:
    return isinstance(v, str) or (isinstance(v, int) and not isinstance(v, bool))


def check_result(result: Any, where: str = "RESULT.json") -> _Setup:
    """Validate the parts of a RESULT.json that prediction uses: ``dh``, ``anchors``, ``planes`` and ``drift``."""
    if not isinstance(result, dict):
        raise ValueError(f"{where}: expected a JSON object (a robocal RESULT.json), got {_shown(result)}")
    for key in ("dh", "anchors", "planes"):
        if key not in result:
            raise ValueError(f"{where}: missing key '{key}' (not a robocal RESULT.json?)")
    robot = RobotModel.from_dict({"name": str(result.get("robot", "robot")), "dh": result["dh"]}, where=where)

    def vec3(v: Any, what: str) -> FloatArray:
        if not isinstance(v, list) or len(v) != 3 or not all(_number(x) for x in v):
            raise ValueError(f"{where}: {what} must be 3 finite numbers, got {_shown(v)}")
        return np.asarray(v, dtype=float)

    def obj_list(key: str) -> list[dict[str, Any]]:
        v = result[key]
        if not isinstance(v, list) or not v:
            raise ValueError(f"{where}: '{key}' must be a non-empty list of objects, got {_shown(v)}")
        for i, item in enumerate(v):
            if not isinstance(item, dict):
                raise ValueError(f"{where}: {key}[{i}] must be an object, got {_shown(item)}")
        return v

    def field(item: dict[str, Any], key: str, what: str) -> Any:
        if key not in item:
            raise ValueError(f"{where}: {what} missing key '{key}'")
        return item[key]

    plane_of: dict[str, tuple[FloatArray, float]] = {}
    for i, pl in enumerate(obj_list("planes")):
        label = field(pl, "label", f"planes[{i}]")
        if not _label(label):
            raise ValueError(f"{where}: planes[{i}].label must be a text label, got {_shown(label)}")
        normal = vec3(field(pl, "normal", f"planes[{i}]"), f"planes[{i}].normal")
        norm = float(np.linalg.norm(normal))
        if not norm > 1e-9:
            raise ValueError(f"{where}: planes[{i}].normal must not be zero")
        off = field(pl, "offset_mm", f"planes[{i}]")
        if not _number(off):
            raise ValueError(f"{where}: planes[{i}].offset_mm must be a finite number, got {_shown(off)}")
        if str(label) in plane_of:
            raise ValueError(f"{where}: planes[{i}]: plane {str(label)!r} is listed twice")
        plane_of[str(label)] = (normal / norm, float(off) / norm)
    anchor_of: dict[str, tuple[FloatArray, float]] = {}
    for i, a in enumerate(obj_list("anchors")):
        labels = field(a, "planes", f"anchors[{i}]")
        if not isinstance(labels, list) or not all(_label(x) for x in labels):
            raise ValueError(f"{where}: anchors[{i}].planes must be a list of plane labels, got {_shown(labels)}")
        pos = vec3(field(a, "position_mm", f"anchors[{i}]"), f"anchors[{i}].position_mm")
        off = field(a, "cable_offset_mm", f"anchors[{i}]")
        if not _number(off):
            raise ValueError(f"{where}: anchors[{i}].cable_offset_mm must be a finite number, got {_shown(off)}")
        for lab in labels:
            if str(lab) not in plane_of:
                raise ValueError(f"{where}: anchors[{i}] names plane {str(lab)!r}, which is not in 'planes'")
            anchor_of[str(lab)] = (pos, float(off))
    dr = result.get("drift")
    order, coef, span = 0, {}, {}
    if dr is not None and dr != {}:
        if not isinstance(dr, dict):
            raise ValueError(f"{where}: 'drift' must be an object or null, got {_shown(dr)}")
        k = dr.get("order", 0)
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= MAX_DRIFT_ORDER:
            raise ValueError(f"{where}: drift.order must be an integer 0..{MAX_DRIFT_ORDER}, got {_shown(k)}")
        order = k
        if order:
            cm, os_ = field(dr, "coefficients_mm", "drift"), field(dr, "order_span", "drift")
            if not isinstance(cm, dict):
                raise ValueError(f"{where}: drift.coefficients_mm must be an object (plane → list), got {_shown(cm)}")
            if not isinstance(os_, dict):
                raise ValueError(f"{where}: drift.order_span must be an object (plane → [lo, hi]), got {_shown(os_)}")
            for pl, c in cm.items():
                if not isinstance(c, list) or len(c) != order or not all(_number(x) for x in c):
                    raise ValueError(
                        f"{where}: drift.coefficients_mm.{pl} must be {order} finite numbers, got {_shown(c)}"
                    )
                s = os_.get(pl)
                if not isinstance(s, list) or len(s) != 2 or not all(_number(x) for x in s) or s[1] < s[0]:
                    raise ValueError(f"{where}: drift.order_span.{pl} must be [lo, hi] with lo <= hi, got {_shown(s)}")
                coef[str(pl)] = np.asarray(c, dtype=float)
                span[str(pl)] = (float(s[0]), float(s[1]))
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
