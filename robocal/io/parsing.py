"""Parsing: a text table → numbers, validity, plane labels and order per row, with row/column messages."""

from __future__ import annotations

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
    _Ctx,
    _loc,
    _Parsed,
    _Table,
)


def _columns(t: _Table, ctx: _Ctx) -> tuple[dict[str, int], list[tuple[str, int]]]:
    """Map normalised required/known keys → column index; list extra (name, index) pairs."""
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
        if key in _KEYS or key in (_PLANE, _TIMESTAMP, _SEQ):
            known[key] = j
        if key not in _KEYS and key != _PLANE:
            extras.append((h, j))
    missing = [NUMERIC[i] for i, k in enumerate(_KEYS) if k not in known]
    if missing:
        found = ", ".join(h for h in t.header if h)
        hint = ""
        if t.header and _looks_numeric(t.header[0]):
            hint = "; the first line looks like data: a header row q1, ..., q6, L, D is required"
        raise DataFormatError(f"{ctx.filename}: {where}missing columns: {', '.join(missing)} (found: {found}){hint}")
    return known, extras


def _looks_numeric(s: str) -> bool:
    try:
        float(s.replace(",", "."))
    except ValueError:
        return False
    return True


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
        vals = pd.to_numeric(txt, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    return vals + 0.0, empty  # + 0.0: -0 reads as 0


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


def _parse_table(t: _Table, ctx: _Ctx) -> _Parsed:
    known, extra_cols = _columns(t, ctx)
    frame = t.frame
    n = frame.shape[0]
    txt_cols = {j: _strip(frame[j]) for j in range(frame.shape[1])}
    # empty rows: trailing ones are dropped, inner ones reported once
    if n:
        nonempty = np.zeros(n, dtype=bool)
        for s in txt_cols.values():
            nonempty |= (s != "").to_numpy(dtype=bool)
        last = int(np.flatnonzero(nonempty)[-1]) + 1 if nonempty.any() else 0
        if last < n:
            n = last
            frame = frame.iloc[:n]
            txt_cols = {j: s.iloc[:n] for j, s in txt_cols.items()}
            nonempty = nonempty[:n]
    else:
        nonempty = np.zeros(0, dtype=bool)
    rows = t.rows[:n]
    sheet = t.sheet
    r = ctx.ranges
    invalid = ~nonempty
    for i in np.flatnonzero(~nonempty):
        ctx.add(
            DataIssue(int(rows[i]), "", f"{_loc(sheet, int(rows[i]))}: empty row", excluded=True, sheet=sheet or None)
        )
    values = np.full((n, 8), np.nan)
    texts: list[pd.Series] = []
    usable = np.zeros((n, 8), dtype=bool)
    for c, (key, disp) in enumerate(zip(_KEYS, NUMERIC, strict=True)):
        txt = txt_cols[known[key]]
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
        bad_i = np.flatnonzero(bad)
        raw = txt.iloc[bad_i].tolist()
        for b, i in enumerate(bad_i):
            loc = _loc(sheet, int(rows[i]), disp)
            if empty[i]:
                msg, kind = f"{loc}: empty cell", "invalid"
            elif np.isnan(vals[i]):
                msg, kind = f"{loc}: {_bad_number_message(str(raw[b]))}", "invalid"
            elif not finite[i]:
                msg, kind = f"{loc}: not a finite number ({str(raw[b])!r})", "invalid"
            else:
                msg, kind = f"{loc}: {raw[b]} is out of range ({rng})", "out_of_range"
            ctx.add(DataIssue(int(rows[i]), disp, msg, excluded=True, sheet=sheet or None, kind=kind), c)
    # plane
    if _PLANE in known:
        ptxt = txt_cols[known[_PLANE]]
        ptxt = ptxt.str.replace(r"^(-?\d+)\.0$", r"\1", regex=True) if sheet else ptxt  # 1.0 from XLSX → "1"
        plane = ptxt.to_numpy(dtype=str)
        pempty = (ptxt == "").to_numpy(dtype=bool) & nonempty
        for i in np.flatnonzero(pempty):
            loc = _loc(sheet, int(rows[i]), _PLANE)
            ctx.add(DataIssue(int(rows[i]), _PLANE, f"{loc}: empty plane label", excluded=True, sheet=sheet or None), 8)
        invalid |= pempty
    else:
        plane = np.full(n, sheet or ctx.default_plane)
    # order
    order = np.full(n, np.nan)
    okey = _TIMESTAMP if _TIMESTAMP in known else _SEQ if _SEQ in known else None
    if okey is not None:
        otxt = txt_cols[known[okey]]
        ovals, oempty = _numbers(otxt, ctx)
        if okey == _TIMESTAMP:
            ovals = _maybe_datetimes(otxt, ovals, oempty)
        finite = np.isfinite(ovals)
        not_int = finite & (np.mod(np.where(finite, ovals, 0.0), 1.0) != 0.0) if okey == _SEQ else np.zeros(n, bool)
        bad = (~finite | not_int) & nonempty
        bad_i = np.flatnonzero(bad)
        raw = otxt.iloc[bad_i].tolist()
        for b, i in enumerate(bad_i):
            loc = _loc(sheet, int(rows[i]), okey)
            if oempty[i]:
                msg = f"{loc}: empty cell"
            elif not_int[i]:
                msg = f"{loc}: not an integer ({str(raw[b])!r})"
            elif np.isnan(ovals[i]):
                msg = f"{loc}: {_bad_number_message(str(raw[b]))}"
            else:
                msg = f"{loc}: not a finite number ({str(raw[b])!r})"
            ctx.add(DataIssue(int(rows[i]), okey, msg, excluded=True, sheet=sheet or None), 9)
        invalid |= bad
        order = np.where(bad, np.nan, ovals)
    extras = {h: txt_cols[j] for h, j in extra_cols}
    return _Parsed(values, texts, usable, invalid, plane, order, rows, sheet, extras, okey is not None)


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

