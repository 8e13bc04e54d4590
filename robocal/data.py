"""The in-memory measurement set shared by import, simulation, selection and calibration."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
_LINE_FROM_ROW: NDArray[np.int64] = np.zeros(0, dtype=np.int64)  # sentinel default of Dataset.line: row + 1


@dataclass(frozen=True)
class DataIssue:
    """One problem found in an input file.

    ``row`` is the 1-based data row of the file (of its sheet for XLSX; header not counted), 0 for a file-level
    issue. ``line`` is that row as the user's editor or spreadsheet shows it (header and any leading blank lines
    counted; the Excel row number for XLSX); by default ``row + 1`` (one header line), 0 for file-level issues.
    """

    row: int
    column: str
    message: str
    excluded: bool
    sheet: str | None = None
    kind: str = "invalid"  # invalid | duplicate | outlier | glitch | out_of_range | unit | format
    line: int = -1  # -1: derived from row (see above)

    def __post_init__(self) -> None:
        if self.line < 0:
            object.__setattr__(self, "line", self.row + 1 if self.row > 0 else 0)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "row": self.row,
            "line": self.line,
            "column": self.column,
            "message": self.message,
            "excluded": self.excluded,
        }
        if self.sheet is not None:
            d["sheet"] = self.sheet
        d["kind"] = self.kind
        return d


@dataclass(frozen=True)
class Dataset:
    """Valid samples, batch axis first.

    q_deg (N,6) joint readings in degrees; L_mm (N,) cable length; D_mm (N,) dial reading; plane (N,) labels;
    order (N,) sample order within its recording (timestamp s, seq, or row order); row (N,) 1-based data row in
    the source file; sheet (N,) sheet name or "" for CSV. ``extra`` keeps additional columns (name → (N,) array).
    ``issues`` lists what import found, including rows not present here. ``line`` (N,) is the row as the user's
    editor or spreadsheet shows it (header counted; the Excel row for XLSX); it defaults to ``row + 1`` (a file
    with one header line), which is what positional construction without it gives.
    """

    q_deg: FloatArray
    L_mm: FloatArray
    D_mm: FloatArray
    plane: NDArray[np.str_]
    order: FloatArray
    row: NDArray[np.int64]
    sheet: NDArray[np.str_]
    extra: dict[str, NDArray[Any]] = field(default_factory=dict)
    issues: tuple[DataIssue, ...] = ()
    source: str = ""
    line: NDArray[np.int64] = field(default_factory=lambda: _LINE_FROM_ROW)

    def __post_init__(self) -> None:
        n = self.q_deg.shape[0]
        if self.q_deg.shape != (n, 6):
            raise ValueError(f"q_deg: expected shape (N, 6), got {self.q_deg.shape}")
        if self.line is _LINE_FROM_ROW:
            object.__setattr__(self, "line", np.asarray(self.row, dtype=np.int64) + 1)
        for name in ("L_mm", "D_mm", "plane", "order", "row", "sheet", "line"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name}: expected shape ({n},), got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return int(self.q_deg.shape[0])

    @property
    def planes(self) -> tuple[str, ...]:
        """Plane labels in first-appearance order."""
        u, first = np.unique(np.asarray(self.plane).astype(str), return_index=True)
        return tuple(str(v) for v in u[np.argsort(first)])

    def subset(self, idx: Any) -> Dataset:
        """Rows ``idx`` (index array or boolean mask); issues are kept."""
        idx = np.asarray(idx)
        return Dataset(
            q_deg=self.q_deg[idx],
            L_mm=self.L_mm[idx],
            D_mm=self.D_mm[idx],
            plane=self.plane[idx],
            order=self.order[idx],
            row=self.row[idx],
            sheet=self.sheet[idx],
            extra={k: v[idx] for k, v in self.extra.items()},
            issues=self.issues,
            source=self.source,
            line=self.line[idx],
        )

    def plane_subset(self, labels: Any) -> Dataset:
        """Only the samples on the given planes."""
        return self.subset(np.isin(self.plane, list(labels)))

    @staticmethod
    def from_arrays(
        q_deg: Any,
        L_mm: Any,
        D_mm: Any,
        plane: Any,
        order: Any = None,
        source: str = "",
    ) -> Dataset:
        """Build from plain arrays (rows numbered 1..N, lines 2..N+1, order = row order if not given)."""
        q = np.asarray(q_deg, dtype=float)
        n = q.shape[0]
        return Dataset(
            q_deg=q,
            L_mm=np.asarray(L_mm, dtype=float).reshape(n),
            D_mm=np.asarray(D_mm, dtype=float).reshape(n),
            plane=np.asarray(plane).astype(str).reshape(n),
            order=np.arange(n, dtype=float) if order is None else np.asarray(order, dtype=float).reshape(n),
            row=np.arange(1, n + 1, dtype=np.int64),
            sheet=np.full(n, "", dtype=str),
            source=source,
        )


def concat(parts: list[Dataset]) -> Dataset:
    """Concatenate datasets (issues concatenated)."""
    keys = set.intersection(*(set(p.extra) for p in parts)) if parts else set()
    return Dataset(
        q_deg=np.concatenate([p.q_deg for p in parts]),
        L_mm=np.concatenate([p.L_mm for p in parts]),
        D_mm=np.concatenate([p.D_mm for p in parts]),
        plane=np.concatenate([p.plane for p in parts]),
        order=np.concatenate([p.order for p in parts]),
        row=np.concatenate([p.row for p in parts]),
        sheet=np.concatenate([p.sheet for p in parts]),
        extra={k: np.concatenate([p.extra[k] for p in parts]) for k in sorted(keys)},
        issues=tuple(i for p in parts for i in p.issues),
        source=parts[0].source if parts else "",
        line=np.concatenate([p.line for p in parts]) if parts else np.zeros(0, dtype=np.int64),
    )
