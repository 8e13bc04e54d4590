"""Readers: bytes → text tables (text decoding, delimiter sniffing, the csv module's reader, XLSX sheets).

Every reader checks the header (width, required columns, duplicates) before any cell is parsed, so a file of an
absurd shape is refused at once, and numbers each data row twice: ``rows`` (1-based data row, header not
counted) and ``lines`` (what the user's editor or spreadsheet shows: header and leading blank lines counted; for
XLSX the Excel row).
"""

from __future__ import annotations

import contextlib
import csv
import gc
import io
import operator
import warnings
import zipfile
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..data import DataIssue
from ._common import (
    _BLANK_LINE,
    _KEYS,
    MAX_BYTES,
    MAX_COLUMNS,
    NUMERIC,
    DataFormatError,
    _Ctx,
    _LazyColumns,
    _Table,
    _where,
)

_NUL_SAMPLE = 65536
csv.field_size_limit(max(csv.field_size_limit(), MAX_BYTES))  # a cell may be as long as a file may be


def _check_size(name: str, size: int, max_bytes: int) -> None:
    if size > max_bytes:
        raise DataFormatError(
            f"{name}: file is {size / 1e6:.1f} MB, larger than the limit of {max_bytes / 1e6:.1f} MB ({max_bytes} bytes)"
        )


def _required_names(ctx: _Ctx) -> list[str]:
    return [NUMERIC[i] for i, k in enumerate(_KEYS) if k in ctx.required]


def check_header(header: list[str], ctx: _Ctx, sheet: str = "") -> None:
    """Refuse a header that is too wide, repeats a name or lacks a required column — before cells are parsed."""
    where = f"sheet {sheet!r}: " if sheet else ""
    if len(header) > MAX_COLUMNS:
        raise DataFormatError(
            f"{ctx.filename}: {where}{len(header)} columns in the header line; at most {MAX_COLUMNS} are supported "
            f"(a measurement file has {', '.join(NUMERIC)}, plane, timestamp or seq, and a few extra columns)"
        )
    seen: dict[str, int] = {}
    for j, h in enumerate(header):
        key = h.strip().lower()
        if not key:
            continue
        if key in seen:
            raise DataFormatError(
                f"{ctx.filename}: {where}duplicate column {h.strip()!r} (columns {seen[key] + 1} and {j + 1})"
            )
        seen[key] = j
    missing = [NUMERIC[i] for i, k in enumerate(_KEYS) if k in ctx.required and k not in seen]
    if missing:
        found = ", ".join(h.strip() for h in header if h.strip())
        hint = ""
        if header and _looks_numeric(header[0].strip()):
            hint = f"; the first line looks like data: a header row {', '.join(_required_names(ctx))} is required"
        raise DataFormatError(f"{ctx.filename}: {where}missing columns: {', '.join(missing)} (found: {found}){hint}")


def _looks_numeric(s: str) -> bool:
    try:
        float(s.replace(",", "."))
    except ValueError:
        return False
    return True


def _utf16_without_bom(data: bytes) -> str | None:
    """'utf-16-le' / 'utf-16-be' when NUL bytes sit at every other position (ASCII text saved as UTF-16), else None."""
    head = data[:_NUL_SAMPLE]
    even, odd = head[0::2], head[1::2]
    if len(odd) < 2:
        return None
    n_even, n_odd = even.count(0), odd.count(0)
    if n_odd >= len(odd) // 2 and n_even <= len(even) // 100:
        return "utf-16-le"
    if n_even >= len(even) // 2 and n_odd <= len(odd) // 100:
        return "utf-16-be"
    return None


