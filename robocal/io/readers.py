"""Readers: bytes → text tables (text decoding, delimiter sniffing, pyarrow/C CSV readers, XLSX sheets).

Every reader checks the header (width, required columns, duplicates) before any cell is parsed, so a file of an
absurd shape is refused at once, and numbers each data row twice: ``rows`` (1-based data row, header not
counted) and ``lines`` (what the user's editor or spreadsheet shows: header and leading blank lines counted; for
XLSX the Excel row).
"""

from __future__ import annotations

import csv
import io
import re
import warnings
import zipfile
from typing import Any

import numpy as np
import pandas as pd

from ..data import DataIssue
from ._common import _BLANK_LINE, _KEYS, MAX_COLUMNS, NUMERIC, DataFormatError, _Ctx, _Table, _where

_NUL_SAMPLE = 65536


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
    frame = _fast_csv(text, delim, name, skipped)
    if frame is None:
        frame = _exact_csv(text, delim, name, skipped)
    header = [str(v).strip() for v in frame.iloc[0].tolist()]
    body = frame.iloc[1:].reset_index(drop=True)
    body.columns = pd.RangeIndex(body.shape[1])
    rows = np.arange(1, len(body) + 1, dtype=np.int64)
    return _Table(sheet="", header=header, frame=body, rows=rows, lines=_text_lines(text, delim, body) + skipped)


def _text_lines(text: str, delim: str, body: pd.DataFrame) -> np.ndarray:
    """Editor line of each data row: row + 1, unless quoted cells span lines (then counted by the csv module)."""
    n = body.shape[0]
    simple = np.arange(2, n + 2, dtype=np.int64)
    if '"' not in text or not any(bool(body[j].astype(str).str.contains("\n", regex=False).any()) for j in body):
        return simple
    starts: list[int] = []
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim)
    prev = 0
    for _ in reader:
        starts.append(prev + 1)
        prev = reader.line_num
    got = np.asarray(starts[1 : n + 1], dtype=np.int64)
    return got if got.shape == (n,) else simple


def _fast_csv(text: str, delim: str, name: str = "", skipped: int = 0) -> pd.DataFrame | None:
    """pyarrow's CSV reader (about 10× faster) for regular files: no blank lines, no ragged rows.

    Returns None whenever the exact reader is needed (blank lines must keep their row numbers, quoted cells may
    span lines) or pyarrow is unavailable; both readers give identical frames otherwise. A ragged row of a file
    without quotes is refused here at once, named as the exact reader would name it (without parsing the file a
    second time).
    """
    if _BLANK_LINE.search(text.rstrip()) is not None:
        return None
    try:
        import pyarrow as pa
        import pyarrow.csv as pcsv
    except ImportError:
        return None
    ragged: list[Any] = []

    def on_invalid(row: Any) -> str:
        ragged.append(row)
        return "error"

    quoted = '"' in text
    try:
        table = pcsv.read_csv(
            io.BytesIO(text.encode("utf-8")),
            read_options=pcsv.ReadOptions(autogenerate_column_names=True, use_threads=False),
            parse_options=pcsv.ParseOptions(delimiter=delim, invalid_row_handler=None if quoted else on_invalid),
            convert_options=pcsv.ConvertOptions(
                column_types={f"f{i}": pa.string() for i in range(MAX_COLUMNS + 1)},
                null_values=[],
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )
    except Exception:  # any pyarrow failure: the exact C reader decides (and names the row)
        if ragged and ragged[0].number is not None:
            row = ragged[0]
            raise DataFormatError(
                f"{name}: {_where(row.number - 1, row.number + skipped)}: expected {row.expected_columns} fields, "
                f"found {row.actual_columns}{_ragged_hint(delim, row.expected_columns, row.actual_columns)}"
            ) from None
        return None
    frame: pd.DataFrame = table.to_pandas()
    frame.columns = pd.RangeIndex(frame.shape[1])
    return frame


def _ragged_hint(delim: str, expected: int, found: int) -> str:
    if delim == "," and found > expected:
        return " (decimal commas in a comma-separated file? use '.' as decimal point or ';' as delimiter)"
    return ""


def _exact_csv(text: str, delim: str, name: str, skipped: int = 0) -> pd.DataFrame:
    """pandas' C reader; ``skipped`` leading blank lines were removed from ``text`` (for the line in messages)."""
    try:
        return pd.read_csv(
            io.StringIO(text),
            sep=delim,
            header=None,
            dtype=str,
            keep_default_na=False,
            na_filter=False,
            skip_blank_lines=False,
            engine="c",
            quotechar='"',
        )
    except pd.errors.EmptyDataError:
        raise DataFormatError(f"{name}: file is empty") from None
    except pd.errors.ParserError as e:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(e))
        if m:
            exp, line, saw = (int(g) for g in m.groups())
            hint = _ragged_hint(delim, exp, saw)
            raise DataFormatError(f"{name}: {_where(line - 1, line + skipped)}: expected {exp} fields, found {saw}{hint}") from None
        raise DataFormatError(f"{name}: cannot parse as CSV ({str(e).strip()})") from None
    except (UnicodeError, ValueError) as e:
        raise DataFormatError(f"{name}: cannot parse as CSV ({e})") from None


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
            frame = (
                pd.DataFrame(cells, columns=pd.RangeIndex(width), dtype=object)
                if cells
                else pd.DataFrame(columns=pd.RangeIndex(width), dtype=object)
            )
            rows = np.arange(1, len(body) + 1, dtype=np.int64)
            # raw[k] is Excel row k + 1 (openpyxl's read-only rows start at row 1), the header is Excel row start + 1
            tables.append(_Table(sheet=title, header=header, frame=frame, rows=rows, lines=rows + start + 1))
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
