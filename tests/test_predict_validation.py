"""RESULT.json validation before prediction (issue 14 item 12): one ValueError line naming the file and field."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from robocal.data import Dataset
from robocal.kinematics import PRESETS
from robocal.predict import check_result, predict_arrays

GOOD: dict[str, Any] = {
    "robot": "HSR-JR680",
    "dh": PRESETS["HSR-JR680"].to_dict()["dh"],
    "anchors": [{"planes": ["P1", "P2"], "position_mm": [1500.0, -400.0, 300.0], "cable_offset_mm": 100.0}],
    "planes": [{"label": "P1", "normal": [0.0, 0.0, 2.0], "offset_mm": 1380.0},
               {"label": "P2", "normal": [1.0, 0.0, 0.0], "offset_mm": 1700.0}],
    "drift": {"order": 1, "coefficients_mm": {"P1": [0.5]}, "order_span": {"P1": [0.0, 9.0]}},
}


def edited(path: str, value: Any) -> dict[str, Any]:
    r = copy.deepcopy(GOOD)
    *keys, last = path.split(".")
    node: Any = r
    for k in keys:
        node = node[int(k)] if k.isdigit() else node[k]
    if value is KeyError:
        del node[int(last) if last.isdigit() else last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return r


@pytest.mark.parametrize(
    ("result", "message"),
    [
        (None, "r.json: expected a JSON object (a robocal RESULT.json), got null"),
        ([1], "r.json: expected a JSON object (a robocal RESULT.json), got a list of 1"),
        (edited("planes", KeyError), "r.json: missing key 'planes' (not a robocal RESULT.json?)"),
        (edited("anchors", []), "r.json: 'anchors' must be a non-empty list of objects, got a list of 0"),
        (edited("anchors.0", 3), "r.json: anchors[0] must be an object, got 3"),
        (edited("anchors.0.cable_offset_mm", "1"), "r.json: anchors[0].cable_offset_mm must be a finite number, got '1'"),
        (edited("anchors.0.planes", "P1"), "r.json: anchors[0].planes must be a list of plane labels, got 'P1'"),
        (edited("anchors.0.planes", ["P1", "P7"]), "r.json: anchors[0] names plane 'P7', which is not in 'planes'"),
        (edited("planes.0.normal", [0, 0, 0]), "r.json: planes[0].normal must not be zero"),
        (edited("planes.1.label", "P1"), "r.json: planes[1]: plane 'P1' is listed twice"),
        (edited("planes.1.offset_mm", None), "r.json: planes[1].offset_mm must be a finite number, got null"),
        (edited("drift.order", 2.5), "r.json: drift.order must be an integer 0..8, got 2.5"),
        (edited("drift.coefficients_mm.P1", [1, 2]), "r.json: drift.coefficients_mm.P1 must be 1 finite numbers, got a list of 2"),
        (edited("drift.order_span.P1", [5, 1]), "r.json: drift.order_span.P1 must be [lo, hi] with lo <= hi, got a list of 2"),
        (edited("drift.order_span", KeyError), "r.json: drift missing key 'order_span'"),
    ],
)
def test_bad_result_fields_are_named(result: Any, message: str) -> None:
    with pytest.raises(ValueError) as info:
        check_result(result, "r.json")
    assert str(info.value) == message


def test_good_result_predicts_and_names_missing_planes() -> None:
    q = np.tile(PRESETS["HSR-JR680"].home_deg, (4, 1))
    ds = Dataset.from_arrays(q, np.full(4, 500.0), np.zeros(4), ["P1", "P1", "P2", "P2"], source="d.csv")
    L, D = predict_arrays(GOOD, ds, "r.json")
    assert L.shape == D.shape == (4,) and np.all(np.isfinite(L)) and L[0] != L[2]
    assert predict_arrays(edited("drift", None), ds)[0][0] == pytest.approx(L[0] + 0.5 * -1.0)
    other = Dataset.from_arrays(q, np.full(4, 500.0), np.zeros(4), ["P1", "P3", "P3", "P9"], source="d.csv")
    with pytest.raises(ValueError, match=r"^r\.json: planes P3, P9 of d\.csv are not in the calibration result "
                                         r"\(it has P1, P2\)$"):
        predict_arrays(GOOD, other, "r.json")
