"""The session archive: one folder per calibration session under a data root.

Data root: ``$ROBOCAL_DATA`` if set, else ``$XDG_DATA_HOME/robocal``, else ``~/.local/share/robocal``; sessions
live in ``<root>/sessions/<id>/``. Layout of a session folder::

    manifest.json      id, created, updated, operator, robot, planes, anchors, devices, status, versions, notes
    samples.csv        append-only; q1..q6,L,D,plane,timestamp,source,pose_id[,extra...]; one fsync per sample
    samples.torn.txt   fragments of torn last lines cut off on resume (only after a crash mid-write)
    selection.json     the MCS selection (free-form dict)
    results/<run>.json one per solver run, same schema as the CLI's RESULT.json
    exports/           zip exports
    recording.rrd      the Rerun recording (sessions.recorder)
    .lock              fcntl lock file taken by every writer

JSON files are written atomically (temp file + fsync + rename + directory fsync). Readers never take the lock:
a reader sees either the old or the new JSON, and ignores an unterminated last line of samples.csv.
Writers hold an exclusive ``flock`` on ``.lock`` (re-entrant within a thread), so two writers (a reload, a
second browser tab, a second process) never interleave.
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import fcntl
import io
import json
import math
import os
import re
import sys
import threading
import time
import uuid
import warnings
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robocal.data import DataIssue, Dataset
from robocal.kinematics import RobotModel, get_robot

FORMAT_VERSION = 1
STATUSES: tuple[str, ...] = ("new", "capturing", "captured", "calibrated", "archived")
BASE_COLUMNS: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D", "plane")
SAMPLE_COLUMNS: tuple[str, ...] = (*BASE_COLUMNS, "timestamp", "source", "pose_id")
NUMERIC_COLUMNS: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D")

_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_COLUMN_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
LOCK_TIMEOUT_S = 30.0


class SessionWarning(UserWarning):
    """Something in a session folder was repaired or ignored (e.g. a torn last line)."""


def validate_id(value: Any, what: str = "session id") -> str:
    """Return ``value`` if it is a safe folder/file name, else raise ValueError.

    Rule: 1–64 characters from ``A-Z a-z 0-9 _ . -``, first one a letter or digit, no ``..``.
    """
    if not isinstance(value, str) or _ID_RE.fullmatch(value) is None or ".." in value:
        raise ValueError(
            f"invalid {what} {value!r}: use 1-64 characters from A-Z a-z 0-9 _ . -, "
            "starting with a letter or digit, without '..'"
        )
    return value


def new_session_id(now: _dt.datetime | None = None) -> str:
    """A fresh id ``YYYYMMDD-HHMMSS-xxxxxx`` (UTC time + 6 random hex digits)."""
    now = now or _dt.datetime.now(_dt.UTC)
    return f"{now:%Y%m%d-%H%M%S}-{uuid.uuid4().hex[:6]}"


def default_data_root() -> Path:
    """``$XDG_DATA_HOME/robocal`` if XDG_DATA_HOME is an absolute path, else ``~/.local/share/robocal``."""
    xdg = os.environ.get("XDG_DATA_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".local" / "share"
    return base / "robocal"


def _source_dirs() -> tuple[Path, ...]:
    repo = Path(__file__).resolve().parents[1]
    return tuple(repo / name for name in ("robocal", "sessions", "drivers", "app"))


def data_root(root: str | Path | None = None) -> Path:
    """The data root: ``root`` if given, else ``$ROBOCAL_DATA``, else :func:`default_data_root`.

    Raises ValueError when the root would lie inside a source package.
    """
    if root is None:
        env = os.environ.get("ROBOCAL_DATA", "")
        root = env if env else default_data_root()
    p = Path(root).expanduser().resolve()
    for src in _source_dirs():
        if p == src or src in p.parents:
            raise ValueError(f"data root {p} lies inside the source package {src}; choose a folder outside it")
    return p


def sessions_dir(root: str | Path | None = None) -> Path:
    """``<data root>/sessions``."""
    return data_root(root) / "sessions"


@dataclass(frozen=True)
class Session:
    """A session folder. Cheap handle: holds only the id and the path; all state lives on disk."""

    id: str
    path: Path

    @property
    def manifest_path(self) -> Path:
        return self.path / "manifest.json"

    @property
    def samples_path(self) -> Path:
        return self.path / "samples.csv"

    @property
    def torn_path(self) -> Path:
        return self.path / "samples.torn.txt"

    @property
    def selection_path(self) -> Path:
        return self.path / "selection.json"

    @property
    def results_dir(self) -> Path:
        return self.path / "results"

    @property
    def exports_dir(self) -> Path:
        return self.path / "exports"

    @property
    def recording_path(self) -> Path:
        return self.path / "recording.rrd"

    @property
    def lock_path(self) -> Path:
        return self.path / ".lock"

    def manifest(self) -> dict[str, Any]:
        """The parsed manifest (see :func:`read_manifest`)."""
        return read_manifest(self)


# ----------------------------------------------------------------------------------------------- JSON, atomic


def jsonable(obj: Any) -> Any:
    """Plain-JSON copy of ``obj``: numpy scalars/arrays → numbers/lists, tuples → lists, Path → str, objects
    with ``to_dict()`` → dicts, non-finite floats → None, dict keys → str."""
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    to_dict = getattr(obj, "to_dict", None)
    if callable(to_dict):
        return jsonable(to_dict())
    raise TypeError(f"cannot store a {type(obj).__name__} in JSON")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temp file in the same folder, fsync, rename, fsync the folder."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Atomically write ``jsonable(obj)`` as indented UTF-8 JSON (strict: no NaN)."""
    text = json.dumps(jsonable(obj), indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; ValueError names the file and the position of a syntax error.

    FileNotFoundError is passed through.
    """
    p = Path(path)
    raw = p.read_bytes()
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p.name}: not valid UTF-8 ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p.name}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None


# ------------------------------------------------------------------------------------------------------ lock


class _LockState:
    def __init__(self) -> None:
        self.rlock = threading.RLock()
        self.fd: int | None = None
        self.depth = 0


_LOCKS: dict[str, _LockState] = {}
_LOCKS_GUARD = threading.Lock()


@contextlib.contextmanager
def session_lock(session: Session, timeout: float = LOCK_TIMEOUT_S) -> Iterator[None]:
    """Exclusive writer lock on the session (fcntl.flock on ``.lock``), re-entrant within one thread.

    Threads of one process serialise on an RLock; processes on the flock. TimeoutError after ``timeout`` s.
    """
    key = str(session.lock_path)
    with _LOCKS_GUARD:
        state = _LOCKS.setdefault(key, _LockState())
    if not state.rlock.acquire(timeout=timeout):
        raise TimeoutError(f"session {session.id!r} is locked by another writer (waited {timeout:g} s)")
    try:
        if state.depth == 0:
            fd = os.open(session.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            deadline = time.monotonic() + timeout
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        os.close(fd)
                        raise TimeoutError(
                            f"session {session.id!r} is locked by another writer (waited {timeout:g} s)"
                        ) from None
                    time.sleep(0.005)
            state.fd = fd
        state.depth += 1
        try:
            yield
        finally:
            state.depth -= 1
            if state.depth == 0 and state.fd is not None:
                fcntl.flock(state.fd, fcntl.LOCK_UN)
                os.close(state.fd)
                state.fd = None
    finally:
        state.rlock.release()


# -------------------------------------------------------------------------------------------------- manifest


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, Any]:
    """Versions recorded in a new manifest."""
    return {
        "format": FORMAT_VERSION,
        "robocal": _version("robocal"),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "pandas": pd.__version__,
        "rerun-sdk": _version("rerun-sdk"),
    }


def _check_manifest(obj: Any, session: Session) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise ValueError("manifest.json: expected a JSON object")
    for key in ("id", "status", "created"):
        if key not in obj:
            raise ValueError(f"manifest.json: missing key {key!r}")
    if obj["id"] != session.id:
        raise ValueError(f"manifest.json: id {obj['id']!r} does not match the folder name {session.id!r}")
    if obj["status"] not in STATUSES:
        raise ValueError(f"manifest.json: unknown status {obj['status']!r}; expected one of {', '.join(STATUSES)}")
    return obj


def read_manifest(session: Session) -> dict[str, Any]:
    """The parsed, checked manifest. ValueError for corrupt content, FileNotFoundError when missing."""
    try:
        obj = read_json(session.manifest_path)
    except FileNotFoundError:
        raise FileNotFoundError(f"session {session.id!r}: manifest.json missing") from None
    return _check_manifest(obj, session)


def update_manifest(
    session: Session, fn: Callable[[dict[str, Any]], None] | None = None, **fields: Any
) -> dict[str, Any]:
    """Read-modify-write the manifest under the session lock: set ``fields``, then call ``fn(manifest)``.

    ``updated`` is refreshed; the result is checked and written atomically; returns the new manifest.
    """
    if "id" in fields:
        raise ValueError("manifest: the session id cannot be changed")
    with session_lock(session):
        manifest = read_manifest(session)
        manifest.update(fields)
        if fn is not None:
            fn(manifest)
        manifest["updated"] = _now_iso()
        _check_manifest(manifest, session)
        atomic_write_json(session.manifest_path, manifest)
        return manifest


def set_status(session: Session, status: str) -> dict[str, Any]:
    """Set the manifest status (one of STATUSES)."""
    if status not in STATUSES:
        raise ValueError(f"unknown status {status!r}; expected one of {', '.join(STATUSES)}")
    return update_manifest(session, status=status)


def _ensure_writable(manifest: Mapping[str, Any], session: Session) -> None:
    if manifest.get("status") == "archived":
        raise ValueError(f"session {session.id!r} is archived; it is read-only")


# ------------------------------------------------------------------------------------------- create / open


def _robot_dict(robot: RobotModel | Mapping[str, Any] | str | None) -> dict[str, Any] | None:
    if robot is None:
        return None
    if isinstance(robot, RobotModel):
        return robot.to_dict()
    if isinstance(robot, str):
        return get_robot(robot).to_dict()
    d = dict(robot)
    RobotModel.from_dict(d, where="robot")  # validate
    out: dict[str, Any] = jsonable(d)
    return out


def _check_columns(names: Sequence[str]) -> tuple[str, ...]:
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


def _csv_line(values: Sequence[Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def create_session(
    root: str | Path | None = None,
    *,
    session_id: str | None = None,
    path: str | Path | None = None,
    operator: str = "",
    robot: RobotModel | Mapping[str, Any] | str | None = None,
    planes: Sequence[Mapping[str, Any]] = (),
    anchors: Sequence[Mapping[str, Any]] = (),
    devices: Any = None,
    notes: str = "",
    extra_columns: Sequence[str] = (),
) -> Session:
    """Create a new session folder atomically (built in a hidden temp folder, then renamed).

    ``path`` creates it at an exact folder (its name is the id) instead of ``<root>/sessions/<id>``.
    ``robot``: a RobotModel, robot-JSON dict or preset name (stored as robot JSON). ``planes`` /
    ``anchors``: lists of dicts as in RESULT.json. ``extra_columns`` are added to the samples.csv header.
    Raises FileExistsError if the session exists.
    """
    if path is not None:
        target = Path(path).expanduser().resolve()
        sid = validate_id(target.name)
        if session_id is not None and session_id != sid:
            raise ValueError(f"session id {session_id!r} does not match the folder name {sid!r}")
    else:
        sid = validate_id(session_id) if session_id is not None else new_session_id()
        target = sessions_dir(root) / sid
    cols = _check_columns(extra_columns)
    if target.exists():
        raise FileExistsError(f"session {sid!r} already exists at {target}")
    now = _now_iso()
    manifest = {
        "id": sid,
        "created": now,
        "updated": now,
        "operator": str(operator),
        "robot": _robot_dict(robot),
        "planes": jsonable(list(planes)),
        "anchors": jsonable(list(anchors)),
        "devices": jsonable(devices) if devices is not None else [],
        "status": "new",
        "versions": versions(),
        "notes": str(notes),
    }
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{sid}.{uuid.uuid4().hex[:8]}.creating"
    tmp.mkdir()
    try:
        (tmp / "results").mkdir()
        (tmp / "exports").mkdir()
        atomic_write_json(tmp / "manifest.json", manifest)
        atomic_write_bytes(tmp / "samples.csv", _csv_line([*SAMPLE_COLUMNS, *cols]).encode("utf-8"))
        if target.exists():
            raise FileExistsError(f"session {sid!r} already exists at {target}")
        os.rename(tmp, target)
        _SCANS.pop(str(target / "samples.csv"), None)
    except BaseException:
        _rmtree(tmp)
        raise
    _fsync_dir(target.parent)
    return Session(sid, target)


def _rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def session_path(session_id: str, root: str | Path | None = None) -> Path:
    """``<root>/sessions/<id>`` after validating the id."""
    return sessions_dir(root) / validate_id(session_id)


def open_session(session_id: str, root: str | Path | None = None, *, check: bool = True) -> Session:
    """Open an existing session by id. FileNotFoundError if absent; ValueError if ``check`` and the manifest is
    corrupt (``check=False`` opens it anyway, e.g. to recover samples)."""
    path = session_path(session_id, root)
    if not path.is_dir():
        raise FileNotFoundError(f"no session {session_id!r} in {path.parent}")
    session = Session(session_id, path)
    if check:
        read_manifest(session)
    return session


def session_at(path: str | Path, *, create: bool = False, **create_kwargs: Any) -> Session:
    """The session in folder ``path`` (folder name = id); with ``create=True`` it is created if absent."""
    p = Path(path).expanduser().resolve()
    sid = validate_id(p.name)
    if p.is_dir():
        session = Session(sid, p)
        read_manifest(session)
        return session
    if not create:
        raise FileNotFoundError(f"no session folder at {p}")
    return create_session(path=p, **create_kwargs)


# --------------------------------------------------------------------------------------------------- samples


@dataclass
class _ScanState:
    ino: int
    offset: int
    header: tuple[str, ...]
    n_rows: int
    pose_ids: dict[str, int]


_SCANS: dict[str, _ScanState] = {}


def _parse_line(line: str) -> list[str] | None:
    """One CSV line on its own (a stray quote never swallows the next lines); None if unparsable."""
    try:
        return next(csv.reader([line], strict=True), [])
    except csv.Error:
        return None


def _parse_header(line: bytes) -> tuple[str, ...]:
    row = next(csv.reader([line.decode("utf-8").rstrip("\r\n")]), [])
    return tuple(c.strip() for c in row)


def _scan_locked(session: Session) -> tuple[_ScanState, DataIssue | None]:
    """Bring the cached scan of samples.csv up to date (caller holds the lock). Repairs a torn last line."""
    path = session.samples_path
    key = str(path)
    repaired: DataIssue | None = None
    try:
        st = os.stat(path)
    except FileNotFoundError:
        atomic_write_bytes(path, _csv_line(SAMPLE_COLUMNS).encode("utf-8"))
        st = os.stat(path)
    state = _SCANS.get(key)
    if state is None or state.ino != st.st_ino or st.st_size < state.offset:
        state = None
    with open(path, "rb") as fh:
        if state is None:
            head = fh.readline()
            if not head.endswith(b"\n"):
                raise ValueError(f"session {session.id!r}: samples.csv has no complete header line")
            state = _ScanState(st.st_ino, len(head), _parse_header(head), 0, {})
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
                row = _parse_line(line)
                if row is not None and pose_col < len(row) and row[pose_col] != "":
                    state.pose_ids.setdefault(row[pose_col], state.n_rows)
                state.n_rows += 1
        state.offset += end
    if fragment:
        row_no = state.n_rows + 1
        with open(session.torn_path, "ab") as fh:
            fh.write(f"# {_now_iso()} data row {row_no}, {len(fragment)} bytes cut from samples.csv\n".encode())
            fh.write(fragment + b"\n")
            fh.flush()
            os.fsync(fh.fileno())
        fd = os.open(path, os.O_WRONLY)
        try:
            os.ftruncate(fd, state.offset)
            os.fsync(fd)
        finally:
            os.close(fd)
        message = (
            f"torn last line (data row {row_no}, {len(fragment)} bytes, an interrupted write) removed; "
            f"kept in {session.torn_path.name}"
        )
        repaired = DataIssue(row=row_no, column="", message=message, excluded=True, kind="invalid")
        warnings.warn(f"session {session.id!r}: {message}", SessionWarning, stacklevel=3)
    _SCANS[key] = state
    return state, repaired


def repair_samples(session: Session) -> DataIssue | None:
    """Cut a torn (unterminated) last line off samples.csv, saving it to samples.torn.txt; None if nothing to do."""
    with session_lock(session):
        return _scan_locked(session)[1]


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
    path = session.samples_path
    data = path.read_bytes()[: state.offset]
    header_end = data.index(b"\n") + 1
    header = (*state.header, *new_cols)
    pad = "," * len(new_cols)
    body = data[header_end:].decode("utf-8")
    lines = [ln + pad for ln in body.split("\n")[:-1]]
    text = _csv_line(header) + "".join(ln + "\n" for ln in lines)
    atomic_write_bytes(path, text.encode("utf-8"))
    _SCANS.pop(str(path), None)


def _row_fields(
    q: Any, L: Any, D: Any, plane: Any, timestamp: Any, source: Any, pose_id: Any, extra: Mapping[str, Any]
) -> dict[str, str]:
    """Validate and format one sample as ``{column: text}``."""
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


def _append_locked(session: Session, rows: Sequence[dict[str, str]]) -> list[int]:
    """Write ``rows`` (skipping pose_ids already present) with one write + fsync; caller holds the lock."""
    manifest = read_manifest(session)
    _ensure_writable(manifest, session)
    state, _ = _scan_locked(session)
    extra_cols = [k for r in rows for k in r if k not in SAMPLE_COLUMNS]
    new_cols = [k for k in dict.fromkeys(extra_cols) if k not in state.header]
    if new_cols:
        _widen_header_locked(session, state, new_cols)
        state, _ = _scan_locked(session)
    indices: list[int] = []
    chunks: list[bytes] = []
    fresh: dict[str, int] = {}
    n = state.n_rows
    for r in rows:
        pid = r.get("pose_id", "")
        if pid and (pid in state.pose_ids or pid in fresh):
            indices.append(state.pose_ids.get(pid, fresh.get(pid, -1)))
            continue
        chunks.append(_csv_line([r.get(c, "") for c in state.header]).encode("utf-8"))
        if pid:
            fresh[pid] = n
        indices.append(n)
        n += 1
    if chunks:
        data = b"".join(chunks)
        fd = os.open(session.samples_path, os.O_WRONLY | os.O_APPEND)
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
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
    _check_columns(list(extra))
    row = _row_fields(q, L, D, plane, timestamp, source, pose_id, extra)
    with session_lock(session):
        return _append_locked(session, [row])[0]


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

    _check_columns(list(extra))
    Ls, Ds, planes = per_row(L, "L"), per_row(D, "D"), per_row(plane, "plane")
    now = time.time()
    stamps = [now if t is None else t for t in per_row(timestamp, "timestamp")]
    sources, pids = per_row(source, "source"), per_row(pose_id, "pose_id")
    extras = {k: per_row(v, k) for k, v in extra.items()}
    rows = [
        _row_fields(
            qa[i], Ls[i], Ds[i], planes[i], stamps[i], sources[i], pids[i], {k: v[i] for k, v in extras.items()}
        )
        for i in range(n)
    ]
    if not rows:
        return np.zeros(0, dtype=np.int64)
    with session_lock(session):
        return np.asarray(_append_locked(session, rows), dtype=np.int64)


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
    try:
        data = session.samples_path.read_bytes()
    except FileNotFoundError:
        data = b""
    issues: list[DataIssue] = []
    nl = data.find(b"\n")
    if nl < 0:
        if data:
            issues.append(DataIssue(0, "", "samples.csv: incomplete header line", excluded=True))
        empty = {c: np.zeros(0, dtype=object) for c in SAMPLE_COLUMNS}
        return SamplesTable(empty, np.zeros(0, dtype=np.int64), tuple(issues), SAMPLE_COLUMNS)
    header = _parse_header(data[: nl + 1])
    body = data[nl + 1 :]
    end = body.rfind(b"\n") + 1
    complete, fragment = body[:end], body[end:]
    lines = complete.decode("utf-8", errors="replace").split("\n")[:-1]
    rows: list[list[str]] = []
    row_no: list[int] = []
    width = len(header)
    for i, line in enumerate(lines, start=1):
        # a line without quotes is plain comma-separated; only quoted lines need the csv module
        rec = line.split(",") if '"' not in line else _parse_line(line)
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
                f"incomplete last line ({len(fragment)} bytes; a write in progress or torn by a crash): ignored",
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


@dataclass(frozen=True)
class ResumeInfo:
    """What :func:`resume_session` found: sample count, done pose_ids and a repaired torn line, if any."""

    session: Session
    n_samples: int
    pose_ids: frozenset[str]
    repaired: DataIssue | None
    status: str


def resume_session(session_id: str | Session, root: str | Path | None = None) -> ResumeInfo:
    """Open a session to continue capturing: repairs a torn last line (reported in ``repaired``) and returns
    the pose_ids already done. Archived sessions raise ValueError."""
    session = session_id if isinstance(session_id, Session) else open_session(session_id, root)
    with session_lock(session):
        manifest = read_manifest(session)
        _ensure_writable(manifest, session)
        state, repaired = _scan_locked(session)
        return ResumeInfo(session, state.n_rows, frozenset(state.pose_ids), repaired, manifest["status"])


# ---------------------------------------------------------------------------------------- results, selection


def result_path(session: Session, run_name: str) -> Path:
    return session.results_dir / f"{validate_id(run_name, 'run name')}.json"


def save_result(session: Session, run_name: str, result: Mapping[str, Any]) -> Path:
    """Write ``results/<run_name>.json`` atomically (RESULT.json schema; numpy values converted, NaN → null) and
    set the status to "calibrated". Returns the path."""
    path = result_path(session, run_name)
    if not isinstance(result, Mapping):
        raise ValueError("result: expected a dict (RESULT.json schema)")
    with session_lock(session):
        manifest = read_manifest(session)
        _ensure_writable(manifest, session)
        session.results_dir.mkdir(exist_ok=True)
        atomic_write_json(path, result)
        if manifest["status"] != "calibrated":
            update_manifest(session, status="calibrated")
    return path


def load_result(session: Session, run_name: str) -> dict[str, Any]:
    """Parse ``results/<run_name>.json``."""
    obj = read_json(result_path(session, run_name))
    if not isinstance(obj, dict):
        raise ValueError(f"results/{run_name}.json: expected a JSON object")
    return obj


def list_runs(session: Session) -> list[str]:
    """Run names with a result file, in modification-time order (oldest first)."""
    try:
        entries = list(os.scandir(session.results_dir))
    except FileNotFoundError:
        return []
    runs = []
    for e in entries:
        if e.name.endswith(".json") and not e.name.startswith("."):
            with contextlib.suppress(OSError):
                runs.append((e.stat().st_mtime_ns, e.name[: -len(".json")]))
    return [name for _, name in sorted(runs)]


def save_selection(session: Session, selection: Mapping[str, Any]) -> Path:
    """Write selection.json atomically. Conventional keys (read by the recorder): ``indices`` (0-based sample
    indices), ``k`` and ``values`` (the index-vs-k curve); anything else is kept."""
    if not isinstance(selection, Mapping):
        raise ValueError("selection: expected a dict")
    with session_lock(session):
        _ensure_writable(read_manifest(session), session)
        atomic_write_json(session.selection_path, selection)
    return session.selection_path


def load_selection(session: Session) -> dict[str, Any] | None:
    """selection.json, or None if there is none."""
    try:
        obj = read_json(session.selection_path)
    except FileNotFoundError:
        return None
    if not isinstance(obj, dict):
        raise ValueError("selection.json: expected a JSON object")
    return obj


# ------------------------------------------------------------------------------------ list, archive, export


def _entry(session: Session) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "id": session.id,
        "path": str(session.path),
        "status": None,
        "created": None,
        "updated": None,
        "operator": None,
        "robot": None,
        "n_samples": None,
        "runs": [],
        "error": None,
    }
    errors: list[str] = []
    try:
        m = read_manifest(session)
        entry.update(
            status=m["status"],
            created=m.get("created"),
            updated=m.get("updated"),
            operator=m.get("operator"),
            robot=m["robot"].get("name") if isinstance(m.get("robot"), dict) else m.get("robot"),
        )
    except (OSError, ValueError) as exc:
        errors.append(str(exc))
    try:
        entry["n_samples"] = sample_count(session)
        entry["runs"] = list_runs(session)
    except OSError as exc:
        errors.append(f"samples.csv: {exc}")
    if errors:
        entry["error"] = "; ".join(errors)
    return entry


def list_sessions(root: str | Path | None = None, *, include_archived: bool = True) -> list[dict[str, Any]]:
    """One dict per session folder, sorted by id: id, path, status, created, updated, operator, robot (name),
    n_samples, runs, error. Never raises for a broken session: its ``error`` says what is wrong."""
    base = sessions_dir(root)
    try:
        names = sorted(e.name for e in os.scandir(base) if e.is_dir() and not e.name.startswith("."))
    except FileNotFoundError:
        return []
    out: list[dict[str, Any]] = []
    for name in names:
        try:
            validate_id(name)
        except ValueError as exc:
            out.append(
                {"id": name, "path": str(base / name), "status": None, "n_samples": None, "runs": [], "error": str(exc)}
            )
            continue
        entry = _entry(Session(name, base / name))
        if include_archived or entry["status"] != "archived":
            out.append(entry)
    return out


def archive_session(session: Session) -> dict[str, Any]:
    """Mark the session archived (read-only for samples, results and selection). Returns the manifest."""
    return set_status(session, "archived")


def mark_captured(session: Session) -> dict[str, Any]:
    """Mark capture finished (status "captured")."""
    with session_lock(session):
        _ensure_writable(read_manifest(session), session)
        return set_status(session, "captured")


_EXPORT_SKIP = {".lock", ".recording.lock"}


def export_zip(session: Session, out: str | Path | None = None) -> Path:
    """Zip the session folder (without exports/ and the lock file) to ``out`` (default
    ``exports/<id>-<UTC time>.zip``); entries are named ``<id>/...``. Written atomically; returns the path."""
    if out is None:
        out_path = session.exports_dir / f"{session.id}-{_dt.datetime.now(_dt.UTC):%Y%m%d-%H%M%S}.zip"
    else:
        out_path = Path(out).expanduser().resolve()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with session_lock(session):
        try:
            with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
                for dirpath, dirnames, filenames in os.walk(session.path):
                    rel_dir = Path(dirpath).relative_to(session.path)
                    if rel_dir == Path("."):
                        dirnames[:] = [d for d in dirnames if d != "exports"]
                    dirnames.sort()
                    for fname in sorted(filenames):
                        full = Path(dirpath) / fname
                        if fname in _EXPORT_SKIP or fname.endswith(".tmp") or full == out_path or full == tmp:
                            continue
                        zf.write(full, arcname=f"{session.id}/{(rel_dir / fname).as_posix()}")
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, out_path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    return out_path
