"""The samples log of a session: ``samples.csv``, append-only, one fsync per append, pose_id based resume.

Columns ``q1..q6,L,D,plane,timestamp,source,pose_id`` then extra columns (the header is widened atomically when a
new one appears). The file is a :class:`robocal.fileio.DurableCsv`: writers (under the session lock) repair a
missing/empty file or a torn header and cut a torn last line off (kept in ``samples.torn.txt``); readers take
no lock and leave an unterminated last line out. A cached scan (offset, row count, pose_id → index) keeps an
append O(new bytes).
"""

from __future__ import annotations

import math
import os
import re
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from robocal.data import DataIssue, Dataset
from robocal.fileio import DurableCsv, Repair, csv_line, parse_csv_line, parse_header

from .folder import Session, SessionWarning, ensure_writable, read_manifest, session_lock, update_manifest

BASE_COLUMNS: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D", "plane")
SAMPLE_COLUMNS: tuple[str, ...] = (*BASE_COLUMNS, "timestamp", "source", "pose_id")
NUMERIC_COLUMNS: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D")
_COLUMN_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")


def check_columns(names: Sequence[str]) -> tuple[str, ...]:
    """Extra sample column names, validated (letters, digits, '_'; not a reserved column), without repeats."""
    out: list[str] = []
    for name in names:
        if not isinstance(name, str) or _COLUMN_RE.fullmatch(name) is None:
            raise ValueError(
                f"invalid sample column name {name!r}: use letters, digits and '_', not starting with a digit"
            )
        if name in SAMPLE_COLUMNS:
            raise ValueError(f"sample column name {name!r} is reserved")
        if name not in out:
            out.append(name)
    return tuple(out)


def samples_log(session: Session) -> DurableCsv:
    """The session's samples.csv as a durable append-only CSV (torn fragments go to samples.torn.txt)."""
    return DurableCsv(session.samples_path, SAMPLE_COLUMNS, torn_path=session.torn_path)


# ------------------------------------------------------------------------------------------------ writer scan


@dataclass
class _ScanState:
    ino: int
    offset: int
    header: tuple[str, ...]
    n_rows: int
    pose_ids: dict[str, int]


_SCANS: dict[str, _ScanState] = {}


def forget_scan(session: Session) -> None:
    """Drop the cached scan of ``session`` (after the file was replaced)."""
    _SCANS.pop(str(session.samples_path), None)


def scan_locked(session: Session, *, warn: bool = True) -> tuple[_ScanState, Repair | None]:
    """Bring the cached scan of samples.csv up to date (caller holds the session lock).

    Repairs a missing/empty file or a torn header (header rewritten) and a torn last line (cut off); the repair
    is returned and, with ``warn``, issued as a :class:`SessionWarning`.
    """
    log = samples_log(session)
    key = str(session.samples_path)
    repaired = log.repair_header()
    st = os.stat(log.path)
    state = _SCANS.get(key)
    if repaired is not None or state is None or state.ino != st.st_ino or st.st_size < state.offset:
        state = None
    with open(log.path, "rb") as fh:
        if state is None:
            head = fh.readline()
            state = _ScanState(st.st_ino, len(head), parse_header(head), 0, {})
        fh.seek(state.offset)
        chunk = fh.read()
    end = chunk.rfind(b"\n") + 1
    complete, fragment = chunk[:end], chunk[end:]
    if complete:
        pose_col = state.header.index("pose_id") if "pose_id" in state.header else -1
        lines = complete.decode("utf-8", errors="replace").split("\n")[:-1]
        if pose_col < 0:
            state.n_rows += len(lines)
        else:
            for line in lines:
                row = parse_csv_line(line)
                if row is not None and pose_col < len(row) and row[pose_col] != "":
                    state.pose_ids.setdefault(row[pose_col], state.n_rows)
                state.n_rows += 1
        state.offset += end
    if fragment:
        repaired = log.cut_tail(state.offset, fragment, state.n_rows + 1)
    if repaired is not None and warn:
        warnings.warn(f"session {session.id!r}: {repaired.message}", SessionWarning, stacklevel=3)
    _SCANS[key] = state
    return state, repaired


def as_issue(repair: Repair) -> DataIssue:
    """A repair as a DataIssue (row 0 for the header)."""
    return DataIssue(row=repair.row, column="", message=repair.message, excluded=True, kind="invalid")


def repair_samples(session: Session) -> DataIssue | None:
    """Repair samples.csv now (torn header or last line, see :func:`scan_locked`); None if nothing to do."""
    with session_lock(session):
        rep = scan_locked(session)[1]
    return None if rep is None else as_issue(rep)


