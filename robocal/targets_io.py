"""TARGETS.csv → :class:`robocal.compensate.Targets`, and atomic file writing. (An I/O module: pandas allowed.)

Format: a header row, then one target per row; delimiter ``,``, ``;`` or tab (sniffed from the header); column
names case-insensitive. Joint targets: ``q1..q6`` (deg, as the controller reports them). Cartesian targets:
``x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg`` (base frame; R = Rz(rz)·Ry(ry)·Rx(rx)). A file has one set or both;
with both, a row fills one set or both (a filled Cartesian set is the target, the joints then seed the IK), and
a set is either complete or empty in a row. Other columns (e.g. a point name) are passed through to the output.

Every problem raises :class:`TargetsError` (a ``ValueError``) with one line naming the file, row (1-based data
row, header not counted) and column.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import re
from pathlib import Path

import numpy as np

from .compensate import JOINT_COLUMNS, POSE_COLUMNS, Targets
from .fileio import InputFileError, atomic_write_text, read_input

MAX_BYTES = 50_000_000


class TargetsError(ValueError):
    """A TARGETS file that cannot be read; the message names file, row and column."""


def _sniff(header: str) -> str:
    best, best_n = ",", 0
    for d in (",", ";", "\t"):
        n = len(next(csv.reader([header], delimiter=d)))
        if n > best_n:
            best, best_n = d, n
    return best


def read_targets(path: str | Path, max_bytes: int = MAX_BYTES) -> Targets:
    """Read and validate a TARGETS.csv file."""
    p = Path(path)
    try:
        data = read_input(p, "CSV file", max_bytes=max_bytes)
    except InputFileError as exc:
        raise TargetsError(str(exc)) from None
    return parse_targets(data, str(p))


def parse_targets(data: bytes, name: str = "TARGETS.csv") -> Targets:
    """Parse TARGETS.csv bytes (uploads too); data only, nothing is evaluated."""
    import pandas as pd  # here, not at import: `robocal export` uses this module's writers only

    if b"\x00" in data[:65536]:
        raise TargetsError(f"{name}: binary data (NUL bytes), not a text CSV file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise TargetsError(f"{name}: not UTF-8 text (byte {e.start})") from None
    text = text.lstrip()
    if not text:
        raise TargetsError(f"{name}: file is empty")
    first = text.split("\n", 1)[0].rstrip("\r")
    delim = _sniff(first)
    try:
        frame = pd.read_csv(io.StringIO(text), sep=delim, header=None, dtype=str, keep_default_na=False,
                            na_filter=False, skip_blank_lines=False, engine="c")
    except pd.errors.ParserError as e:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(e))
        if m:
            exp, line, saw = (int(g) for g in m.groups())
            raise TargetsError(f"{name}: row {line - 1}: expected {exp} fields, found {saw}") from None
        raise TargetsError(f"{name}: cannot parse as CSV ({str(e).strip()})") from None
    header = [str(h).strip() for h in frame.iloc[0].tolist()]
    body = frame.iloc[1:].reset_index(drop=True)
    # trailing blank lines are not rows
    blank = (body.apply(lambda s: s.str.strip()) == "").all(axis=1).to_numpy()
    n = len(body)
    while n and blank[n - 1]:
        n -= 1
    body = body.iloc[:n]
    if n == 0:
        raise TargetsError(f"{name}: no data rows (header only)")
    if blank[:n].any():
        raise TargetsError(f"{name}: row {int(np.flatnonzero(blank[:n])[0]) + 1}: empty row")
    cols: dict[str, int] = {}
    for j, h in enumerate(header):
        key = h.lower()
        if not key:
            if (body[j].str.strip() != "").any():
                raise TargetsError(f"{name}: column {j + 1} has values but no header name")
            continue
        if key in cols:
            raise TargetsError(f"{name}: duplicate column {h!r} (columns {cols[key] + 1} and {j + 1})")
        cols[key] = j
    found = ", ".join(h for h in header if h)
    sets = {}
    for label, names in (("joint", JOINT_COLUMNS), ("Cartesian", POSE_COLUMNS)):
        present = [c for c in names if c in cols]
        if present and len(present) < len(names):
            missing = [c for c in names if c not in cols]
            raise TargetsError(f"{name}: missing columns {', '.join(missing)} of the {label} target set "
                               f"(found: {found})")
        if present:
            sets[label] = names
    if not sets:
        hint = ""
        with contextlib.suppress(ValueError):
            float(header[0].replace(",", "."))
            hint = "; the first line looks like data: a header row is required"
        raise TargetsError(f"{name}: missing columns: q1..q6 (joint targets) or x_mm, y_mm, z_mm, rx_deg, ry_deg, "
                           f"rz_deg (Cartesian targets) (found: {found}){hint}")
    rows = np.arange(1, n + 1, dtype=np.int64)
    out = {}
    for label, names in sets.items():
        raw = body[[cols[c] for c in names]].apply(lambda s: s.str.strip())
        raw.columns = list(names)
        vals = np.array(raw.apply(lambda s: pd.to_numeric(s, errors="coerce")).to_numpy(dtype=float), copy=True)
        empty = (raw == "").to_numpy()
        bad = ~np.isfinite(vals) & ~empty
        if bad.any():
            i, j = (int(v[0]) for v in np.nonzero(bad))
            cell = str(raw.iat[i, j])
            what = "not a finite number" if cell.lower().lstrip("+-") in ("inf", "infinity", "nan") else "not a number"
            extra = int(bad.sum()) - 1
            more = f" (and {extra} more bad cell{'s' if extra != 1 else ''})" if extra else ""
            raise TargetsError(f"{name}: row {i + 1}, column {names[j]}: {what}: {cell!r}{more}")
        partial = empty.any(axis=1) & ~empty.all(axis=1)
        if partial.any():
            i = int(np.flatnonzero(partial)[0])
            j = int(np.flatnonzero(empty[i])[0])
            raise TargetsError(f"{name}: row {i + 1}, column {names[j]}: empty cell (the {label} set of a row must "
                               "be complete or empty)")
        vals[empty] = np.nan
        out[label] = vals
    q = out.get("joint", np.full((n, 6), np.nan))
    pose = out.get("Cartesian", np.full((n, 6), np.nan))
    none = ~np.all(np.isfinite(q), axis=1) & ~np.all(np.isfinite(pose), axis=1)
    if none.any():
        i = int(np.flatnonzero(none)[0])
        col = JOINT_COLUMNS[0] if "joint" in sets else POSE_COLUMNS[0]
        raise TargetsError(f"{name}: row {i + 1}, column {col}: empty cell (a row needs q1..q6 or a Cartesian pose)")
    known = set(JOINT_COLUMNS) | set(POSE_COLUMNS)
    extra_cols = {h: tuple(body[cols[h.lower()]].str.strip().tolist()) for h in header
                  if h and h.lower() not in known and h.lower() != "row"}
    return Targets(rows=rows, q_deg=q, pose=pose, extra=extra_cols, source=name)


def check_writable(path: str | Path) -> None:
    """Fail early (before any work) when ``path`` cannot be written: missing directory, a directory, no permission."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OSError(f"{p}: is a directory; --out needs a file name")
    if not parent.is_dir():
        raise OSError(f"{p}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise OSError(f"{p}: permission denied (cannot write here)")


def write_atomic(path: str | Path, text: str) -> None:
    """Check that ``path`` can be written (clear messages), then write ``text`` atomically: readers never see a
    partial file, and on any error no file (and no temporary) is left behind."""
    check_writable(path)
    atomic_write_text(path, text)
