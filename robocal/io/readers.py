"""Readers: bytes → text tables (CSV text decoding and delimiter sniffing, pyarrow/C CSV readers, XLSX sheets)."""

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
from ._common import _BLANK_LINE, _KEYS, NUMERIC, DataFormatError, _Ctx, _Table


def _check_size(name: str, size: int, max_bytes: int) -> None:
    if size > max_bytes:
        raise DataFormatError(
            f"{name}: file is {size / 1e6:.1f} MB, larger than the limit of {max_bytes / 1e6:.1f} MB ({max_bytes} bytes)"
        )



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
    if b"\x00" in data[:65536]:
        raise DataFormatError(f"{name}: binary data (NUL bytes), not a text CSV file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        text = data.decode("latin-1")
        ctx.add(
            DataIssue(0, "", f"not valid UTF-8 (byte {e.start}); decoded as Latin-1", excluded=False, kind="format")
        )
    sample = text[:65536]
    if sample:
        ctrl = sum(1 for c in sample if ord(c) < 32 and c not in "\t\r\n") + sample.count("\ufffd")
        if ctrl > max(2, len(sample) // 100):
            raise DataFormatError(f"{name}: binary data (control characters), not a text CSV file")
    return text


def _sniff_delimiter(header_line: str) -> tuple[str, int]:
    best, best_n = ",", 0
    for delim in (",", ";", "\t"):
        try:
            n = len(next(csv.reader([header_line], delimiter=delim)))
        except (csv.Error, StopIteration):
            n = 0
        if n > best_n:
            best, best_n = delim, n
    return best, best_n


def _read_text(data: bytes, ctx: _Ctx, ext: str) -> _Table:
    name = ctx.filename
    text = _decode(data, ctx)
    if text[:1].isspace():
        text = text.lstrip()  # leading blank lines (the header is the first non-blank line)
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
            f"{name}: missing columns: {', '.join(NUMERIC)} (found a single column {shown!r}); "
            "wrong delimiter? columns must be separated by ',', ';' or tab"
        )
    frame = _fast_csv(text, delim)
    if frame is None:
        frame = _exact_csv(text, delim, name)
    header = [str(v).strip() for v in frame.iloc[0].tolist()]
    body = frame.iloc[1:].reset_index(drop=True)
    body.columns = pd.RangeIndex(body.shape[1])
    return _Table(sheet="", header=header, frame=body, rows=np.arange(1, len(body) + 1, dtype=np.int64))


def _fast_csv(text: str, delim: str) -> pd.DataFrame | None:
    """pyarrow's multi-threaded reader (about 10× faster) for regular files: no blank lines, no ragged rows.

    Returns None whenever the exact reader is needed (blank lines must keep their row numbers, ragged rows get
    row-numbered messages) or pyarrow is unavailable; both readers give identical frames otherwise.
    """
    if _BLANK_LINE.search(text.rstrip()) is not None:
        return None
    try:
        return pd.read_csv(
            io.BytesIO(text.encode("utf-8")), sep=delim, header=None, dtype=str, keep_default_na=False, engine="pyarrow"
        )
    except Exception:  # any pyarrow failure (or pyarrow missing): fall back to the exact C reader
        return None


def _exact_csv(text: str, delim: str, name: str) -> pd.DataFrame:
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
            hint = ""
            if delim == "," and saw > exp:
                hint = " (decimal commas in a comma-separated file? use '.' as decimal point or ';' as delimiter)"
            raise DataFormatError(f"{name}: row {line - 1}: expected {exp} fields, found {saw}{hint}") from None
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


def _read_sheets(data: bytes, ctx: _Ctx) -> list[_Table]:
    name = ctx.filename
    tables: list[_Table] = []
    partial: list[tuple[str, list[str], list[str]]] = []
    ignored: list[str] = []
    formulas: Any = None  # second, formula-text view of the workbook, opened only when a cell has no value
    wb = _open_workbook(data, data_only=True)
    try:
        for ws in wb.worksheets:
            title = str(ws.title)
            raw = [tuple(r) for r in ws.iter_rows(values_only=True)]
            start = 0
            while start < len(raw) and all(_blank(v) for v in raw[start]):
                start += 1
            if start == len(raw):
                ignored.append(f"sheet {title!r} is empty")
                continue
            header = [_cell_text(v).strip() for v in raw[start]]
            keys = {h.lower() for h in header}
            if not keys & set(_KEYS):
                ignored.append(f"sheet {title!r} has no q1..q6, L, D header")
                continue
            missing = [NUMERIC[i] for i, k in enumerate(_KEYS) if k not in keys]
            if missing:
                partial.append((title, missing, header))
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
            tables.append(
                _Table(sheet=title, header=header, frame=frame, rows=np.arange(1, len(body) + 1, dtype=np.int64))
            )
    finally:
        wb.close()
        if formulas is not None:
            formulas.close()
    if partial:
        title, missing, header = partial[0]
        found = ", ".join(h for h in header if h)
        raise DataFormatError(f"{name}: sheet {title!r}: missing columns: {', '.join(missing)} (found: {found})")
    if not tables:
        why = "; ".join(ignored) if ignored else "no worksheets"
        raise DataFormatError(f"{name}: no sheet with columns {', '.join(NUMERIC)} ({why})")
    for msg in ignored:
        ctx.add(DataIssue(0, "", f"{msg}; ignored", excluded=False, kind="format"))
    return tables