def _decode(data: bytes, ctx: _Ctx) -> str:
    name = ctx.filename
    if data.startswith(b"PK\x03\x04"):
        raise DataFormatError(f"{name}: this is a ZIP/XLSX workbook, not CSV text; give it the .xlsx extension")
    if data.startswith(b"\xd0\xcf\x11\xe0"):
        raise DataFormatError(f"{name}: this is a legacy Excel .xls file, not CSV text; save it as .xlsx or .csv")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return data.decode("utf-16")
        except UnicodeDecodeError:
            raise DataFormatError(f"{name}: invalid UTF-16 text") from None
    if b"\x00" in data[:_NUL_SAMPLE]:
        codec = _utf16_without_bom(data)
        if codec is None:
            raise DataFormatError(f"{name}: binary data (NUL bytes), not a text CSV file")
        try:
            return data.decode(codec)
        except UnicodeDecodeError:
            raise DataFormatError(
                f"{name}: looks like UTF-16 text without a byte-order mark, but is not valid {codec.upper()}; "
                "save it as UTF-8"
            ) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        text = data.decode("latin-1")
        ctx.add(
            DataIssue(0, "", f"not valid UTF-8 (byte {e.start}); decoded as Latin-1", excluded=False, kind="format")
        )
    sample = text[:_NUL_SAMPLE]
    if sample:
        ctrl = sum(1 for c in sample if ord(c) < 32 and c not in "\t\r\n") + sample.count("\ufffd")
        if ctrl > max(2, len(sample) // 100):
            raise DataFormatError(f"{name}: binary data (control characters), not a text CSV file")
    return text


def _split_header(header_line: str, delim: str) -> list[str]:
    try:
        return next(csv.reader([header_line], delimiter=delim))
    except (csv.Error, StopIteration):
        return []


def _sniff_delimiter(header_line: str) -> tuple[str, int]:
    best, best_n = ",", 0
    for delim in (",", ";", "\t"):
        n = len(_split_header(header_line, delim))
        if n > best_n:
            best, best_n = delim, n
    return best, best_n


def _read_text(data: bytes, ctx: _Ctx, ext: str) -> _Table:
    name = ctx.filename
    text = _decode(data, ctx)
    skipped = 0  # leading blank lines (the header is the first non-blank line)
    if text[:1].isspace():
        stripped = text.lstrip()
        skipped = text.count("\n", 0, len(text) - len(stripped))
        text = stripped
    if not text:
        raise DataFormatError(f"{name}: file is empty")
    eol = text.find("\n")
    first = (text if eol < 0 else text[:eol]).rstrip("\r")
    delim, nfields = _sniff_delimiter(first)
    if ext == ".tsv" and "\t" in first:
        delim = "\t"
    ctx.decimal_comma = delim != ","
    if nfields < 2:
        shown = first.strip()
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise DataFormatError(
            f"{name}: missing columns: {', '.join(_required_names(ctx))} (found a single column {shown!r}); "
            "wrong delimiter? columns must be separated by ',', ';' or tab"
        )
    check_header(_split_header(first, delim), ctx)
    header, cols = _columns_of_text(text, delim, name, skipped)
    n = len(cols.lines) if isinstance(cols, _LazyColumns) else len(cols[0]) if cols else 0
    rows = np.arange(1, n + 1, dtype=np.int64)
    # unquoted ASCII text without a space or tab (other than the delimiter): no cell needs stripping
    bare = '"' not in text and text.isascii() and not any(c in text for c in " \t\v\f\x1c\x1d\x1e\x1f" if c != delim)
    return _Table(sheet="", header=[v.strip() for v in header], cols=cols, rows=rows,
                  lines=_text_lines(text, delim, cols, n) + skipped, bare=bare)


def _text_lines(text: str, delim: str, cols: list[list[str]] | _LazyColumns, n: int) -> NDArray[np.int64]:
    """Editor line of each data row: row + 1, unless quoted cells span lines (then counted by the csv module)."""
    simple = np.arange(2, n + 2, dtype=np.int64)
    if '"' not in text or not any("\n" in "".join(c) for c in cols):
        return simple
    starts: list[int] = []
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim)
    prev = 0
    for _ in reader:
        starts.append(prev + 1)
        prev = reader.line_num
    got = np.asarray(starts[1 : n + 1], dtype=np.int64)
    return got if got.shape == (n,) else simple


