"""The one JSON normaliser: numpy values, tuples, paths, dates and ``to_dict()`` objects to plain JSON.

``json_default`` is the ``default=`` hook of ``json.dumps`` (one level; floats are left to ``json``, so NaN stays
NaN with ``allow_nan=True``); ``jsonable`` is the deep, strict copy for files that must be valid JSON (non-finite
floats become None, dict keys str). Standard library and numpy only.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def json_default(obj: Any) -> Any:
    """``json.dumps(..., default=json_default)``: one object ``json`` cannot write → something it can.

    numpy scalar → Python scalar, array → nested list, tuple/set → list, Path → str, date/datetime → ISO text,
    an object with ``to_dict()`` → its dict. TypeError ``cannot store a <type> in JSON`` otherwise.
    """
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (tuple, set, frozenset)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    to_dict = getattr(obj, "to_dict", None)
    if callable(to_dict):
        return to_dict()
    raise TypeError(f"cannot store a {type(obj).__name__} in JSON")


def jsonable(obj: Any) -> Any:
    """Plain-JSON deep copy of ``obj`` (see :func:`json_default` for the conversions); non-finite floats → None,
    dict keys → str. TypeError for anything else."""
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [jsonable(v) for v in obj]
    return jsonable(json_default(obj))
