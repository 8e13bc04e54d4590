"""Durable file primitives shared by the capture (drivers/) and the session archive (sessions/).

* atomic writes: temp file in the same folder, fsync, ``os.replace``, fsync the folder — a reader sees the old or
  the new file, never a partial one; ``read_json`` names the file and the position of a syntax error;
* locks on a lock file: :func:`exclusive_lock` (writers: re-entrant within a thread, threads serialised, other
  processes excluded by ``flock``), :func:`shared_lock` (readers; works on a read-only folder), and
  :class:`HeldLock` (taken once, held for a long job, refused at once when busy);
* :class:`DurableCsv`: an append-only CSV log — one write + fsync per append, a missing/empty file or a torn header
  gets the header, a torn last line (a crash mid-write) is cut off and kept aside.

Standard library only (plus :mod:`robocal.jsonutil`); POSIX (``fcntl``).
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import fcntl
import io
import json
import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .jsonutil import jsonable

# ------------------------------------------------------------------------------------------------ atomic files


def fsync_dir(path: str | Path) -> None:
    """fsync a folder (so a rename or a new file in it is durable); errors ignored (not every FS supports it)."""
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


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until every byte of ``data`` is written."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def temp_name(path: Path) -> Path:
    """A hidden, unique temp file name next to ``path`` (ends in ``.tmp``)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def _umask() -> int:
    """The process umask, read without changing it (Linux /proc); 0o022 where that is not available."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees either the old file or the complete new one.

    A temporary file in the destination's folder is written and fsync'ed, then renamed over the destination
    (``os.replace``) and the folder fsync'ed; a symlink is written through to its target. The new file keeps an
    existing file's permissions, else gets 0o666 minus the umask (as ``open(path, "w")`` would). On any error
    the destination is untouched and the temporary file removed. The one atomic writer of the project.
    """
    dest = Path(os.path.realpath(path))
    try:
        mode = os.stat(dest).st_mode & 0o7777
    except FileNotFoundError:
        mode = 0o666 & ~_umask()
    tmp = temp_name(dest)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        try:
            write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, mode)
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(dest.parent)


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """:func:`atomic_write_bytes` of ``text`` (no newline translation)."""
    atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Atomically write ``jsonable(obj)`` as indented UTF-8 JSON (strict: no NaN)."""
    text = json.dumps(jsonable(obj), indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


class InputFileError(ValueError):
    """A user's input file cannot be read: one line naming the file and what is wrong."""


def read_input(path: str | Path, what: str = "file", *, where: str | None = None, max_bytes: int | None = None,
               size_hint: str = "") -> bytes:
    """The bytes of a user's input file; every problem is one :class:`InputFileError` line starting with ``where``
    (default: the path): not found, a directory (not ``what``), permission denied, other read errors, or larger
    than ``max_bytes`` (``size_hint`` appended, e.g. "; not a RESULT.json?"). The one reader of input files."""
    p = Path(path)
    w = str(p) if where is None else where
    at = "" if w == str(p) else f" ({p})"
    try:
        if p.is_dir():
            raise InputFileError(f"{w}: is a directory, not a {what}")
        if max_bytes is not None:
            size = p.stat().st_size
            if size > max_bytes:
                raise InputFileError(
                    f"{w}: file is {size / 1e6:.1f} MB, larger than the limit of {max_bytes / 1e6:.1f} MB "
                    f"({max_bytes} bytes){size_hint}"
                )
        return p.read_bytes()
    except FileNotFoundError:
        raise InputFileError(f"{w}: file not found{at}") from None
    except PermissionError:
        raise InputFileError(f"{w}: permission denied{at}") from None
    except OSError as exc:
        raise InputFileError(f"{w}: cannot read file ({exc.strerror or exc})") from None


