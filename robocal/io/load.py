"""Loading: file → tables → parsed rows → screened :class:`robocal.data.Dataset`; and the CSV writer."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..data import DataIssue, Dataset
from ._common import (
    _PLANE,
    _RAD_LIMIT,
    _SEQ,
    _TEXT_EXT,
    _TIMESTAMP,
    _XLSX_EXT,
    NUMERIC,
    BoolArray,
    DataFormatError,
    Ranges,
    _Ctx,
    _loc,
    _Parsed,
    _plural,
)
from .parsing import _decimal_digits, _parse_table
from .readers import _check_size, _read_text, _read_xlsx
from .screening import Screening, _screen_column


def load_dataset(
    path: str | Path,
    *,
    exclude_outliers: bool = False,
    default_plane: str = "P1",
    ranges: Ranges | None = None,
    max_bytes: int = 50_000_000,
    screening: Screening | None = None,
) -> Dataset:
    """Read and validate a CSV/XLSX measurement file (format from the extension). Raises DataFormatError."""
    p = Path(path)
    name = p.name
    try:
        size = p.stat().st_size
    except FileNotFoundError:
        raise DataFormatError(f"{name}: file not found ({p})") from None
    except OSError as e:
        raise DataFormatError(f"{name}: cannot read file ({e.strerror or e})") from None
    if p.is_dir():
        raise DataFormatError(f"{name}: is a directory, not a data file")
    _check_size(name, size, max_bytes)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise DataFormatError(f"{name}: cannot read file ({e.strerror or e})") from None
    return load_dataset_bytes(
        data,
        name,
        exclude_outliers=exclude_outliers,
        default_plane=default_plane,
        ranges=ranges,
        max_bytes=max_bytes,
        screening=screening,
    )


def load_dataset_bytes(
    data: bytes,
    filename: str,
    *,
    exclude_outliers: bool = False,
    default_plane: str = "P1",
    ranges: Ranges | None = None,
    max_bytes: int = 50_000_000,
    screening: Screening | None = None,
) -> Dataset:
    """Like :func:`load_dataset` for an in-memory upload; ``filename`` decides the format and names the file."""
    name = Path(filename).name or "upload"
    _check_size(name, len(data), max_bytes)
    ext = Path(name).suffix.lower()
    ctx = _Ctx(filename=name, decimal_comma=False, ranges=ranges or Ranges(), default_plane=default_plane)
    if not data:
        raise DataFormatError(f"{name}: file is empty")
    if ext in _TEXT_EXT:
        tables = [_read_text(data, ctx, ext)]
    elif ext in _XLSX_EXT:
        tables = _read_xlsx(data, ctx, max_bytes)
    elif ext == ".xls":
        raise DataFormatError(f"{name}: legacy Excel .xls files are not supported; save it as .xlsx or .csv")
    else:
        shown = f"'{ext}'" if ext else "no extension"
        raise DataFormatError(f"{name}: unsupported file type ({shown}); expected .csv, .tsv, .txt, .xlsx or .xlsm")
    parsed: list[_Parsed] = []
    for i, t in enumerate(tables):
        ctx.table_index = i
        parsed.append(_parse_table(t, ctx))
    return _assemble(parsed, ctx, exclude_outliers, screening or Screening())


def write_csv(ds: Dataset, path: str | Path) -> None:
    """Write ``ds`` in the import format: q1..q6, L, D, plane, then seq/timestamp, then extra columns.

    The order column is ``timestamp`` / ``seq`` from ``extra`` when present, else ``seq`` (integer ``order``) or
    ``timestamp``. Floats are written with ``repr`` so :func:`load_dataset` reads back identical values.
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
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(zip(*columns, strict=True))



