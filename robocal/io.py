"""Data import and validation: CSV / XLSX measurement files → :class:`robocal.data.Dataset`.

Formats
-------
* CSV (``.csv``, ``.tsv``, ``.txt``): header row with columns ``q1..q6`` (deg), ``L`` (mm), ``D`` (mm), ``plane``
  (label), optional ``timestamp`` (s) or ``seq`` (integer) giving the sample order within its recording, and any
  extra columns (kept in ``Dataset.extra``). Names are case-insensitive and whitespace-stripped. Delimiter ``,``,
  ``;`` or tab (sniffed from the header); decimal commas are accepted in ``;``/tab files (reported as an issue).
  Without a ``plane`` column every row gets ``default_plane``.
* XLSX (``.xlsx``, ``.xlsm``): every sheet with a ``q1..q6, L, D`` header is read; without a ``plane`` column the
  sheet name is the plane label (the HSR-P layout), otherwise the CSV layout applies per sheet.

Validation never fits or drops silently: every problem is a :class:`robocal.data.DataIssue` with the 1-based data
row of the file (of its sheet for XLSX, header not counted). Invalid cells (empty, not a number, not finite, out of
:class:`Ranges`) always exclude their row. Exact duplicates and gross outliers are reported and excluded only with
``exclude_outliers=True``. Outlier screening (per sheet and plane, per column, in recording order, see
:class:`Screening`) has two detectors:

* ``glitch``: a value that jumps away from a centred 5-sample running median and back, by more than
  ``spike_threshold`` times the typical step of that column (90th percentile of |Δ| between consecutive samples).
  The recording moves smoothly enough that a genuine motion never does this to one column alone, while typing
  errors (a missing decimal point, an extra or wrong digit) do.
* ``outlier``: a value more than ``value_threshold`` robust standard deviations (1.4826·MAD) from the column median
  of its plane; this also works for unordered pose sets.

Large CSV files are read with pandas' pyarrow engine and pyarrow number casting when the file is regular (falling
back to the exact C reader / ``pd.to_numeric`` otherwise, with identical results).

Files that cannot be read as a table raise :class:`DataFormatError` (a ``ValueError``) whose message names the file
and, where applicable, sheet, row and column. Parsing is data-only (no eval, no pickle, no formulas evaluated;
XLSX formula cells give their cached value).
"""

from __future__ import annotations

import csv
import io
import math
import re
import warnings
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from robocal.data import DataIssue, Dataset, FloatArray

__all__ = [
    "DataFormatError",
    "Ranges",
    "Screening",
    "load_dataset",
    "load_dataset_bytes",
    "write_csv",
]

BoolArray = NDArray[np.bool_]

NUMERIC = ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D")  # display names, in Dataset order
_KEYS = ("q1", "q2", "q3", "q4", "q5", "q6", "l", "d")  # normalised header keys
_PLANE, _TIMESTAMP, _SEQ = "plane", "timestamp", "seq"
_TEXT_EXT = {".csv", ".tsv", ".txt"}
_XLSX_EXT = {".xlsx", ".xlsm"}
_NAN_WORDS = ["nan", "na", "n/a", "#n/a", "null", "none"]
_DECIMAL_COMMA = r"^([+-]?\d*),(\d+)$"
_RAD_LIMIT = 2.0 * math.pi * 1.05
_BLANK_LINE = re.compile(r"\n[ \t\r]*\n")


class DataFormatError(ValueError):
    """A file that cannot be imported; the message names file and, where applicable, sheet, row and column."""


@dataclass(frozen=True)
class Ranges:
    """Physical ranges; a value outside makes its row invalid (always excluded).

    Joint angles |q| <= ``q_abs_max_deg``; ``L_min_mm`` < L <= ``L_max_mm`` (lower bound exclusive);
    |D| <= ``D_abs_max_mm``.
    """

    q_abs_max_deg: float = 720.0
    L_min_mm: float = 0.0
    L_max_mm: float = 10000.0
    D_abs_max_mm: float = 100.0


@dataclass(frozen=True)
class Screening:
    """Gross-outlier screening thresholds (see the module docstring).

    Tuned on HSR-P: genuine motion reaches at most 2.4 typical steps from the running median, the entry errors at
    least 5.9, hence ``spike_threshold`` 4 (doubled for the first/last ``window // 2`` samples, whose median is
    off-centre). A value written with more decimals than 99 % of its column (a typed extra digit, e.g. -358.2291
    among -358.281, -358.298) is held to ``precision_factor`` × the threshold (HSR-P: 2.7 for the one such error,
    at most 1.1 for the ten genuine 4-decimal readings). Genuine values sit within 3.5 robust SDs of their plane's
    median, hence ``value_threshold`` 12. ``step_floor`` (q deg, L mm, D mm) keeps near-constant columns from
    flagging encoder-resolution noise. A value detector that would flag more than ``max_outlier_fraction`` of a
    column is treated as seeing a genuine cluster and flags nothing there. Groups with fewer than ``min_rows``
    valid values are not screened.
    """

    spike_threshold: float = 4.0
    value_threshold: float = 12.0
    window: int = 5
    step_quantile: float = 0.9
    step_floor: tuple[float, float, float] = (0.01, 0.1, 0.01)
    max_outlier_fraction: float = 0.01
    min_rows: int = 10
    precision_factor: float = 0.5


