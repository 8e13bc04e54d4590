"""Loading: file → tables (readers) → parsed rows (parsing) → screened :class:`robocal.data.Dataset` (screening)."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import chain, compress
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..data import DataIssue, Dataset
from ..fileio import InputFileError, read_input
from ._common import (
    _KEYS,
    _Q_KEYS,
    _TEXT_EXT,
    _XLSX_EXT,
    MAX_BYTES,
    NUMERIC,
    BoolArray,
    DataFormatError,
    IntpArray,
    Ranges,
    _Ctx,
    _loc,
    _Parsed,
    _plural,
    _where,
)
from .parsing import _decimal_digits, _floats, _is_empty, _parse_table
from .readers import _check_size, _read_text, _read_xlsx
from .screening import Screening, duplicate_pairs, screen_groups, unit_look_alikes


def load_dataset(
    path: str | Path,
    *,
    exclude_outliers: bool = False,
    default_plane: str = "P1",
    ranges: Ranges | None = None,
    max_bytes: int = MAX_BYTES,
    screening: Screening | None = None,
) -> Dataset:
    """Read and validate a CSV/XLSX measurement file (format from the extension). Raises DataFormatError."""
    name, data = _read_file(path, max_bytes)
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
    max_bytes: int = MAX_BYTES,
    screening: Screening | None = None,
) -> Dataset:
    """Like :func:`load_dataset` for an in-memory upload; ``filename`` decides the format and names the file."""
    ctx, parsed = _parse(data, filename, default_plane, ranges, max_bytes, _KEYS)
    return _assemble(parsed, ctx, exclude_outliers, screening or Screening())


def load_candidates(
    path: str | Path,
    *,
    default_plane: str = "P1",
    ranges: Ranges | None = None,
    max_bytes: int = MAX_BYTES,
) -> Dataset:
    """Read candidate poses to plan a measurement: a CSV/XLSX file with q1..q6 (deg) and an optional plane column.

    The same reader and cell validation as :func:`load_dataset` (encodings, delimiters, XLSX sheets, duplicate and
    missing columns, empty / non-numeric / infinite / out-of-range cells and empty plane labels exclude their row
    with an issue; a file without any valid row is refused). L and D are neither needed nor read: the returned
    Dataset has ``L_mm`` and ``D_mm`` zero. No outlier screening (a pose set is not a recording), but the radians
    look-alike warning applies. ``row`` / ``line`` number the rows as in the file. Raises DataFormatError.
    """
    name, data = _read_file(path, max_bytes)
    return load_candidates_bytes(data, name, default_plane=default_plane, ranges=ranges, max_bytes=max_bytes)


def load_candidates_bytes(
    data: bytes,
    filename: str,
    *,
    default_plane: str = "P1",
    ranges: Ranges | None = None,
    max_bytes: int = MAX_BYTES,
) -> Dataset:
    """Like :func:`load_candidates` for an in-memory upload."""
    ctx, parsed = _parse(data, filename, default_plane, ranges, max_bytes, _Q_KEYS)
    return _assemble(parsed, ctx, False, Screening())


def _read_file(path: str | Path, max_bytes: int) -> tuple[str, bytes]:
    p = Path(path)
    try:
        return p.name, read_input(p, "data file", where=p.name, max_bytes=max_bytes)
    except InputFileError as exc:
        raise DataFormatError(str(exc)) from None


def _parse(
    data: bytes,
    filename: str,
    default_plane: str,
    ranges: Ranges | None,
    max_bytes: int,
    required: tuple[str, ...],
) -> tuple[_Ctx, list[_Parsed]]:
    name = Path(filename.replace("\\", "/")).name or "upload"
    _check_size(name, len(data), max_bytes)
    ext = Path(name).suffix.lower()
    ctx = _Ctx(filename=name, decimal_comma=False, ranges=ranges or Ranges(), default_plane=default_plane,
               required=required)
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
        parsed.append(_parse_table(t, ctx, stop_when_all_invalid=len(tables) == 1))
    return ctx, parsed


def _first_problem(parts: list[_Parsed]) -> DataIssue | None:
    """The first bad cell of the file (by table, row, column)."""
    best: tuple[tuple[int, int, int], int, Any] | None = None
    for t, p in enumerate(parts):
        for prob in p.problems:
            if len(prob.pos):
                key = (t, int(p.rows[prob.pos[0]]), prob.col_index)
                if best is None or key < best[0]:
                    best = (key, int(prob.pos[0]), prob)
    if best is None:
        return None
    return best[2].issues(np.asarray([best[1]], dtype=np.intp))[0]  # type: ignore[no-any-return]


def _assemble(parts: list[_Parsed], ctx: _Ctx, exclude_outliers: bool, scr: Screening) -> Dataset:
    name = ctx.filename
    values = np.concatenate([p.values for p in parts])
    usable = np.concatenate([p.usable for p in parts])
    invalid = np.concatenate([p.invalid for p in parts])
    plane = np.concatenate([p.plane for p in parts])
    order_raw = np.concatenate([p.order for p in parts])
    rows = np.concatenate([p.rows for p in parts])
    lines = np.concatenate([p.lines for p in parts])
    sizes = np.asarray([len(p.rows) for p in parts], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    tidx = np.repeat(np.arange(len(parts)), sizes)
    sheets = [p.sheet for p in parts]
    n = len(rows)
    if n == 0:
        raise DataFormatError(f"{name}: no data rows (header only)")
    valid = ~invalid
    if not valid.any():
        first = _first_problem(parts)
        detail = f"; first problem: {first.message}" if first is not None else ""
        raise DataFormatError(f"{name}: no valid rows ({_plural(n, 'data row')}{detail})")
    for t, p in enumerate(parts):
        for prob in p.problems:
            for issue in prob.issues(prob.pos):
                ctx.issues.append(((t, issue.row, prob.col_index), issue))

    # groups = (sheet, plane); order = timestamp/seq where given, else position within the group (0, 1, 2, ...)
    pcode = _codes(plane)
    group = tidx * (int(pcode.max()) + 1) + pcode
    by_group = np.argsort(group, kind="stable")
    gsorted = group[by_group]
    starts = np.flatnonzero(np.r_[True, gsorted[1:] != gsorted[:-1]])
    rank = np.empty(n)
    rank[by_group] = np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))
    has_order = np.asarray([p.has_order for p in parts])[tidx]
    order = np.where(has_order, order_raw, rank)

    flagged: set[int] = set()

    def loc(i: int, col: str | None = None) -> str:
        return _loc(sheets[tidx[i]], int(rows[i]), int(lines[i]), col)

    def flag(i: int, col: str, msg: str, kind: str, col_index: int) -> None:
        tail = " (excluded)" if exclude_outliers else " (kept)"
        if invalid[i]:
            tail = " (row already excluded)"
        sh = sheets[tidx[i]]
        issue = DataIssue(int(rows[i]), col, msg + tail, excluded=exclude_outliers or bool(invalid[i]), sheet=sh or None,
                          kind=kind, line=int(lines[i]))
        ctx.issues.append(((int(tidx[i]), int(rows[i]), col_index), issue))
        flagged.add(i)

    if not ctx.candidates:
        # exact duplicates among valid rows (same q, L, D, plane); later copies flagged
        for i, j in duplicate_pairs(values, pcode, valid):
            where = _where(int(rows[j]), int(lines[j]))
            if tidx[j] != tidx[i]:
                where = f"sheet {sheets[tidx[j]]!r} {where}"
            flag(i, "", f"{loc(i)}: exact duplicate of {where}", "duplicate", -1)

        # gross outliers per (sheet, plane) group in recording order
        groups = []
        for g in np.split(by_group, starts[1:]):
            g = g[np.isfinite(order[g])]
            groups.append(g[np.lexsort((rows[g], order[g]))])

        def digits_of(c: int, idx: IntpArray) -> NDArray[np.int64]:
            out = np.zeros(len(idx), dtype=np.int64)
            for t in np.unique(tidx[idx]):
                m = tidx[idx] == t
                text = parts[t].text[c]
                out[m] = _decimal_digits([text[i] for i in (idx[m] - offsets[t]).tolist()])
            return out

        for i, c, msg, kind in screen_groups(values, usable, groups, digits_of, scr):
            flag(i, NUMERIC[c], f"{loc(i, NUMERIC[c])}: {msg}", kind, c)

    # unit heuristics over the valid rows
    for column, msg in unit_look_alikes(values[valid, :6], None if ctx.candidates else values[valid, 6]):
        ctx.add(DataIssue(0, column, msg, excluded=False, kind="unit"))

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
        line=lines[k].astype(np.int64),
    )


def _codes(labels: NDArray[np.str_]) -> IntpArray:
    """(n,) labels → (n,) integer codes numbered in order of first appearance."""
    cells = labels.tolist()
    code = {x: i for i, x in enumerate(dict.fromkeys(cells))}
    return np.fromiter(map(code.__getitem__, cells), dtype=np.intp, count=len(cells))


def _extras(parts: Sequence[_Parsed], keep: BoolArray) -> dict[str, NDArray[Any]]:
    """Extra columns of the kept rows: numbers (NaN where empty) when every non-empty cell is one, else text."""
    names: dict[str, None] = {}
    for p in parts:
        for h in p.extras:
            names.setdefault(h, None)
    out: dict[str, NDArray[Any]] = {}
    for h in names:
        cells = list(compress(chain.from_iterable(p.extras.get(h, [""] * len(p.rows)) for p in parts), keep))
        empty = _is_empty(cells)
        vals = _floats(cells)
        if bool(np.all(empty | ~np.isnan(vals))) and not empty.all():
            out[h] = np.where(empty, np.nan, vals)
        else:
            out[h] = np.asarray(cells, dtype=str)
    return out
