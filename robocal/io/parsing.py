"""Parsing: a text table → numbers, validity, plane labels and order per row, with line/column messages.

Cells are parsed column by column with vectorised casts; the per-cell messages are built later (``_Problems``),
only for a file that is not refused, so a file whose every row is invalid is refused after parsing alone.
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable
from datetime import UTC, datetime

import numpy as np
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
    Cells,
    DataFormatError,
    IntpArray,
    _Ctx,
    _LazyColumns,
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
            if t.n == 0 or not any(map(str.strip, t.cols[j])):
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


_SPACE = re.compile(r"\s")


def _strip(cells: Cells) -> Cells:
    """Cells without leading and trailing whitespace (``str.strip``; ``cells`` itself when none has any)."""
    if _SPACE.search("".join(cells)) is None:
        return cells
    return list(map(str.strip, cells))


def _is_empty(cells: Cells) -> BoolArray:
    """(n,) True where a cell is the empty string."""
    if "" not in cells:
        return np.zeros(len(cells), dtype=bool)
    return np.fromiter(map(operator.not_, cells), dtype=bool, count=len(cells))


_DC = re.compile(_DECIMAL_COMMA)


def _numbers(txt: Cells, ctx: _Ctx, empty: BoolArray | None = None) -> tuple[FloatArray, BoolArray]:
    """Stripped text cells (n,) → floats (NaN where not a number) and the empty mask, both (n,) (``empty``: the
    mask when known)."""
    if ctx.decimal_comma and "," in "".join(txt):
        hits = [m for m in map(_DC.match, txt) if m is not None]
        if hits:
            example = hits[0].string
            txt = [m.group(1) + "." + m.group(2) if (m := _DC.match(c)) else c for c in txt]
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
    return _floats(txt) + 0.0, _is_empty(txt) if empty is None else empty  # + 0.0: -0 reads as 0


# a cell that Python's float() reads, in ASCII without digit separators (what pd.to_numeric read): one per line
_NUMBER_LINE = re.compile(
    r"^[ \t\r\f\v]*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf(?:inity)?|nan)[ \t\r\f\v]*$",
    re.ASCII | re.IGNORECASE | re.MULTILINE,
)


def _floats(txt: Cells) -> FloatArray:
    """Text cells (n,) → floats (n,), NaN where a cell is not a number: Python's float syntax in ASCII without
    digit separators.

    A column of plain ASCII numbers is read by ``float`` at once; otherwise one regular-expression pass over the
    column finds the cells that are numbers, and only those are read.
    """
    n = len(txt)
    joined = "".join(txt)
    if joined.isascii() and "_" not in joined:
        try:
            return np.fromiter(map(float, txt), dtype=np.float64, count=n)
        except ValueError:
            pass
    out = np.full(n, np.nan)
    if not n:
        return out
    lengths = np.fromiter(map(len, txt), dtype=np.int64, count=n)
    starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    text = "\n".join(txt)
    hits = [(m.start(), m.end(), m.group()) for m in _NUMBER_LINE.finditer(text)]
    if hits:
        begin = np.asarray([h[0] for h in hits], dtype=np.int64)
        at = np.minimum(np.searchsorted(starts, begin), n - 1)
        # a whole cell matched (a line of a cell that holds a line end is no number)
        keep = (starts[at] == begin) & (starts[at] + lengths[at] == np.asarray([h[1] for h in hits]))
        out[at[keep]] = [float(h[2]) for h, k in zip(hits, keep.tolist(), strict=True) if k]
    return out


def _digits(cell: str) -> int:
    pos = cell.find(".")
    pos = cell.find(",") if pos < 0 else pos
    return len(cell) - pos - 1 if pos >= 0 and "e" not in cell and "E" not in cell else 0


def _decimal_digits(txt: Cells) -> NDArray[np.int64]:
    """Digits after the decimal point ('.' or ',') as written, (n,); 0 for integers and exponent notation."""
    return np.fromiter(map(_digits, txt), dtype=np.int64, count=len(txt))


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


def _parse_table(t: _Table, ctx: _Ctx, stop_when_all_invalid: bool = False) -> _Parsed:
    """Numbers, validity, plane and order of one table; bad cells as lazily described ``_Problems``.

    With ``stop_when_all_invalid`` (a single-table file), parsing stops as soon as every row is invalid: the file
    will be refused and only its first problem is reported (``complete`` is then False).
    """
    known, extra_cols = _columns(t, ctx)
    n = t.n
    stripped = t.cols if t.bare else [_strip(c) for c in t.cols]  # bare: columns split when asked for
    empties: dict[int, BoolArray] = {}

    def col(j: int) -> Cells:
        return stripped[j][:n]

    def empty_of(j: int) -> BoolArray:
        if j not in empties:
            empties[j] = _is_empty(stripped[j])
        return empties[j][:n]

    # empty rows: trailing ones are dropped, inner ones reported once
    nonempty = np.zeros(n, dtype=bool)
    if n:
        if t.bare and isinstance(t.cols, _LazyColumns):
            nonempty = t.cols.nonempty_rows()
        else:
            for j in range(len(stripped)):
                nonempty |= ~empty_of(j)
        last = int(np.flatnonzero(nonempty)[-1]) + 1 if nonempty.any() else 0
        if last < n:
            n = last
            nonempty = nonempty[:n]
    t = _Table(t.sheet, t.header, t.cols, t.rows[:n], t.lines[:n], t.bare)
    r = ctx.ranges
    invalid = ~nonempty
    problems: list[_Problems] = []
    if (~nonempty).any():
        problems.append(_Problems(-1, np.flatnonzero(~nonempty), _issue_builder(t, "", lambda i: ("empty row", "invalid"))))
    values = np.full((n, 8), np.nan)
    texts: list[Cells] = []
    usable = np.zeros((n, 8), dtype=bool)
    complete = True
    for c, (key, disp) in enumerate(zip(_KEYS, NUMERIC, strict=True)):
        if key not in ctx.required:  # candidates: L and D are not read
            values[:, c] = 0.0
            usable[:, c] = True
            texts.append([""] * n)
            continue
        if stop_when_all_invalid and n and invalid.all():
            complete = False
            break
        txt = col(known[key])
        vals, empty = _numbers(txt, ctx, empty_of(known[key]))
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

            def describe(i: int, txt: Cells = txt, vals: FloatArray = vals, empty: BoolArray = empty,
                         finite: BoolArray = finite, rng: str = rng) -> tuple[str, str]:
                raw = str(txt[i])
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
    extras: dict[str, Cells] = {}
    if complete:
        # plane
        if _PLANE in known:
            ptxt = col(known[_PLANE])
            if t.sheet:  # 1.0 from XLSX → "1"
                ptxt = [_INT_FLOAT.sub(r"\1", c) for c in ptxt]
            plane = np.asarray(ptxt, dtype=str)
            pempty = _is_empty(ptxt) & nonempty
            if pempty.any():
                problems.append(
                    _Problems(8, np.flatnonzero(pempty), _issue_builder(t, _PLANE, lambda i: ("empty plane label", "invalid")))
                )
            invalid |= pempty
        # order
        if okey is not None:
            otxt = col(known[okey])
            ovals, oempty = _numbers(otxt, ctx, empty_of(known[okey]))
            if okey == _TIMESTAMP:
                ovals = _maybe_datetimes(otxt, ovals, oempty)
            finite = np.isfinite(ovals)
            not_int = finite & (np.mod(np.where(finite, ovals, 0.0), 1.0) != 0.0) if okey == _SEQ else np.zeros(n, bool)
            bad = (~finite | not_int) & nonempty
            if bad.any():

                def describe_order(i: int, otxt: Cells = otxt, ovals: FloatArray = ovals, oempty: BoolArray = oempty,
                                   not_int: BoolArray = not_int) -> tuple[str, str]:
                    raw = str(otxt[i])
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


_INT_FLOAT = re.compile(r"^(-?\d+)\.0$")
# ISO 8601 date and time as pandas' ISO8601 parser reads it: a date (year-month, month and day of one or two digits,
# '-' or '/'), optionally a time (hours, minutes, seconds, fraction to the nanosecond), optionally "Z" or an offset
_ISO = re.compile(
    r"(\d{4})([-/])(\d{1,2})(?:\2(\d{1,2})(?:[T ](\d{2})(?::(\d{2})(?::(\d{2})(?:\.(\d+))?)?)?)?)?"
    r"(Z|([+-])(\d{2}):?(\d{2})?)?",
    re.ASCII,
)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def _iso_seconds(cell: str) -> float:
    """An ISO 8601 date-time → POSIX seconds (UTC; without an offset the time is taken as UTC), NaN if none."""
    m = _ISO.fullmatch(cell)
    if m is None:
        return math.nan
    y, _, mo, d, hh, mi, ss, frac, zone, sign, zh, zm = m.groups()
    try:
        dt = datetime(int(y), int(mo), int(d or 1), int(hh or 0), int(mi or 0), int(ss or 0), tzinfo=UTC)
    except ValueError:
        return math.nan
    delta = dt - _EPOCH
    ns = (delta.days * 86400 + delta.seconds) * 1_000_000_000 + int((frac or "").ljust(9, "0")[:9] or 0)
    if sign:
        ns -= (1 if sign == "+" else -1) * (int(zh) * 3600 + int(zm or 0) * 60) * 1_000_000_000
    return float(ns) / 1e9


def _maybe_datetimes(txt: Cells, vals: FloatArray, empty: BoolArray) -> FloatArray:
    """ISO date-time timestamps (or XLSX datetimes) (n,) → POSIX seconds (n,), when no cell is numeric."""
    nonnum = np.isnan(vals) & ~empty
    if not nonnum.any() or np.isfinite(vals).any():
        return vals
    secs = np.fromiter(map(_iso_seconds, txt), dtype=np.float64, count=len(txt))
    ok = np.isfinite(secs) & ~empty
    if not ok[nonnum].all():
        return vals
    return np.where(ok, secs, np.nan)