# -------------------------------------------------------------------------------------------------- appending


def _fmt_float(x: Any, what: str) -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a finite number, got {x!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} must be a finite number, got {x!r}")
    return repr(v)


def _fmt_text(x: Any, what: str) -> str:
    s = "" if x is None else str(x)
    if "\n" in s or "\r" in s:
        raise ValueError(f"{what} must not contain line breaks")
    return s


def _fmt_extra(x: Any, what: str) -> str:
    if x is None:
        return ""
    if isinstance(x, (bool, np.bool_)):
        return "1" if x else "0"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return repr(float(x)) if math.isfinite(float(x)) else ""
    return _fmt_text(x, what)


def _widen_header_locked(session: Session, state: _ScanState, new_cols: Sequence[str]) -> None:
    """Rewrite samples.csv atomically with extra columns appended to the header (old rows padded)."""
    log = samples_log(session)
    data = log.path.read_bytes()[: state.offset]
    header_end = data.index(b"\n") + 1
    pad = "," * len(new_cols)
    body = data[header_end:].decode("utf-8")
    lines = [ln + pad for ln in body.split("\n")[:-1]]
    log.write_header((*state.header, *new_cols), "".join(ln + "\n" for ln in lines).encode("utf-8"))
    forget_scan(session)


def row_fields(
    q: Any, L: Any, D: Any, plane: Any, timestamp: Any, source: Any, pose_id: Any, extra: Mapping[str, Any]
) -> dict[str, str]:
    """Validate and format one sample as ``{column: text}`` (floats as ``repr``: they read back exactly)."""
    qv = np.asarray(q, dtype=float).reshape(-1) if not isinstance(q, str) else np.array([])
    if qv.shape != (6,):
        raise ValueError(f"q: expected 6 joint angles, got {qv.size}")
    fields = {f"q{i + 1}": _fmt_float(v, f"q{i + 1}") for i, v in enumerate(qv.tolist())}
    fields["L"] = _fmt_float(L, "L")
    fields["D"] = _fmt_float(D, "D")
    plane_s = _fmt_text(plane, "plane")
    if plane_s == "":
        raise ValueError("plane: label must not be empty")
    fields["plane"] = plane_s
    fields["timestamp"] = _fmt_float(time.time() if timestamp is None else timestamp, "timestamp")
    fields["source"] = _fmt_text(source, "source")
    fields["pose_id"] = "" if pose_id is None else _fmt_text(pose_id, "pose_id")
    for k, v in extra.items():
        fields[k] = _fmt_extra(v, k)
    return fields


def append_locked(session: Session, rows: Sequence[dict[str, str]]) -> list[int]:
    """Write ``rows`` (skipping pose_ids already present) with one write + fsync; caller holds the lock."""
    manifest = read_manifest(session)
    ensure_writable(manifest, session)
    state, _ = scan_locked(session)
    extra_cols = [k for r in rows for k in r if k not in SAMPLE_COLUMNS]
    new_cols = [k for k in dict.fromkeys(extra_cols) if k not in state.header]
    if new_cols:
        _widen_header_locked(session, state, new_cols)
        state, _ = scan_locked(session)
    indices: list[int] = []
    chunks: list[bytes] = []
    fresh: dict[str, int] = {}
    n = state.n_rows
    for r in rows:
        pid = r.get("pose_id", "")
        if pid and (pid in state.pose_ids or pid in fresh):
            indices.append(state.pose_ids.get(pid, fresh.get(pid, -1)))
            continue
        chunks.append(csv_line([r.get(c, "") for c in state.header]).encode("utf-8"))
        if pid:
            fresh[pid] = n
        indices.append(n)
        n += 1
    if chunks:
        data = b"".join(chunks)
        samples_log(session).append(data)
        state.n_rows = n
        state.offset += len(data)
        state.pose_ids.update(fresh)
        if manifest["status"] != "capturing":
            update_manifest(session, status="capturing")
    return indices


def append_sample(
    session: Session,
    q: Any,
    L: Any,
    D: Any,
    plane: str,
    timestamp: float | None = None,
    source: str = "",
    *,
    pose_id: str | None = None,
    **extra: Any,
) -> int:
    """Append one sample row, flushed and fsynced before returning; returns its 0-based sample index
    (Dataset row = index + 1).

    q: 6 joint angles (deg); L, D in mm; plane label; timestamp in s since the epoch (default now); source e.g.
    ``"live"``/``"sim"``. If ``pose_id`` is already recorded nothing is written and its index is returned, so a
    resumed capture never duplicates a pose. ``extra`` keys become columns (the header is widened if needed).
    Appending moves the status to "capturing"; archived sessions raise ValueError.
    """
    check_columns(list(extra))
    row = row_fields(q, L, D, plane, timestamp, source, pose_id, extra)
    with session_lock(session):
        return append_locked(session, [row])[0]


