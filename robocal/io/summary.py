"""Import warnings of weight, as structured records an app or CLI shows before calibrating."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..data import Dataset

_FILE_LEVEL = ("unit", "format")
_CELL = ("invalid", "out_of_range")
_SUSPECT = ("glitch", "outlier", "duplicate")


@dataclass(frozen=True)
class DataWarning:
    """One warning about an imported file, a single line that does not name the file (the caller knows it).

    ``kind``: ``unit`` (values look like radians / metres), ``format`` (text decoded as Latin-1, decimal commas
    read as points, sheets ignored), ``excluded`` (rows excluded as invalid), ``suspect`` (values flagged as likely
    data-entry errors or duplicates). ``column`` names the column(s) where one applies; ``count`` is the number of
    rows or values concerned (0 for a file-level warning).
    """

    kind: str
    message: str
    column: str = ""
    count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "message": self.message, "column": self.column, "count": self.count}


def data_warnings(ds: Dataset) -> tuple[DataWarning, ...]:
    """The warnings of weight in ``ds.issues``, to show before calibrating (most serious first).

    Every file-level ``unit`` and ``format`` issue as it is, then one summary line for the rows excluded as
    invalid (with the first one) and one for the values flagged by screening (kept or excluded). Per-row detail
    stays in ``ds.issues``. Empty for a clean file.
    """
    issues = ds.issues
    out = [DataWarning(i.kind, i.message, i.column) for i in issues if i.row == 0 and i.kind == "unit"]
    out += [DataWarning(i.kind, i.message, i.column) for i in issues if i.row == 0 and i.kind == "format"]
    bad = [i for i in issues if i.row > 0 and i.kind in _CELL]
    if bad:
        n = len({(i.sheet, i.row) for i in bad})
        rows = "1 row" if n == 1 else f"{n} rows"
        out.append(DataWarning("excluded", f"{rows} excluded as invalid (first: {bad[0].message})", count=n))
    sus = [i for i in issues if i.row > 0 and i.kind in _SUSPECT]
    if sus:
        n = len(sus)
        kept = sum(1 for i in sus if not i.excluded)
        what = "1 value looks" if n == 1 else f"{n} values look"
        fate = "kept in the data" if kept == n else "excluded" if kept == 0 else f"{kept} kept in the data"
        first = sus[0].message.rsplit(" (", 1)[0]
        out.append(DataWarning("suspect", f"{what} like data-entry errors or duplicates, {fate} (first: {first})",
                               count=n))
    return tuple(out)