def parse_json(data: bytes, where: str, hint: str = "") -> Any:
    """Parse JSON bytes (UTF-8, optional BOM); every problem is one ValueError line starting with ``where``.

    ``hint`` is appended to the not-UTF-8 message (e.g. "; save the robot JSON as UTF-8").
    """
    try:
        return json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: not UTF-8 text ({exc.reason} at byte {exc.start}){hint}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise ValueError(f"{where}: not valid JSON (nested too deeply)") from None


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; ValueError names the file and the position of a syntax error.

    FileNotFoundError is passed through.
    """
    p = Path(path)
    return parse_json(p.read_bytes(), p.name)


# ------------------------------------------------------------------------------------------------------- locks


class _LockState:
    def __init__(self) -> None:
        self.rlock = threading.RLock()
        self.fd: int | None = None
        self.depth = 0
        self.owner: int | None = None


_LOCKS: dict[str, _LockState] = {}
_LOCKS_GUARD = threading.Lock()


def _state(lock_path: Path) -> _LockState:
    with _LOCKS_GUARD:
        return _LOCKS.setdefault(str(lock_path), _LockState())


def _flock_until(fd: int, op: int, deadline: float) -> bool:
    while True:
        try:
            fcntl.flock(fd, op | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)


@contextlib.contextmanager
def exclusive_lock(lock_path: str | Path, timeout: float, busy: Callable[[float], str]) -> Iterator[None]:
    """Exclusive writer lock (``flock`` on ``lock_path``, created if needed), re-entrant within one thread.

    Threads of one process serialise on an RLock, processes on the flock. TimeoutError(``busy(timeout)``) after
    ``timeout`` s.
    """
    path = Path(lock_path)
    state = _state(path)
    if not state.rlock.acquire(timeout=timeout):
        raise TimeoutError(busy(timeout))
    try:
        if state.depth == 0:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            if not _flock_until(fd, fcntl.LOCK_EX, time.monotonic() + timeout):
                os.close(fd)
                raise TimeoutError(busy(timeout))
            state.fd = fd
            state.owner = threading.get_ident()
        state.depth += 1
        try:
            yield
        finally:
            state.depth -= 1
            if state.depth == 0 and state.fd is not None:
                fcntl.flock(state.fd, fcntl.LOCK_UN)
                os.close(state.fd)
                state.fd = None
                state.owner = None
    finally:
        state.rlock.release()


@contextlib.contextmanager
def shared_lock(lock_path: str | Path, timeout: float, busy: Callable[[float], str]) -> Iterator[None]:
    """Reader lock: a shared ``flock`` on ``lock_path`` opened read-only, so it works in a read-only folder.

    Waits for a writer's :func:`exclusive_lock` to end (TimeoutError(``busy(timeout)``) after ``timeout`` s) and
    keeps writers out while held. No lock file (nobody ever wrote here) → nothing to wait for. Inside this
    thread's own exclusive lock it is a no-op.
    """
    path = Path(lock_path)
    state = _state(path)
    if state.owner == threading.get_ident():
        yield
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        yield
        return
    try:
        if not _flock_until(fd, fcntl.LOCK_SH, time.monotonic() + timeout):
            raise TimeoutError(busy(timeout))
        yield
    finally:
        os.close(fd)  # releases the flock


class HeldLock:
    """An exclusive ``flock`` on ``lock_path`` held until :meth:`release` (or process exit), for a long job.

    Refused at once when another holder has it: ``BlockingIOError`` is raised as RuntimeError(``busy``). The
    holder's pid is written into the lock file, so the message can name it.
    """

    def __init__(self, lock_path: str | Path, busy: Callable[[str], str]) -> None:
        self.path = Path(lock_path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
            finally:
                os.close(fd)
            raise RuntimeError(busy(holder or "?")) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd: int | None = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Give the lock up (idempotent)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.release()


# ------------------------------------------------------------------------------------------- append-only CSV


def csv_line(values: Sequence[Any]) -> str:
    """One CSV line (``\\n`` terminated) of ``values``."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def parse_csv_line(line: str) -> list[str] | None:
    """One CSV line on its own (a stray quote never swallows the next lines); None if unparsable."""
    try:
        return next(csv.reader([line], strict=True), [])
    except csv.Error:
        return None


def parse_header(line: bytes) -> tuple[str, ...]:
    """The column names of a header line (stripped)."""
    row = next(csv.reader([line.decode("utf-8", errors="replace").rstrip("\r\n")]), [])
    return tuple(c.strip() for c in row)


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Repair:
    """What :class:`DurableCsv` repaired: ``kind`` "header" (missing, empty or torn header: rewritten) or "line"
    (a torn last line cut off); ``row`` the 1-based data row of the cut line (0 for the header); ``nbytes`` the
    size of the fragment removed; ``message`` one line saying so."""

    kind: str
    row: int
    nbytes: int
    message: str