def batch_rows(q: Any, L: Any, D: Any, plane: Any, **kw: Any) -> list[dict[str, str]]:
    """N samples validated and formatted, nothing written; keywords ``timestamp``, ``source``, ``pose_id`` and
    extra columns as in :func:`append_samples`."""
    timestamp, source, pose_id = kw.pop("timestamp", None), kw.pop("source", ""), kw.pop("pose_id", None)
    extra = kw
    qa = np.asarray(q, dtype=float)
    if qa.ndim != 2 or qa.shape[1] != 6:
        raise ValueError(f"q: expected shape (N, 6), got {qa.shape}")
    n = qa.shape[0]

    def per_row(v: Any, what: str) -> list[Any]:
        if v is None or isinstance(v, str) or np.ndim(v) == 0:
            return [v] * n
        seq = list(v)
        if len(seq) != n:
            raise ValueError(f"{what}: expected {n} values, got {len(seq)}")
        return seq

    check_columns(list(extra))
    Ls, Ds, planes = per_row(L, "L"), per_row(D, "D"), per_row(plane, "plane")
    now = time.time()
    stamps = [now if t is None else t for t in per_row(timestamp, "timestamp")]
    sources, pids = per_row(source, "source"), per_row(pose_id, "pose_id")
    extras = {k: per_row(v, k) for k, v in extra.items()}
    return [
        row_fields(qa[i], Ls[i], Ds[i], planes[i], stamps[i], sources[i], pids[i], {k: v[i] for k, v in extras.items()})
        for i in range(n)
    ]


def append_samples(
    session: Session,
    q: Any,
    L: Any,
    D: Any,
    plane: Any,
    timestamp: Any = None,
    source: str | Sequence[str] = "",
    *,
    pose_id: Sequence[str | None] | None = None,
    **extra: Any,
) -> np.ndarray:
    """Append N samples at once (one lock, one write, one fsync — for imports); returns their (N,) indices.

    q (N,6) deg, L (N,), D (N,) mm, plane (N,) labels, timestamp (N,) s or None (now), source str or (N,),
    pose_id (N,) or None; each ``extra`` value is a scalar or an (N,) sequence. Rows whose pose_id is already
    recorded (or repeated within the batch) are skipped and get the existing index. All rows are validated
    before anything is written.
    """
    rows = batch_rows(q, L, D, plane, timestamp=timestamp, source=source, pose_id=pose_id, **extra)
    if not rows:
        return np.zeros(0, dtype=np.int64)
    with session_lock(session):
        return np.asarray(append_locked(session, rows), dtype=np.int64)


# ---------------------------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class SamplesTable:
    """samples.csv as read: ``columns`` maps each header name to an (N,) object array of the raw strings of the
    complete, well-formed data lines; ``row`` (N,) their 1-based data row numbers; ``issues`` what was wrong
    (incomplete/torn last line, bad field count, unparsable line)."""

    columns: dict[str, np.ndarray]
    row: np.ndarray
    issues: tuple[DataIssue, ...]
    header: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.row.shape[0])

    @property
    def frame(self) -> pd.DataFrame:
        """The same as a pandas DataFrame (str columns)."""
        return pd.DataFrame({c: self.columns[c] for c in self.header})


def _to_float(raw: np.ndarray) -> np.ndarray:
    """(N,) raw strings → float, NaN where not a number (fast path: numpy parses every value)."""
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        return pd.to_numeric(pd.Series(raw, dtype=object), errors="coerce").to_numpy(dtype=float)


