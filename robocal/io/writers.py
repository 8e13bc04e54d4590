"""Writers: the import-format CSV of a Dataset, and the atomic text-file write every output uses."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..data import Dataset
from ..fileio import atomic_write_text
from ._common import _PLANE, _SEQ, _TIMESTAMP, NUMERIC


def write_text_atomic(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see :func:`robocal.fileio.atomic_write_bytes`)."""
    atomic_write_text(path, text, encoding)


def write_csv(ds: Dataset, path: str | Path) -> None:
    """Write ``ds`` in the import format: q1..q6, L, D, plane, then seq/timestamp, then extra columns.

    The order column is ``timestamp`` / ``seq`` from ``extra`` when present, else ``seq`` (integer ``order``) or
    ``timestamp``. Floats are written with ``repr`` so :func:`load_dataset` reads back identical values. The file
    is written atomically (:func:`write_text_atomic`).
    """
    extra = dict(ds.extra)
    order_cols: dict[str, NDArray[Any]] = {}
    for key in (_SEQ, _TIMESTAMP):
        for name in list(extra):
            if name.strip().lower() == key:
                order_cols[name] = extra.pop(name)
    if not order_cols:
        o = np.asarray(ds.order, dtype=float)
        is_int = bool(np.all(np.isfinite(o) & (np.mod(o, 1.0) == 0.0)))
        order_cols[_SEQ if is_int else _TIMESTAMP] = o.astype(np.int64) if is_int else o
    header = [*NUMERIC, _PLANE, *order_cols, *extra]
    columns: list[list[str]] = [[_fmt(v) for v in ds.q_deg[:, j]] for j in range(6)]
    columns.append([_fmt(v) for v in ds.L_mm])
    columns.append([_fmt(v) for v in ds.D_mm])
    columns.append([str(v) for v in ds.plane.tolist()])
    for arr in (*order_cols.values(), *extra.values()):
        columns.append([_fmt(v) for v in np.asarray(arr).tolist()])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(zip(*columns, strict=True))
    write_text_atomic(path, buf.getvalue())


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "" if math.isnan(v) else repr(float(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    return str(v)


def columns_csv(columns: Mapping[str, NDArray[Any]]) -> str:
    """CSV text of equal-length (N,) columns, in the given order: a header line, then one line per row.

    The text ``pandas.DataFrame(columns).to_csv(index=False)`` writes: floats as ``repr`` (NaN as an empty cell),
    integers and text as they are, cells quoted only where needed, ``\\n`` line ends.
    """
    cells = [[_csv_cell(v) for v in np.asarray(c).tolist()] for c in columns.values()]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(columns))
    w.writerows(zip(*cells, strict=True))
    return buf.getvalue()


def _csv_cell(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def columns_frame(columns: Mapping[str, NDArray[Any]]) -> Any:
    """A pandas DataFrame of equal-length (N,) columns, in the given order (for the app's tables)."""
    import pandas as pd  # only the app's tables need it

    return pd.DataFrame({k: np.asarray(v) for k, v in columns.items()})