class DurableCsv:
    """An append-only CSV file: a header line, then one line per record.

    Writers :meth:`repair` first (the caller serialises writers, e.g. with :func:`exclusive_lock`), then
    :meth:`append` lines: one ``O_APPEND`` write and one fsync per call, so a crash leaves at most one torn last
    line, which the next :meth:`repair` cuts off (kept in ``torn_path`` when given). Readers use :meth:`snapshot`
    (no lock; an unterminated last line is left out and reported by its size).
    """

    def __init__(self, path: str | Path, header: Sequence[str], torn_path: str | Path | None = None) -> None:
        self.path = Path(path)
        self.header = tuple(header)
        self.torn_path = None if torn_path is None else Path(torn_path)

    def _keep(self, fragment: bytes, what: str) -> None:
        if self.torn_path is None or not fragment:
            return
        with open(self.torn_path, "ab") as fh:
            fh.write(f"# {_now_iso()} {what}, {len(fragment)} bytes cut from {self.path.name}\n".encode())
            fh.write(fragment + b"\n")
            fh.flush()
            os.fsync(fh.fileno())

    def write_header(self, header: Sequence[str] | None = None, body: bytes = b"") -> None:
        """Atomically (re)write the file as ``header`` (default: the configured one) followed by ``body``."""
        cols = self.header if header is None else tuple(header)
        atomic_write_bytes(self.path, csv_line(cols).encode("utf-8") + body)

    def repair_header(self) -> Repair | None:
        """A missing or 0-byte file, or one without a complete header line, gets the header (the fragment is kept
        aside); None when the header line is complete."""
        try:
            with open(self.path, "rb") as fh:
                head = fh.readline()
        except FileNotFoundError:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.write_header()
            fsync_dir(self.path.parent)
            return None
        if head.endswith(b"\n"):
            return None
        self._keep(head, "torn header")
        self.write_header()
        what = "empty file (0 bytes)" if not head else f"torn header ({len(head)} bytes, an interrupted write)"
        kept = f"; kept in {self.torn_path.name}" if head and self.torn_path is not None else ""
        return Repair("header", 0, len(head), f"{what}: header rewritten{kept}")

    def cut_tail(self, offset: int, fragment: bytes, row: int) -> Repair:
        """Cut the torn ``fragment`` that starts at byte ``offset`` (data row ``row``), keeping it aside."""
        self._keep(fragment, f"data row {row}")
        fd = os.open(self.path, os.O_WRONLY)
        try:
            os.ftruncate(fd, offset)
            os.fsync(fd)
        finally:
            os.close(fd)
        kept = f"; kept in {self.torn_path.name}" if self.torn_path is not None else ""
        message = f"dropped a torn last line ({len(fragment)} bytes) from an interrupted run (data row {row}){kept}"
        return Repair("line", row, len(fragment), message)

    def repair(self) -> tuple[bytes, Repair | None]:
        """Make the file end on a complete line (header repaired, torn last line cut); returns the file's bytes
        after the repair and what was repaired (the header repair wins when both happened)."""
        fixed = self.repair_header()
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end == len(data):
            return data, fixed
        row = data[:end].count(b"\n")
        cut = self.cut_tail(end, data[end:], row)
        return data[:end], fixed or cut

    def append(self, data: bytes) -> None:
        """Append complete lines ``data`` with one write and one fsync."""
        if not data:
            return
        if not data.endswith(b"\n"):
            raise ValueError("DurableCsv.append: data must end with a newline")
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)

    def append_row(self, values: Sequence[Any]) -> None:
        """Append one record."""
        self.append(csv_line(values).encode("utf-8"))

    def snapshot(self) -> tuple[tuple[str, ...] | None, list[str], int]:
        """(header or None if there is no complete header line, complete data lines, size in bytes of an
        unterminated last line — 0 normally). Lock-free; a missing file reads as empty."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None, [], 0
        nl = data.find(b"\n")
        if nl < 0:
            return None, [], len(data)
        end = data.rfind(b"\n") + 1
        lines = data[nl + 1 : end].decode("utf-8", errors="replace").split("\n")[:-1]
        return parse_header(data[: nl + 1]), lines, len(data) - end