@dataclass
class _Table:
    """One sheet (or the CSV) as text cells: ``frame`` columns by position, names in ``header``."""

    sheet: str  # "" for CSV
    header: list[str]
    frame: pd.DataFrame  # str cells, "" = empty
    rows: NDArray[np.int64]  # 1-based data row numbers


@dataclass
class _Ctx:
    filename: str
    decimal_comma: bool
    ranges: Ranges
    default_plane: str
    issues: list[tuple[tuple[int, int, int], DataIssue]] = field(default_factory=list)
    table_index: int = 0

    def add(self, issue: DataIssue, col_index: int = -1) -> None:
        """Record an issue; file-level issues (row 0) sort first, then by table, row and column."""
        t = -1 if issue.row == 0 else self.table_index
        self.issues.append(((t, issue.row, col_index), issue))


@dataclass
class _Parsed:
    values: FloatArray  # (n, 8) q1..q6, L, D; NaN where invalid
    text: list[pd.Series]  # 8 columns of stripped number text (for the digits-as-written check)
    usable: BoolArray  # (n, 8) cell valid (finite and in range)
    invalid: BoolArray  # (n,) row excluded
    plane: NDArray[np.str_]
    order: FloatArray  # (n,) timestamp/seq, NaN without an order column
    rows: NDArray[np.int64]
    sheet: str
    extras: dict[str, pd.Series]  # name → str cells
    has_order: bool  # timestamp/seq column present


# ----------------------------------------------------------------------------------------------- public API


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


# ----------------------------------------------------------------------------------------------- reading


def _check_size(name: str, size: int, max_bytes: int) -> None:
    if size > max_bytes:
        raise DataFormatError(
            f"{name}: file is {size / 1e6:.1f} MB, larger than the limit of {max_bytes / 1e6:.1f} MB ({max_bytes} bytes)"
        )


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "" if math.isnan(v) else repr(float(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    return str(v)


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


# ----------------------------------------------------------------------------------------------- parsing


def _loc(sheet: str, row: int, col: str | None = None) -> str:
    s = f"sheet {sheet!r} row {row}" if sheet else f"row {row}"
    return f"{s}, column {col}" if col else s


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


# ----------------------------------------------------------------------------------------------- assembly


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


def _screen_column(
    v: FloatArray, digits: Callable[[NDArray[np.intp]], NDArray[np.int64]], c: int, scr: Screening
) -> list[tuple[int, str, str]]:
    """Glitch and value-outlier screening of one column of one group, ``v`` (m,) in recording order.

    ``digits(pos)`` gives the digits after the decimal point as written for positions ``pos`` of ``v``; a value
    with more digits than 99 % of its column (a typed extra digit?) is held to ``precision_factor`` times the
    glitch threshold. The column's precision is estimated from at most 2000 evenly spaced values.

    Returns (position in ``v``, message, kind) for flagged values, one entry per value: kind ``outlier`` when the
    value is far from the whole plane (the message then also reports a jump), else ``glitch``.
    """
    m = len(v)
    if m < max(scr.min_rows, scr.window):
        return []
    floor = scr.step_floor[0] if c < 6 else scr.step_floor[1] if c == 6 else scr.step_floor[2]
    unit = "deg" if c < 6 else "mm"
    # value detector (median / MAD of the values)
    med = float(np.median(v))
    scale = max(1.4826 * float(np.median(np.abs(v - med))), floor)
    z = np.abs(v - med) / scale
    far = z > scr.value_threshold
    if int(far.sum()) > max(1, int(scr.max_outlier_fraction * m)):
        far[:] = False  # a genuine cluster of poses, not isolated entry errors
    # glitch detector (centred running median, typical step)
    step = max(float(np.quantile(np.abs(np.diff(v)), scr.step_quantile)), floor)
    h = scr.window // 2
    wmed = np.median(sliding_window_view(v, scr.window), axis=1)
    local = np.concatenate([np.full(h, wmed[0]), wmed, np.full(h, wmed[-1])])
    ratio = np.abs(v - local) / step
    thr = np.full(m, scr.spike_threshold)
    thr[:h] *= 2.0
    thr[m - h :] *= 2.0
    dec = np.zeros(m, dtype=np.int64)
    typical = 0
    maybe = np.flatnonzero((ratio > scr.precision_factor * thr) & (ratio <= thr))
    if len(maybe):
        sample = np.unique(np.linspace(0, m - 1, min(m, 2000)).astype(np.intp))
        typical = int(np.quantile(digits(sample), 0.99, method="lower"))
        dec[maybe] = digits(maybe)
        thr[maybe[dec[maybe] > typical]] *= scr.precision_factor
    excess = dec > typical
    jump = ratio > thr
    out: list[tuple[int, str, str]] = []
    for k in np.flatnonzero(far | jump):
        parts = []
        if far[k]:
            parts.append(f"is {z[k]:.0f} robust SDs from the median {med:.6g} of its plane (scale {scale:.3g})")
        if jump[k]:
            why = ""
            if excess[k] and ratio[k] <= scr.spike_threshold:
                why = f"; it has {dec[k]} decimals where its column has {typical}: an extra digit?"
            parts.append(
                f"jumps away from its neighbours and back (running median {local[k]:.6g}, deviation "
                f"{abs(v[k] - local[k]):.3g} = {ratio[k]:.1f}× the typical step {step:.3g}{why})"
            )
        msg = f"{v[k]:.10g} {unit} {' and '.join(parts)}; likely a data-entry error"
        out.append((int(k), msg, "outlier" if far[k] else "glitch"))
    return out
