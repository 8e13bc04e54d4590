"""A session folder: ids, the data root, the :class:`Session` handle, its locks and its manifest.

Data root: ``$ROBOCAL_DATA`` if set, else ``$XDG_DATA_HOME/robocal``, else ``~/.local/share/robocal``; sessions
live in ``<root>/sessions/<id>/`` (layout in :mod:`sessions.store`). Writers hold an exclusive ``flock`` on
``.lock`` (re-entrant within a thread); readers that need a stable view (export) take a shared one.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import re
import sys
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robocal.fileio import atomic_write_json, exclusive_lock, read_json, shared_lock

FORMAT_VERSION = 1
STATUSES: tuple[str, ...] = ("new", "capturing", "captured", "calibrated", "archived")
LOCK_TIMEOUT_S = 30.0
_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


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

    @property
    def capture_lock_path(self) -> Path:
        """Held by the one capture writing into the session (``sessions.capture_sink.SessionSink``)."""
        return self.path / ".capture.lock"

    def manifest(self) -> dict[str, Any]:
        """The parsed manifest (see :func:`read_manifest`)."""
        return read_manifest(self)


def _busy(session: Session) -> Callable[[float], str]:
    return lambda timeout: f"session {session.id!r} is locked by another writer (waited {timeout:g} s)"


@contextlib.contextmanager
def session_lock(session: Session, timeout: float = LOCK_TIMEOUT_S) -> Iterator[None]:
    """Exclusive writer lock on the session (fcntl.flock on ``.lock``), re-entrant within one thread.

    Threads of one process serialise on an RLock; processes on the flock. TimeoutError after ``timeout`` s.
    """
    with exclusive_lock(session.lock_path, timeout, _busy(session)):
        yield


@contextlib.contextmanager
def session_read_lock(session: Session, timeout: float = LOCK_TIMEOUT_S) -> Iterator[None]:
    """Shared reader lock on ``.lock`` (opened read-only: works on a read-only archive); writers wait for it."""
    with shared_lock(session.lock_path, timeout, _busy(session)):
        yield


# -------------------------------------------------------------------------------------------------- manifest


def now_iso() -> str:
    """UTC now as ISO 8601 with milliseconds and ``Z``."""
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
        manifest["updated"] = now_iso()
        _check_manifest(manifest, session)
        atomic_write_json(session.manifest_path, manifest)
        return manifest


def set_status(session: Session, status: str) -> dict[str, Any]:
    """Set the manifest status (one of STATUSES)."""
    if status not in STATUSES:
        raise ValueError(f"unknown status {status!r}; expected one of {', '.join(STATUSES)}")
    return update_manifest(session, status=status)


def ensure_writable(manifest: Mapping[str, Any], session: Session) -> None:
    """ValueError when the session is archived (read-only)."""
    if manifest.get("status") == "archived":
        raise ValueError(f"session {session.id!r} is archived; it is read-only")