@contextlib.contextmanager
def _no_gc() -> Iterator[None]:
    """Cyclic garbage collection paused while millions of cells are created (none of them forms a cycle)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _columns_of_text(text: str, delim: str, name: str, skipped: int = 0
                     ) -> tuple[list[str], list[list[str]] | _LazyColumns]:
    """(header cells, data columns) of a CSV text: :func:`_records`, split into columns.

    Text without quotes is split with str methods, as the csv module would split it (lines end at ``\\r``,
    ``\\n`` or ``\\r\\n``; a cell is everything between two delimiters).
    """
    with _no_gc():
        if '"' in text:
            records = _records(text, delim, name, skipped)
            return records[0], [list(c) for c in zip(*records[1:], strict=True)] if len(records) > 1 \
                else [[] for _ in records[0]]
        norm = text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text
        counts, empty = _line_counts(norm, delim)
        width = int(counts[0]) + 1
        if _BLANK_LINE.search(text.rstrip()) is None:
            # no inner blank line: a rectangular table is expected (empty lines at the end, or of a '\r'-only
            # file, are not rows)
            bad = np.flatnonzero(~empty & (counts != width - 1))
            if len(bad):
                _refuse_width(name, int(bad[0]), width, int(counts[bad[0]]) + 1, delim, skipped)
            if empty.any():
                norm = "\n".join(ln for ln in norm.split("\n") if ln) + "\n"
        else:
            wide = np.flatnonzero(counts > width - 1)
            if len(wide):
                _refuse_width(name, int(wide[0]), width, int(counts[wide[0]]) + 1, delim, skipped)
            if empty.any() or (counts != width - 1).any():  # rows of empty cells, short rows: padded
                lines = norm.split("\n")[: len(counts)]
                padded = [(ln.split(delim) if ln else []) for ln in lines]
                records = [r + [""] * (width - len(r)) for r in padded]
                return records[0], [list(c) for c in zip(*records[1:], strict=True)] if len(records) > 1 \
                    else [[] for _ in records[0]]
        lines = norm.split("\n")
        if norm.endswith("\n"):
            lines.pop()  # the last line end starts no record
        return lines[0].split(delim), _LazyColumns(lines[1:], delim, width)


def _line_counts(norm: str, delim: str) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Per line of ``\\n``-separated text (a last line end starts no line): delimiters (n,), and whether empty (n,)."""
    lines = norm.split("\n")
    if len(lines) > 1 and lines[-1] == "":
        lines.pop()
    counts = np.fromiter(map(operator.methodcaller("count", delim), lines), dtype=np.int64, count=len(lines))
    return counts, np.fromiter(map(operator.not_, lines), dtype=bool, count=len(lines))


def _refuse_width(name: str, k: int, width: int, found: int, delim: str, skipped: int) -> None:
    """Refuse record ``k`` (0-based, the header 0) with ``found`` cells where the header has ``width``."""
    raise DataFormatError(
        f"{name}: {_where(k, k + 1 + skipped)}: expected {width} fields, found {found}{_ragged_hint(delim, width, found)}"
    )