def read_samples_table(session: Session) -> SamplesTable:
    """Lock-free snapshot of samples.csv. An unterminated last line (a write in progress, or torn by a crash) is
    reported as an issue and ignored; rows with a wrong field count are reported and dropped."""
    header, lines, fragment = samples_log(session).snapshot()
    issues: list[DataIssue] = []
    if header is None:
        if fragment:
            issues.append(DataIssue(0, "", "samples.csv: incomplete header line", excluded=True))
        empty = {c: np.zeros(0, dtype=object) for c in SAMPLE_COLUMNS}
        return SamplesTable(empty, np.zeros(0, dtype=np.int64), tuple(issues), SAMPLE_COLUMNS)
    rows: list[list[str]] = []
    row_no: list[int] = []
    width = len(header)
    for i, line in enumerate(lines, start=1):
        # a line without quotes is plain comma-separated; only quoted lines need the csv module
        rec = line.split(",") if '"' not in line else parse_csv_line(line)
        if rec is None:
            issues.append(DataIssue(i, "", "not a valid CSV line: row ignored", excluded=True))
            continue
        if len(rec) != width:
            issues.append(DataIssue(i, "", f"expected {width} fields, found {len(rec)}: row ignored", excluded=True))
            continue
        rows.append(rec)
        row_no.append(i)
    if fragment:
        issues.append(
            DataIssue(
                len(lines) + 1,
                "",
                f"incomplete last line ({fragment} bytes; a write in progress or torn by a crash): ignored",
                excluded=True,
            )
        )
    if rows:
        cols = {c: np.array(v, dtype=object) for c, v in zip(header, zip(*rows, strict=True), strict=True)}
    else:
        cols = {c: np.zeros(0, dtype=object) for c in header}
    return SamplesTable(cols, np.asarray(row_no, dtype=np.int64), tuple(issues), header)


def samples_dataset(session: Session) -> Dataset:
    """samples.csv as a :class:`robocal.data.Dataset` (rows = 1-based data rows of the file, order = timestamp).

    Rows with a missing/non-numeric q, L, D or an empty plane are excluded and reported in ``issues``.
    ``extra`` holds ``timestamp`` (float s), ``source``, ``pose_id`` and any extra columns (float if every value
    parses as a number or is empty, else str).
    """
    table = read_samples_table(session)
    cols = table.columns
    issues = list(table.issues)
    missing = [c for c in BASE_COLUMNS if c not in table.header]
    if missing:
        raise ValueError(f"session {session.id!r}: samples.csv lacks column(s) {', '.join(missing)}")
    n = len(table)
    ok = np.ones(n, dtype=bool)
    num: dict[str, np.ndarray] = {}
    for c in NUMERIC_COLUMNS:
        v = _to_float(cols[c])
        bad = ~np.isfinite(v)
        for j in np.flatnonzero(bad & ok):
            issues.append(DataIssue(int(table.row[j]), c, f"not a finite number: {cols[c][j]!r}", excluded=True))
        ok &= ~bad
        num[c] = v
    plane = cols["plane"].astype(str)
    for j in np.flatnonzero((plane == "") & ok):
        issues.append(DataIssue(int(table.row[j]), "plane", "empty plane label", excluded=True))
    ok &= plane != ""
    ts = _to_float(cols["timestamp"]) if "timestamp" in cols else np.full(n, np.nan)
    order = np.where(np.isfinite(ts), ts, table.row.astype(float))
    extra: dict[str, np.ndarray] = {"timestamp": ts}
    for c in table.header:
        if c in BASE_COLUMNS or c == "timestamp":
            continue
        col = cols[c].astype(str)
        if c not in ("source", "pose_id") and n:
            as_num = _to_float(np.where(col == "", "nan", col).astype(object))
            parsed = np.isfinite(as_num) | (col == "")
            extra[c] = as_num if parsed.all() else col
        else:
            extra[c] = col
    issues.sort(key=lambda i: i.row)
    q = np.stack([num[f"q{i}"] for i in range(1, 7)], axis=1) if n else np.zeros((0, 6))
    return Dataset(
        q_deg=q[ok],
        L_mm=num["L"][ok],
        D_mm=num["D"][ok],
        plane=plane[ok],
        order=order[ok],
        row=table.row[ok],
        sheet=np.full(int(ok.sum()), "", dtype=str),
        extra={k: v[ok] for k, v in extra.items()},
        issues=tuple(issues),
        source=str(session.samples_path),
    )


def existing_keys(session: Session, column: str = "pose_id") -> set[str]:
    """Non-empty values of ``column`` over the complete rows of samples.csv (lock-free snapshot)."""
    table = read_samples_table(session)
    if column not in table.header:
        return set()
    return {str(v) for v in table.columns[column].tolist() if v != ""}


def done_pose_ids(session: Session) -> set[str]:
    """The pose_ids already captured, so a resumed capture can skip them."""
    return existing_keys(session, "pose_id")


def sample_count(session: Session) -> int:
    """Number of complete data lines in samples.csv (fast: counts newlines)."""
    try:
        data = session.samples_path.read_bytes()
    except FileNotFoundError:
        return 0
    return max(data.count(b"\n") - 1, 0)
