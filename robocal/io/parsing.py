"""Parsing: a text table → numbers, validity, plane labels and order per row, with line/column messages.

Cells are parsed column by column with vectorised casts; the per-cell messages are built later (``_Problems``),
only for a file that is not refused, so a file whose every row is invalid is refused after parsing alone.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..data import DataIssue, FloatArray
from ._common import (
    _DECIMAL_COMMA,
    _KEYS,
    _NAN_WORDS,
    _PLANE,
    _SEQ,
    _TIMESTAMP,
    NUMERIC,
    BoolArray,
    DataFormatError,
    IntpArray,
    _Ctx,
    _loc,
    _Parsed,
    _Problems,
    _Table,
)
from .readers import _looks_numeric


def _columns(t: _Table, ctx: _Ctx) -> tuple[dict[str, int], list[tuple[str, int]]]:
    """Map normalised required/known keys → column index; list extra (name, index) pairs.

    Reading candidates, L and D columns are neither read nor kept as extra columns.
    """
    where = f"sheet {t.sheet!r}: " if t.sheet else ""
    known: dict[str, int] = {}
    extras: list[tuple[str, int]] = []
    seen: dict[str, int] = {}
    for j, h in enumerate(t.header):
        key = h.lower()
        if not key:
            if t.frame.shape[0] == 0 or not bool((t.frame[j].astype(str).str.strip() != "").any()):
                continue  # trailing delimiter / unused column
            h, key = f"column{j + 1}", f"column{j + 1}"
        if key in seen:
            raise DataFormatError(
                f"{ctx.filename}: {where}duplicate column {h!r} (columns {seen[key] + 1} and {j + 1})"
            )
        seen[key] = j
        if key in ctx.required or key in (_PLANE, _TIMESTAMP, _SEQ):
            known[key] = j
        if key not in _KEYS and key != _PLANE:
            extras.append((h, j))
    missing = [NUMERIC[i] for i, k in enumerate(_KEYS) if k in ctx.required and k not in known]
    if missing:  # check_header has refused this already; kept for tables built without it
        found = ", ".join(h for h in t.header if h)
        raise DataFormatError(f"{ctx.filename}: {where}missing columns: {', '.join(missing)} (found: {found})")
    return known, extras


def _strip(s: pd.Series) -> pd.Series:
    return s.astype(str).str.strip()


def _numbers(txt: pd.Series, ctx: _Ctx) -> tuple[FloatArray, BoolArray]:
    """Text cells → floats (NaN where not parseable) and the empty mask."""
    if ctx.decimal_comma:
        dc = txt.str.match(_DECIMAL_COMMA)
        if bool(dc.any()):
            example = str(txt[dc].iloc[0])
            txt = txt.str.replace(_DECIMAL_COMMA, r"\1.\2", regex=True)
            if not any(i.kind == "format" and "decimal comma" in i.message for _, i in ctx.issues):
                ctx.add(
                    DataIssue(
                        0,
                        "",
                        f"decimal commas read as decimal points (e.g. {example!r})",
                        excluded=False,
                        kind="format",
                    )
                )
    empty = (txt == "").to_numpy(dtype=bool)
    vals = _fast_floats(txt)
    if vals is None:
        vals = np.full(len(txt), np.nan)
        maybe = _maybe_number(txt)  # a cell with e.g. a letter other than those of 'e', 'inf', 'nan' is no number
        if maybe.any():
            sub = txt[maybe] if not maybe.all() else txt
            vals[maybe] = pd.to_numeric(sub, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    return vals + 0.0, empty  # + 0.0: -0 reads as 0


_MAYBE_NUMBER = r"^[0-9.+\-eEiInNfFtTyYaA_ ]+$"  # every character pandas' number parser can accept (a superset)


def _maybe_number(txt: pd.Series) -> BoolArray:
    """Cells that may parse as a number (a superset of them): the slow exact parser only sees these."""
    try:
        import pyarrow as pa
        import pyarrow.compute as pc

        m = pc.match_substring_regex(pa.array(txt), _MAYBE_NUMBER)
        out: BoolArray = m.to_numpy(zero_copy_only=False).astype(bool)
        return out
    except Exception:  # pyarrow missing or a non-string column: let the exact parser see every cell
        return np.ones(len(txt), dtype=bool)


def _fast_floats(txt: pd.Series) -> FloatArray | None:
    """All cells as floats via pyarrow's cast (≈10× faster), or None if any cell is not a plain number.

    On stripped text pyarrow accepts a subset of what ``pd.to_numeric`` accepts, with the same values, so the
    fallback gives identical results wherever both succeed.
    """
    try:
        import pyarrow as pa
        import pyarrow.compute as pc

        out: FloatArray = pc.cast(pa.array(txt), pa.float64()).to_numpy(zero_copy_only=False)
        return out
    except Exception:  # any failure (a non-number cell, an empty cell, pyarrow missing) → exact slow path
        return None


def _decimal_digits(txt: pd.Series) -> NDArray[np.int64]:
    """Digits after the decimal point ('.' or ',') as written; 0 for integers and exponent notation."""
    pos = txt.str.find(".").to_numpy(dtype=np.int64)
    comma = txt.str.find(",").to_numpy(dtype=np.int64)
    pos = np.where(pos < 0, comma, pos)
    length = txt.str.len().to_numpy(dtype=np.int64)
    expo = txt.str.contains("e", case=False, regex=False).to_numpy(dtype=bool)
    return np.where((pos >= 0) & ~expo, length - pos - 1, 0).astype(np.int64)


def _bad_number_message(raw: str) -> str:
    if raw.startswith("="):
        return f"formula without a cached value ({raw!r}); open and save the file in Excel, or enter the number"
    if raw.strip().lower() in _NAN_WORDS:
        return f"missing value ({raw!r})"
    hint = ""
    if "," in raw and _looks_numeric(raw):
        hint = "; decimal comma? use '.' as decimal point (or a ';'-separated file)"
    return f"not a number ({raw!r}{hint})"


def _issue_builder(
    t: _Table, column: str, describe: Callable[[int], tuple[str, str]]
) -> Callable[[IntpArray], list[DataIssue]]:
    """Positions → DataIssues, each message ``<where>[, column C]: <what>``; ``describe(i)`` gives (what, kind)."""
    sheet = t.sheet

    def build(pos: IntpArray) -> list[DataIssue]:
        out = []
        for i in pos.tolist():
            row, line = int(t.rows[i]), int(t.lines[i])
            what, kind = describe(i)
            msg = f"{_loc(sheet, row, line, column or None)}: {what}"
            out.append(DataIssue(row, column, msg, excluded=True, sheet=sheet or None, kind=kind, line=line))
        return out

    return build


def _nonblank(s: pd.Series) -> BoolArray:
    """Cells with a non-whitespace character (``_strip(s) != ""``) without building the stripped text."""
    try:
        import pyarrow as pa
        import pyarrow.compute as pc

        arr = pa.array(s)
        blank = pc.or_(pc.equal(pc.utf8_length(arr), 0), pc.utf8_is_space(arr))
        out: BoolArray = ~blank.to_numpy(zero_copy_only=False).astype(bool)
        return out
    except Exception:  # not arrow-backed text (e.g. an XLSX sheet of objects): the exact way
        return (_strip(s) != "").to_numpy(dtype=bool)


def _parse_table(t: _Table, ctx: _Ctx, stop_when_all_invalid: bool = False) -> _Parsed:
    """Numbers, validity, plane and order of one table; bad cells as lazily described ``_Problems``.

    With ``stop_when_all_invalid`` (a single-table file), parsing stops as soon as every row is invalid: the file
    will be refused and only its first problem is reported (``complete`` is then False).
    """
    known, extra_cols = _columns(t, ctx)
    frame = t.frame
    n = frame.shape[0]
    cache: dict[int, pd.Series] = {}

    def col(j: int) -> pd.Series:
        if j not in cache:
            cache[j] = _strip(frame[j]).iloc[:n]
        return cache[j]

    # empty rows: trailing ones are dropped, inner ones reported once
    nonempty = np.zeros(n, dtype=bool)
    if n:
        for j in range(frame.shape[1]):
            nonempty |= _nonblank(frame[j]) if j not in cache else (cache[j] != "").to_numpy(dtype=bool)
        last = int(np.flatnonzero(nonempty)[-1]) + 1 if nonempty.any() else 0
        if last < n:
            n = last
            cache = {j: s.iloc[:n] for j, s in cache.items()}
            nonempty = nonempty[:n]
    t = _Table(t.sheet, t.header, frame, t.rows[:n], t.lines[:n])
    r = ctx.ranges
    invalid = ~nonempty
    problems: list[_Problems] = []
    if (~nonempty).any():
        problems.append(_Problems(-1, np.flatnonzero(~nonempty), _issue_builder(t, "", lambda i: ("empty row", "invalid"))))
    values = np.full((n, 8), np.nan)
    texts: list[pd.Series] = []
    usable = np.zeros((n, 8), dtype=bool)
    complete = True
    for c, (key, disp) in enumerate(zip(_KEYS, NUMERIC, strict=True)):
        if key not in ctx.required:  # candidates: L and D are not read
            values[:, c] = 0.0
            usable[:, c] = True
            texts.append(pd.Series([""] * n, dtype=object))
            continue
        if stop_when_all_invalid and n and invalid.all():
            complete = False
            break
        txt = col(known[key])
        vals, empty = _numbers(txt, ctx)
        finite = np.isfinite(vals)
        if c < 6:
            inr = np.abs(vals) <= r.q_abs_max_deg
            rng = f"|q| <= {r.q_abs_max_deg:g} deg"
        elif c == 6:
            inr = (vals > r.L_min_mm) & (vals <= r.L_max_mm)
            rng = f"{r.L_min_mm:g} < L <= {r.L_max_mm:g} mm"
        else:
            inr = np.abs(vals) <= r.D_abs_max_mm
            rng = f"|D| <= {r.D_abs_max_mm:g} mm"
        ok = finite & inr
        values[:, c] = np.where(finite, vals, np.nan)
        usable[:, c] = ok
        texts.append(txt)
        bad = ~ok & nonempty
        invalid |= bad
        if bad.any():

            def describe(i: int, txt: pd.Series = txt, vals: FloatArray = vals, empty: BoolArray = empty,
                         finite: BoolArray = finite, rng: str = rng) -> tuple[str, str]:
                raw = str(txt.iloc[i])
                if empty[i]:
                    return "empty cell", "invalid"
                if np.isnan(vals[i]):
                    return _bad_number_message(raw), "invalid"
                if not finite[i]:
                    return f"not a finite number ({raw!r})", "invalid"
                return f"{raw} is out of range ({rng})", "out_of_range"

            problems.append(_Problems(c, np.flatnonzero(bad), _issue_builder(t, disp, describe)))
    plane = np.full(n, t.sheet or ctx.default_plane)
    order = np.full(n, np.nan)
    okey = _TIMESTAMP if _TIMESTAMP in known else _SEQ if _SEQ in known else None
    extras: dict[str, pd.Series] = {}
    if complete:
        # plane
        if _PLANE in known:
            ptxt = col(known[_PLANE])
            ptxt = ptxt.str.replace(r"^(-?\d+)\.0$", r"\1", regex=True) if t.sheet else ptxt  # 1.0 from XLSX → "1"
            plane = ptxt.to_numpy(dtype=str)
            pempty = (ptxt == "").to_numpy(dtype=bool) & nonempty
            if pempty.any():
                problems.append(
                    _Problems(8, np.flatnonzero(pempty), _issue_builder(t, _PLANE, lambda i: ("empty plane label", "invalid")))
                )
            invalid |= pempty
        # order
        if okey is not None:
            otxt = col(known[okey])
            ovals, oempty = _numbers(otxt, ctx)
            if okey == _TIMESTAMP:
                ovals = _maybe_datetimes(otxt, ovals, oempty)
            finite = np.isfinite(ovals)
            not_int = finite & (np.mod(np.where(finite, ovals, 0.0), 1.0) != 0.0) if okey == _SEQ else np.zeros(n, bool)
            bad = (~finite | not_int) & nonempty
            if bad.any():

                def describe_order(i: int, otxt: pd.Series = otxt, ovals: FloatArray = ovals, oempty: BoolArray = oempty,
                                   not_int: BoolArray = not_int) -> tuple[str, str]:
                    raw = str(otxt.iloc[i])
                    if oempty[i]:
                        return "empty cell", "invalid"
                    if not_int[i]:
                        return f"not an integer ({raw!r})", "invalid"
                    if np.isnan(ovals[i]):
                        return _bad_number_message(raw), "invalid"
                    return f"not a finite number ({raw!r})", "invalid"

                problems.append(_Problems(9, np.flatnonzero(bad), _issue_builder(t, okey, describe_order)))
            invalid |= bad
            order = np.where(bad, np.nan, ovals)
        extras = {h: col(j) for h, j in extra_cols}
    return _Parsed(values, texts, usable, invalid, plane, order, t.rows, t.lines, t.sheet, extras, okey is not None,
                   problems, complete)


def _maybe_datetimes(txt: pd.Series, vals: FloatArray, empty: BoolArray) -> FloatArray:
    """ISO date-time timestamps (or XLSX datetimes) → POSIX seconds, when no cell is numeric."""
    nonnum = np.isnan(vals) & ~empty
    if not nonnum.any() or np.isfinite(vals).any():
        return vals
    dt = pd.to_datetime(txt.where(~pd.Series(empty, index=txt.index), None), errors="coerce", format="ISO8601")
    if dt.dt.tz is not None:
        dt = dt.dt.tz_convert("UTC").dt.tz_localize(None)
    ok = dt.notna().to_numpy(dtype=bool)
    if not ok[nonnum].all():
        return vals
    ns = dt.astype("datetime64[ns]").to_numpy(dtype="datetime64[ns]").astype(np.int64).astype(float)
    return np.where(ok, ns / 1e9, np.nan)