def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "" if math.isnan(v) else repr(float(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    return str(v)



def _assemble(parts: list[_Parsed], ctx: _Ctx, exclude_outliers: bool, scr: Screening) -> Dataset:
    name = ctx.filename
    values = np.concatenate([p.values for p in parts])
    usable = np.concatenate([p.usable for p in parts])
    invalid = np.concatenate([p.invalid for p in parts])
    plane = np.concatenate([p.plane for p in parts])
    order_raw = np.concatenate([p.order for p in parts])
    rows = np.concatenate([p.rows for p in parts])
    sizes = np.asarray([len(p.rows) for p in parts], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    tidx = np.repeat(np.arange(len(parts)), sizes)
    sheets = [p.sheet for p in parts]
    n = len(rows)
    if n == 0:
        raise DataFormatError(f"{name}: no data rows (header only)")
    valid = ~invalid
    if not valid.any():
        problems = sorted((x for x in ctx.issues if x[1].excluded), key=lambda x: x[0])
        detail = f"; first: {problems[0][1].message}" if problems else ""
        nbad = len(problems)
        raise DataFormatError(f"{name}: no valid rows ({_plural(n, 'row')}, {_plural(nbad, 'problem')}{detail})")

    # groups = (sheet, plane); order = timestamp/seq where given, else position within the group (0, 1, 2, ...)
    pcode, _ = pd.factorize(plane)
    group = tidx * (int(pcode.max()) + 1) + pcode
    by_group = np.argsort(group, kind="stable")
    gsorted = group[by_group]
    starts = np.flatnonzero(np.r_[True, gsorted[1:] != gsorted[:-1]])
    rank = np.empty(n)
    rank[by_group] = np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))
    has_order = np.asarray([p.has_order for p in parts])[tidx]
    order = np.where(has_order, order_raw, rank)

    flagged: set[int] = set()

    def flag(i: int, col: str, msg: str, kind: str, col_index: int) -> None:
        tail = " (excluded)" if exclude_outliers else " (kept; pass exclude_outliers=True to exclude)"
        if invalid[i]:
            tail = " (row already excluded)"
        sh = sheets[tidx[i]]
        issue = DataIssue(
            int(rows[i]), col, msg + tail, excluded=exclude_outliers or bool(invalid[i]), sheet=sh or None, kind=kind
        )
        ctx.issues.append(((int(tidx[i]), int(rows[i]), col_index), issue))
        flagged.add(i)

    # exact duplicates among valid rows (same q, L, D, plane); later copies flagged
    vidx = np.flatnonzero(valid)
    key = pd.DataFrame(values[vidx] + 0.0)
    key[8] = pcode[vidx]
    hid, _ = pd.factorize(pd.util.hash_pandas_object(key, index=False).to_numpy())
    first_pos = np.full(int(hid.max()) + 1, len(hid))
    np.minimum.at(first_pos, hid, np.arange(len(hid)))
    first_of = vidx[first_pos[hid]]
    for d in np.flatnonzero(first_of != vidx):
        i, j = int(vidx[d]), int(first_of[d])
        if not (np.array_equal(values[i], values[j]) and pcode[i] == pcode[j]):
            continue  # 64-bit hash collision, not a duplicate
        where = f"row {rows[j]}" if tidx[j] == tidx[i] else f"sheet {sheets[tidx[j]]!r} row {rows[j]}"
        flag(i, "", f"{_loc(sheets[tidx[i]], int(rows[i]))}: exact duplicate of {where}", "duplicate", -1)

    # gross outliers per (sheet, plane) group in recording order
    for g in np.split(by_group, starts[1:]):
        g = g[np.isfinite(order[g])]
        g = g[np.lexsort((rows[g], order[g]))]
        for c in range(8):
            sel = g[usable[g, c]]

            def digits(pos: NDArray[np.intp], sel: NDArray[np.intp] = sel, c: int = c) -> NDArray[np.int64]:
                out = np.zeros(len(pos), dtype=np.int64)
                gi = sel[pos]
                for t in np.unique(tidx[gi]):
                    m = tidx[gi] == t
                    out[m] = _decimal_digits(parts[t].text[c].iloc[gi[m] - offsets[t]])
                return out

            for pos, msg, kind in _screen_column(values[sel, c], digits, c, scr):
                i = int(sel[pos])
                flag(i, NUMERIC[c], f"{_loc(sheets[tidx[i]], int(rows[i]), NUMERIC[c])}: {msg}", kind, c)

    # unit heuristics over the valid rows
    qv, lv = values[valid, :6], values[valid, 6]
    if len(qv) >= 10 and float(np.max(np.abs(qv))) < _RAD_LIMIT and float(np.max(np.ptp(qv, axis=0))) > 0.05:
        msg = f"all joint values are within ±{_RAD_LIMIT:.2f}: they look like radians, but degrees are expected"
        ctx.add(DataIssue(0, "q1..q6", msg, excluded=False, kind="unit"))
    if len(lv) >= 10 and float(np.max(lv)) < 5.0:
        msg = "all L values are below 5: they look like metres, but millimetres are expected"
        ctx.add(DataIssue(0, "L", msg, excluded=False, kind="unit"))

    keep = valid.copy()
    if exclude_outliers:
        keep[list(flagged)] = False
    issues = tuple(i for _, i in sorted(ctx.issues, key=lambda x: x[0]))
    k = np.flatnonzero(keep)
    return Dataset(
        q_deg=values[k, :6].copy(),
        L_mm=values[k, 6].copy(),
        D_mm=values[k, 7].copy(),
        plane=plane[k].astype(str),
        order=order[k].astype(float),
        row=rows[k].astype(np.int64),
        sheet=np.asarray(sheets, dtype=str)[tidx[k]],
        extra=_extras(parts, keep),
        issues=issues,
        source=name,
    )


def _extras(parts: Sequence[_Parsed], keep: BoolArray) -> dict[str, NDArray[Any]]:
    names: dict[str, None] = {}
    for p in parts:
        for h in p.extras:
            names.setdefault(h, None)
    out: dict[str, NDArray[Any]] = {}
    for h in names:
        cells = pd.concat(
            [p.extras[h] if h in p.extras else pd.Series([""] * len(p.rows), dtype=object) for p in parts],
            ignore_index=True,
        ).astype(str)
        cells = cells[keep].reset_index(drop=True)
        empty = (cells == "").to_numpy(dtype=bool)
        vals = pd.to_numeric(cells, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
        if bool(np.all(empty | ~np.isnan(vals))) and not empty.all():
            out[h] = np.where(empty, np.nan, vals)
        else:
            out[h] = cells.to_numpy(dtype=str)
    return out

