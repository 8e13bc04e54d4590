"""Shared pieces of the I/O package: error type, physical ranges, limits, column names, internal tables."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..data import DataIssue, FloatArray

BoolArray = NDArray[np.bool_]
IntpArray = NDArray[np.intp]
Cells = list[str]  # (n,) text cells of one column

NUMERIC = ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D")  # display names, in Dataset order
_KEYS = ("q1", "q2", "q3", "q4", "q5", "q6", "l", "d")  # normalised header keys
_Q_KEYS = _KEYS[:6]  # what a candidate-pose file needs
_PLANE, _TIMESTAMP, _SEQ = "plane", "timestamp", "seq"
_TEXT_EXT = {".csv", ".tsv", ".txt"}
_XLSX_EXT = {".xlsx", ".xlsm"}
_NAN_WORDS = ["nan", "na", "n/a", "#n/a", "null", "none"]
_DECIMAL_COMMA = r"^([+-]?\d*),(\d+)$"
_RAD_LIMIT = 2.0 * math.pi * 1.05
_BLANK_LINE = re.compile(r"\n[ \t\r]*\n")

MAX_BYTES = 50_000_000
# A measurement file has q1..q6, L, D, plane, an order column and a few extra columns. A header wider than this is
# refused before any cell is parsed (a 1 MB line of 100k fields otherwise costs minutes and gigabytes).
MAX_COLUMNS = 500


class DataFormatError(ValueError):
    """A file that cannot be imported; the message names file and, where applicable, sheet, line and column."""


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


class _LazyColumns:
    """The data columns of rectangular, unquoted CSV text, split when asked for: the first column asked for on its
    own (a file refused for its first numeric column never splits the others), every column at the second."""

    def __init__(self, lines: list[str], delim: str, width: int) -> None:
        self.lines = lines  # (n,) the data lines, each with width - 1 delimiters
        self._delim, self._width = delim, width
        self._one: dict[int, Cells] = {}
        self._all: list[Cells] | None = None

    def __len__(self) -> int:
        return self._width

    def __getitem__(self, j: int) -> Cells:
        if self._all is None:
            if j in self._one:
                return self._one[j]
            if not self._one:
                d = self._delim
                self._one[j] = [ln.split(d, j + 1)[j] for ln in self.lines] if j else [
                    ln.partition(d)[0] for ln in self.lines]
                return self._one[j]
            cells = self._delim.join(self.lines).split(self._delim)
            self._all = [cells[k :: self._width] for k in range(self._width)]
            self._one = {}
        return self._all[j]

    def __iter__(self) -> Iterator[Cells]:
        return (self[j] for j in range(self._width))

    def nonempty_rows(self) -> BoolArray:
        """(n,) rows with a character other than the delimiter."""
        return np.fromiter(map(len, self.lines), dtype=np.int64, count=len(self.lines)) > self._width - 1


@dataclass
class _Table:
    """One sheet (or the CSV) as text cells: ``cols`` by position (each (n,), "" = empty), names in ``header``."""

    sheet: str  # "" for CSV
    header: list[str]
    cols: list[Cells] | _LazyColumns
    rows: NDArray[np.int64]  # (n,) 1-based data row numbers
    lines: NDArray[np.int64]  # (n,) the same rows as the user's editor / spreadsheet numbers them
    bare: bool = False  # known that no cell has leading or trailing whitespace (no stripping needed)

    @property
    def n(self) -> int:
        """Number of data rows."""
        return len(self.rows)


@dataclass
class _Ctx:
    filename: str
    decimal_comma: bool
    ranges: Ranges
    default_plane: str
    required: tuple[str, ...] = _KEYS  # normalised keys that must be present (candidates: q1..q6 only)
    issues: list[tuple[tuple[int, int, int], DataIssue]] = field(default_factory=list)
    table_index: int = 0

    @property
    def candidates(self) -> bool:
        """Reading candidate poses (q1..q6 and an optional plane; L and D not read)."""
        return self.required == _Q_KEYS

    def add(self, issue: DataIssue, col_index: int = -1) -> None:
        """Record an issue; file-level issues (row 0) sort first, then by table, row and column."""
        t = -1 if issue.row == 0 else self.table_index
        self.issues.append(((t, issue.row, col_index), issue))


@dataclass
class _Problems:
    """Bad cells of one column of one table; the messages are built only when the file is not refused."""

    col_index: int  # sort key within a row: -1 empty row, 0..7 numeric, 8 plane, 9 order
    pos: IntpArray  # ascending positions in the table
    issues: Callable[[IntpArray], list[DataIssue]]  # positions (a subset of ``pos``) → their issues


@dataclass
class _Parsed:
    values: FloatArray  # (n, 8) q1..q6, L, D; NaN where invalid
    text: list[Cells]  # 8 columns of stripped number text (for the digits-as-written check)
    usable: BoolArray  # (n, 8) cell valid (finite and in range)
    invalid: BoolArray  # (n,) row excluded
    plane: NDArray[np.str_]
    order: FloatArray  # (n,) timestamp/seq, NaN without an order column
    rows: NDArray[np.int64]
    lines: NDArray[np.int64]
    sheet: str
    extras: dict[str, Cells]  # name → str cells
    has_order: bool  # timestamp/seq column present
    problems: list[_Problems] = field(default_factory=list)
    complete: bool = True  # False: parsing stopped once every row was invalid (the file is refused)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _where(row: int, line: int) -> str:
    """The one form every I/O message uses for a row: the line the user sees, then the data row."""
    return f"line {line} (data row {row})"


def _loc(sheet: str, row: int, line: int, col: str | None = None) -> str:
    s = f"sheet {sheet!r} {_where(row, line)}" if sheet else _where(row, line)
    return f"{s}, column {col}" if col else s
