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
    .lock              fcntl lock file taken by every writer (.capture.lock: the running capture)

JSON files are written atomically (temp file + fsync + rename + directory fsync). Readers never take the lock:
a reader sees either the old or the new JSON, and ignores an unterminated last line of samples.csv.
Writers hold an exclusive ``flock`` on ``.lock`` (re-entrant within a thread), so two writers (a reload, a
second browser tab, a second process) never interleave.

This module is the store API (create, open, resume, results, selection, list, archive, export); it re-exports
the folder handle and manifest (:mod:`sessions.folder`), the samples log (:mod:`sessions.samples`) and the file
primitives (:mod:`robocal.fileio`) under their old names.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import shutil
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robocal.data import DataIssue
from robocal.fileio import atomic_write_bytes, atomic_write_json, csv_line, fsync_dir, read_json
from robocal.jsonutil import jsonable
from robocal.kinematics import RobotModel, get_robot

from .folder import (
    FORMAT_VERSION,
    LOCK_TIMEOUT_S,
    STATUSES,
    Session,
    SessionWarning,
    data_root,
    default_data_root,
    ensure_writable,
    new_session_id,
    now_iso,
    read_manifest,
    session_lock,
    session_read_lock,
    sessions_dir,
    set_status,
    update_manifest,
    validate_id,
    versions,
)
from .samples import (
    BASE_COLUMNS,
    NUMERIC_COLUMNS,
    SAMPLE_COLUMNS,
    SamplesTable,
    append_sample,
    append_samples,
    as_issue,
    check_columns,
    done_pose_ids,
    existing_keys,
    forget_scan,
    read_samples_table,
    repair_samples,
    sample_count,
    samples_dataset,
    scan_locked,
)