def _records(text: str, delim: str, name: str, skipped: int = 0) -> list[list[str]]:
    """The records of a CSV text (the header first), every one as wide as the header.

    Standard CSV (``"`` quotes, doubled inside a quoted cell; cells kept as written). A row wider than the header
    is refused, named by its line; a blank line is a row of empty cells (it keeps its row number). A file without
    inner blank lines and without quotes must be rectangular: a shorter row is refused at once too; otherwise
    shorter rows get empty cells. ``skipped`` leading blank lines were removed from ``text`` (for the line in
    messages).
    """
    try:
        with _no_gc():
            records = list(csv.reader(io.StringIO(text, newline=""), delimiter=delim))
    except csv.Error as e:
        raise DataFormatError(f"{name}: cannot parse as CSV ({e})") from None
    if not records:
        raise DataFormatError(f"{name}: file is empty")
    width = len(records[0])
    quoted = '"' in text
    if _BLANK_LINE.search(text.rstrip()) is None:
        # no inner blank line: a rectangular table is expected (empty lines at the end, or of a '\r'-only file, are
        # not rows)
        kept = [r for r in records if r]
        bad = next((k for k, r in enumerate(records) if r and len(r) != width), None)
        if bad is None:
            return kept
        if not quoted:
            found = len(records[bad])
            raise DataFormatError(
                f"{name}: {_where(bad, bad + 1 + skipped)}: expected {width} fields, found {found}"
                f"{_ragged_hint(delim, width, found)}"
            )
    wide = next((k for k, r in enumerate(records) if len(r) > width), None)
    # a quote left open swallows the rest of the file: the last record, refused before its width is counted
    if (wide is None or wide == len(records) - 1) and quoted and _open_quote_at_end(text, delim, len(records)):
        raise DataFormatError(
            f"{name}: cannot parse as CSV (Error tokenizing data. C error: EOF inside string starting at row "
            f"{len(records) - 1})"
        )
    if wide is not None:
        found = len(records[wide])
        raise DataFormatError(
            f"{name}: {_where(wide, wide + 1 + skipped)}: expected {width} fields, found {found}"
            f"{_ragged_hint(delim, width, found)}"
        )
    return [r if len(r) == width else r + [""] * (width - len(r)) for r in records]


def _open_quote_at_end(text: str, delim: str, n_records: int) -> bool:
    """Whether the last record ends inside a quoted cell (a quote opened and never closed)."""
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim)
    start = 0
    for k, _ in enumerate(reader):
        if k == n_records - 2:
            start = reader.line_num
    tail = "".join(io.StringIO(text, newline="").readlines()[start:]) if n_records > 1 else text
    try:
        list(csv.reader(io.StringIO(tail, newline=""), delimiter=delim, strict=True))
    except csv.Error as e:
        return "unexpected end of data" in str(e)
    return False


def _ragged_hint(delim: str, expected: int, found: int) -> str:
    if delim == "," and found > expected:
        return " (decimal commas in a comma-separated file? use '.' as decimal point or ';' as delimiter)"
    return ""


def _cell_text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "TRUE" if v else "FALSE"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if hasattr(v, "isoformat"):
        return str(v.isoformat())
    return str(v)