__all__ = [
    "BASE_COLUMNS", "FORMAT_VERSION", "LOCK_TIMEOUT_S", "NUMERIC_COLUMNS", "SAMPLE_COLUMNS", "STATUSES",
    "ResumeInfo", "SamplesTable", "Session", "SessionWarning", "append_sample", "append_samples", "archive_session",
    "atomic_write_bytes", "atomic_write_json", "create_session", "data_root", "default_data_root",
    "done_pose_ids", "existing_keys", "export_zip", "jsonable", "list_runs", "list_sessions", "load_result",
    "load_selection", "mark_captured", "new_session_id", "open_session", "read_json", "read_manifest",
    "read_samples_table", "repair_samples", "result_path", "result_problem", "resume_session", "sample_count",
    "samples_dataset", "save_result", "save_selection", "session_at", "session_lock", "session_path",
    "session_read_lock", "sessions_dir", "set_status", "update_manifest", "validate_id", "versions",
]  # fmt: skip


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
    Raises FileExistsError if the session exists (also when another process created it a moment earlier).
    """
    if path is not None:
        target = Path(path).expanduser().resolve()
        sid = validate_id(target.name)
        if session_id is not None and session_id != sid:
            raise ValueError(f"session id {session_id!r} does not match the folder name {sid!r}")
    else:
        sid = validate_id(session_id) if session_id is not None else new_session_id()
        target = sessions_dir(root) / sid
    cols = check_columns(extra_columns)
    if target.exists():
        raise FileExistsError(f"session {sid!r} already exists at {target}")
    now = now_iso()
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
        atomic_write_bytes(tmp / "samples.csv", csv_line([*SAMPLE_COLUMNS, *cols]).encode("utf-8"))
        if target.exists():
            raise FileExistsError(f"session {sid!r} already exists at {target}")
        try:
            os.rename(tmp, target)
        except OSError as exc:  # ENOTEMPTY / EEXIST: another process renamed its folder there first
            if target.exists():
                raise FileExistsError(f"session {sid!r} already exists at {target}") from None
            raise exc
        forget_scan(Session(sid, target))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(target.parent)
    return Session(sid, target)


def session_path(session_id: str, root: str | Path | None = None) -> Path:
    """``<root>/sessions/<id>`` after validating the id."""
    return sessions_dir(root) / validate_id(session_id)


def _check_real_folder(session_id: str, path: Path) -> None:
    """A session folder is a real folder of the archive: not a symbolic link, not resolving outside it."""
    if path.is_symlink() or path.resolve().parent != path.parent.resolve():
        raise ValueError(f"session {session_id!r} is a symbolic link ({path}), not a session folder")


def open_session(session_id: str, root: str | Path | None = None, *, check: bool = True) -> Session:
    """Open an existing session by id. FileNotFoundError if absent; ValueError if the folder is a symbolic link,
    or if ``check`` and the manifest is corrupt (``check=False`` opens it anyway, e.g. to recover samples)."""
    path = session_path(session_id, root)
    if not path.is_dir():
        raise FileNotFoundError(f"no session {session_id!r} in {path.parent}")
    _check_real_folder(session_id, path)
    session = Session(session_id, path)
    if check:
        read_manifest(session)
    return session


def session_at(path: str | Path, *, create: bool = False, **create_kwargs: Any) -> Session:
    """The session in folder ``path`` (folder name = id); with ``create=True`` it is created if absent (when
    another process creates it at the same moment, that one is opened)."""
    p = Path(path).expanduser().resolve()
    sid = validate_id(p.name)
    if not p.is_dir():
        if not create:
            raise FileNotFoundError(f"no session folder at {p}")
        try:
            return create_session(path=p, **create_kwargs)
        except FileExistsError:
            if not p.is_dir():
                raise
    session = Session(sid, p)
    read_manifest(session)
    return session


@dataclass(frozen=True)
class ResumeInfo:
    """What :func:`resume_session` found: sample count, done pose_ids, a repaired torn line or header (if any;
    ``repaired_bytes`` the size of the fragment removed) and the status."""

    session: Session
    n_samples: int
    pose_ids: frozenset[str]
    repaired: DataIssue | None
    status: str
    repaired_bytes: int = 0


def resume_session(session_id: str | Session, root: str | Path | None = None, *, warn: bool = True) -> ResumeInfo:
    """Open a session to continue capturing: repairs a torn last line or header (reported in ``repaired``; a
    :class:`SessionWarning` too unless ``warn=False``) and returns the pose_ids already done. Archived sessions
    raise ValueError."""
    session = session_id if isinstance(session_id, Session) else open_session(session_id, root)
    with session_lock(session):
        manifest = read_manifest(session)
        ensure_writable(manifest, session)
        state, rep = scan_locked(session, warn=warn)
        return ResumeInfo(
            session, state.n_rows, frozenset(state.pose_ids), None if rep is None else as_issue(rep),
            manifest["status"], 0 if rep is None else rep.nbytes,
        )  # fmt: skip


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
        ensure_writable(manifest, session)
        session.results_dir.mkdir(exist_ok=True)
        atomic_write_json(path, result)
        if manifest["status"] != "calibrated":
            update_manifest(session, status="calibrated")
    return path


def result_problem(obj: Any) -> str | None:
    """Why a parsed result file cannot be shown (its top-level shape is not RESULT.json's), or None if it can.

    Checked (where present): a JSON object; ``metrics``, ``model_selection``, ``residuals`` objects and
    ``metrics.before|train|test`` objects (or null); ``method``/``message`` text; ``iterations`` a whole number;
    ``dh``, ``planes``, ``anchors``, ``data_issues`` lists.
    """
    if not isinstance(obj, dict):
        return f"expected a JSON object, found {type(obj).__name__}"
    for key in ("metrics", "model_selection", "residuals"):
        if obj.get(key) is not None and not isinstance(obj[key], dict):
            return f"{key!r} is {type(obj[key]).__name__}, expected an object"
    metrics = obj.get("metrics") or {}
    for key in ("before", "train", "test"):
        m = metrics.get(key)
        if m is not None and not isinstance(m, dict):
            return f"'metrics.{key}' is {type(m).__name__}, expected an object"
    for key in ("method", "message"):
        if obj.get(key) is not None and not isinstance(obj[key], str):
            return f"{key!r} is {type(obj[key]).__name__}, expected text"
    it = obj.get("iterations")
    if it is not None and (isinstance(it, bool) or not isinstance(it, int)):
        return f"'iterations' is {type(it).__name__}, expected a whole number"
    for key in ("dh", "planes", "anchors", "data_issues"):
        if obj.get(key) is not None and not isinstance(obj[key], list):
            return f"{key!r} is {type(obj[key]).__name__}, expected a list"
    return None


def load_result(session: Session, run_name: str) -> dict[str, Any]:
    """Parse ``results/<run_name>.json``. ValueError (one line, naming the file) if it is not valid JSON or not
    shaped like a RESULT.json (see :func:`result_problem`)."""
    obj = read_json(result_path(session, run_name))
    why = result_problem(obj)
    if why is not None:
        raise ValueError(f"results/{run_name}.json: damaged: {why}")
    out: dict[str, Any] = obj
    return out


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
        ensure_writable(read_manifest(session), session)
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
            _check_real_folder(name, base / name)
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
        ensure_writable(read_manifest(session), session)
        return set_status(session, "captured")


# lock files, and the recorder's previous recording (kept only until a new one closes cleanly)
_EXPORT_SKIP = {".lock", ".recording.lock", ".capture.lock", "recording.prev.rrd"}


def export_zip(session: Session, out: str | Path | None = None) -> Path:
    """Zip the session folder (without exports/, lock files, temp files, symbolic links and a left-over
    ``recording.prev.rrd``) to ``out`` (default ``exports/<id>-<UTC time>.zip``); entries are named ``<id>/...``.

    Only a real session is exported: ValueError for a folder without manifest.json or a symbolic link. Takes the
    reader lock (so a read-only archive exports to a writable ``out``). Written atomically; returns the path.
    """
    _check_real_folder(session.id, session.path)
    if not session.manifest_path.is_file() or session.manifest_path.is_symlink():
        raise ValueError(f"session {session.id!r}: no manifest.json in {session.path}: not a session folder")
    if out is None:
        out_path = session.exports_dir / f"{session.id}-{_dt.datetime.now(_dt.UTC):%Y%m%d-%H%M%S}.zip"
    else:
        out_path = Path(out).expanduser().resolve()
    tmp = out_path.with_name(f".{out_path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        zf = zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED)
    except OSError as exc:
        hint = "; choose another --out" if out is not None else " (a read-only archive?): give --out"
        raise OSError(f"cannot write the export to {out_path.parent} ({exc.strerror or exc}){hint}") from None
    try:
        with session_read_lock(session), zf:
            for dirpath, dirnames, filenames in os.walk(session.path):
                rel_dir = Path(dirpath).relative_to(session.path)
                if rel_dir == Path("."):
                    dirnames[:] = [d for d in dirnames if d != "exports"]
                dirnames[:] = sorted(d for d in dirnames if not (Path(dirpath) / d).is_symlink())
                for fname in sorted(filenames):
                    full = Path(dirpath) / fname
                    if (fname in _EXPORT_SKIP or fname.endswith(".tmp") or full == out_path or full == tmp
                            or full.is_symlink()):  # fmt: skip
                        continue
                    zf.write(full, arcname=f"{session.id}/{(rel_dir / fname).as_posix()}")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, out_path)
    except BaseException:
        with contextlib.suppress(Exception):
            zf.close()
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return out_path