def _read_xlsx(data: bytes, ctx: _Ctx, max_bytes: int) -> list[_Table]:
    name = ctx.filename
    if not data.startswith(b"PK"):
        hint = " (is it a CSV file renamed to .xlsx?)" if b"\x00" not in data[:4096] else ""
        raise DataFormatError(f"{name}: not a valid .xlsx workbook: not a ZIP container{hint}")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            unpacked = sum(i.file_size for i in zf.infolist())
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise DataFormatError(f"{name}: not a valid .xlsx workbook ({e})") from None
    if unpacked > 20 * max_bytes:
        raise DataFormatError(f"{name}: workbook unpacks to {unpacked / 1e6:.0f} MB, larger than allowed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # openpyxl warns about unsupported extensions (data validation, styles)
        try:
            return _read_sheets(data, ctx)
        except DataFormatError:
            raise
        except Exception as e:  # any failure inside a corrupt workbook is a format error, not a traceback
            raise DataFormatError(f"{name}: not a valid .xlsx workbook ({type(e).__name__}: {e})") from e


def _open_workbook(data: bytes, data_only: bool) -> Any:
    import openpyxl  # local import: only needed for workbooks

    return openpyxl.load_workbook(io.BytesIO(data), read_only=True, data_only=data_only, keep_links=False)


def _blank(v: Any) -> bool:
    return v is None or (isinstance(v, str) and not v.strip())


def _sheet_rows(ws: Any, ctx: _Ctx) -> list[tuple[Any, ...]]:
    """All rows of a sheet (from Excel row 1), refusing one wider than MAX_COLUMNS before reading its cells."""
    title = str(ws.title)
    width = ws.max_column  # from the sheet's <dimension> tag: known before any cell is read
    if isinstance(width, int) and width > MAX_COLUMNS:
        raise DataFormatError(
            f"{ctx.filename}: sheet {title!r} is {width} columns wide; at most {MAX_COLUMNS} are supported "
            "(delete the unused columns on the right)"
        )
    raw = []
    for r in ws.iter_rows(values_only=True):
        if len(r) > MAX_COLUMNS and not all(_blank(v) for v in r[MAX_COLUMNS:]):
            raise DataFormatError(
                f"{ctx.filename}: sheet {title!r} has more than {MAX_COLUMNS} columns; at most {MAX_COLUMNS} are "
                "supported"
            )
        raw.append(tuple(r))
    return raw


def _read_sheets(data: bytes, ctx: _Ctx) -> list[_Table]:
    name = ctx.filename
    tables: list[_Table] = []
    partial: list[str] = []
    ignored: list[str] = []
    formulas: Any = None  # second, formula-text view of the workbook, opened only when a cell has no value
    wb = _open_workbook(data, data_only=True)
    try:
        for ws in wb.worksheets:
            title = str(ws.title)
            raw = _sheet_rows(ws, ctx)
            start = 0
            while start < len(raw) and all(_blank(v) for v in raw[start]):
                start += 1
            if start == len(raw):
                ignored.append(f"sheet {title!r} is empty")
                continue
            header = [_cell_text(v).strip() for v in raw[start]]
            keys = {h.lower() for h in header}
            if not keys & set(ctx.required):
                ignored.append(f"sheet {title!r} has no {', '.join(_required_names(ctx))} header")
                continue
            try:
                check_header(header, ctx, title)
            except DataFormatError as e:
                if "missing columns" not in str(e):
                    raise
                partial.append(str(e))
                continue
            body = raw[start + 1 :]
            width = max([len(header), *(len(r) for r in body)]) if body else len(header)
            header = header + [""] * (width - len(header))
            cells = [[_cell_text(v) for v in r] + [""] * (width - len(r)) for r in body]
            named = [j for j, h in enumerate(header) if h]
            holes = [
                (i, j)
                for i, r in enumerate(body)
                if not all(_blank(v) for v in r)
                for j in named
                if j >= len(r) or r[j] is None
            ]
            if holes:  # formula cells without a cached value read as None: show their formula instead
                if formulas is None:
                    formulas = _open_workbook(data, data_only=False)
                ftext = [tuple(r) for r in formulas[title].iter_rows(values_only=True)][start + 1 :]
                for i, j in holes:
                    f = ftext[i][j] if i < len(ftext) and j < len(ftext[i]) else None
                    if isinstance(f, str) and f.startswith("="):
                        cells[i][j] = f
            cols = [list(c) for c in zip(*cells, strict=True)] if cells else [[] for _ in header]
            rows = np.arange(1, len(body) + 1, dtype=np.int64)
            # raw[k] is Excel row k + 1 (openpyxl's read-only rows start at row 1), the header is Excel row start + 1
            tables.append(_Table(sheet=title, header=header, cols=cols, rows=rows, lines=rows + start + 1))
    finally:
        wb.close()
        if formulas is not None:
            formulas.close()
    if partial:
        raise DataFormatError(partial[0])
    if not tables:
        why = "; ".join(ignored) if ignored else "no worksheets"
        raise DataFormatError(f"{name}: no sheet with columns {', '.join(_required_names(ctx))} ({why})")
    for msg in ignored:
        ctx.add(DataIssue(0, "", f"{msg}; ignored", excluded=False, kind="format"))
    return tables
