"""Capture a session: move (or ask the operator to move) through the poses, append one settled sample per pose.

Samples go through a :class:`SampleSink` (``done_pose_ids()``, ``append(sample)``); the bundled :class:`CsvSink`
is an append-only CSV (:class:`robocal.fileio.DurableCsv`) with one fsync per sample whose torn last line (a crash
mid-write) is dropped on open; it holds the folder's capture lock (``.capture.lock``), so a second capture into
the same folder is refused at once instead of interleaving.
Resuming is pose_id based: poses already in the sink are skipped, so a re-run after a crash (even kill -9)
loses nothing and duplicates nothing.

Failures are not samples: a pose that still fails after ``retries`` attempts (or is out of range, or skipped by
the operator) is appended to a :class:`FailureSink` (default ``failures.csv`` next to ``samples.csv``, same
durability) with the reason, and the capture goes on. A failed pose is not "done": the next run retries it
(its failures stay in the log as history).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import termios
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from tqdm import tqdm

from robocal.data import Dataset
from robocal.fileio import DurableCsv, HeldLock, parse_csv_line

if TYPE_CHECKING:
    from .screening import GlitchScreen

from .base import CaptureAborted, CaptureError, DeviceFault, OutOfRangeError, check_q
from .joints import CsvJointSource, ManualJointSource, Pose
from .rig import Rig, Sample

SAMPLE_COLUMNS = (
    "pose_id", "plane", "q1", "q2", "q3", "q4", "q5", "q6", "L_mm", "D_mm", "timestamp", "source", "n_readings", "faults",
)  # fmt: skip
FAILURE_COLUMNS = (
    "pose_id", "plane", "q1", "q2", "q3", "q4", "q5", "q6", "kind", "attempts", "timestamp", "message",
)  # fmt: skip
SAMPLES_FILE = "samples.csv"
FAILURES_FILE = "failures.csv"
CAPTURE_LOCK_FILE = ".capture.lock"


@dataclass(frozen=True)
class Failure:
    """A pose that could not be captured: ``kind`` (unstable, out_of_range, timeout, crc, …, skipped) and why."""

    pose_id: str
    plane: str
    q_deg: tuple[float, ...]
    kind: str
    attempts: int
    timestamp: float
    message: str


@runtime_checkable
class SampleSink(Protocol):
    """Where captured samples go (the CSV below, or a session store adapter)."""

    def done_pose_ids(self) -> set[str]: ...

    def append(self, sample: Sample) -> None: ...


@runtime_checkable
class FailureSink(Protocol):
    """Where failed poses are recorded."""

    def append_failure(self, failure: Failure) -> None: ...


class _DurableCsv:
    """A fixed-column :class:`robocal.fileio.DurableCsv` read into dicts: the header is written once (a missing,
    empty or torn header is rewritten), a torn last line is dropped on open (``repaired_bytes``), one fsync'd line
    per record. ``read_only`` parses the complete lines and never touches the file."""

    def __init__(self, path: str | Path, columns: Sequence[str], read_only: bool = False) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self.rows: list[dict[str, str]] = []
        self.repaired_bytes = 0
        self.repair_message = ""
        self.read_only = read_only
        self._log = DurableCsv(self.path, self.columns)
        if read_only:
            header, lines, _ = self._log.snapshot()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            _, rep = self._log.repair()
            if rep is not None:
                self.repaired_bytes, self.repair_message = rep.nbytes, rep.message
            header, lines, _ = self._log.snapshot()
        if header is not None:
            self._parse(header, lines)

    def _parse(self, header: tuple[str, ...], lines: list[str]) -> None:
        if header != self.columns:
            raise ValueError(f"{self.path}: unexpected header {','.join(header)!r}, expected {','.join(self.columns)!r}")
        for i, line in enumerate(lines, start=1):
            row = parse_csv_line(line)
            if row is None:
                raise ValueError(f"{self.path}: row {i} is not a valid CSV line")
            if len(row) != len(self.columns):
                raise ValueError(f"{self.path}: row {i} has {len(row)} fields, expected {len(self.columns)}")
            self.rows.append(dict(zip(self.columns, row, strict=True)))

    def append_row(self, values: Sequence[object]) -> None:
        if self.read_only:
            raise ValueError(f"{self.path}: opened read-only")
        self._log.append_row(values)
        self.rows.append(dict(zip(self.columns, (str(v) for v in values), strict=True)))

    def close(self) -> None:
        """Nothing stays open between appends; kept for the sink interface."""


def capture_lock(folder: str | Path) -> HeldLock:
    """The capture lock of a session folder (``.capture.lock``), held by the one capture writing into it.

    RuntimeError ``another capture is writing into <folder> (pid N): wait for it to finish or stop it`` when busy.
    """
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    return HeldLock(d / CAPTURE_LOCK_FILE,
                    lambda pid: f"another capture is writing into {d} (pid {pid}): wait for it to finish or stop it")


def _q_cols(row: dict[str, str]) -> tuple[float, ...]:
    return tuple(float(row[f"q{i}"]) for i in range(1, 7))


class CsvSink:
    """``samples.csv``: one line per captured sample (columns ``SAMPLE_COLUMNS``), fsync'd; refuses duplicates."""

    def __init__(self, path: str | Path, read_only: bool = False) -> None:
        self._lock = None if read_only else capture_lock(Path(path).parent)
        try:
            self._csv = _DurableCsv(path, SAMPLE_COLUMNS, read_only=read_only)
        except BaseException:
            self.close()
            raise
        self.path = self._csv.path
        self._done = {r["pose_id"] for r in self._csv.rows}

    @property
    def repaired_bytes(self) -> int:
        """Bytes of a torn last line (or header) dropped on open (0 normally)."""
        return self._csv.repaired_bytes

    @property
    def repair_message(self) -> str:
        """What was repaired on open, in one line ("" normally)."""
        return self._csv.repair_message

    def done_pose_ids(self) -> set[str]:
        return set(self._done)

    def append(self, sample: Sample) -> None:
        if sample.pose_id in self._done:
            raise ValueError(f"{self.path}: pose {sample.pose_id!r} is already captured")
        self._csv.append_row(
            [sample.pose_id, sample.plane, *(repr(v) for v in sample.q_deg), repr(sample.L_mm), repr(sample.D_mm),
             repr(sample.timestamp), sample.source, sample.n_readings, sample.faults]  # fmt: skip
        )
        self._done.add(sample.pose_id)

    def samples(self) -> list[Sample]:
        return [
            Sample(r["pose_id"], r["plane"], _q_cols(r), float(r["L_mm"]), float(r["D_mm"]), float(r["timestamp"]),
                   r["source"], int(r["n_readings"] or 0), int(r["faults"] or 0))  # fmt: skip
            for r in self._csv.rows
        ]

    def close(self) -> None:
        """Release the capture lock (idempotent)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None


class CsvFailureLog:
    """``failures.csv``: one fsync'd line per failed pose (columns ``FAILURE_COLUMNS``)."""

    def __init__(self, path: str | Path, read_only: bool = False) -> None:
        self._csv = _DurableCsv(path, FAILURE_COLUMNS, read_only=read_only)
        self.path = self._csv.path

    def append_failure(self, failure: Failure) -> None:
        f = failure
        msg = " ".join(f.message.split())
        self._csv.append_row(
            [f.pose_id, f.plane, *(repr(v) for v in f.q_deg), f.kind, f.attempts, repr(f.timestamp), msg]
        )

    def failures(self) -> list[Failure]:
        return [
            Failure(r["pose_id"], r["plane"], _q_cols(r), r["kind"], int(r["attempts"]), float(r["timestamp"]),
                    r["message"])  # fmt: skip
            for r in self._csv.rows
        ]

    def close(self) -> None:
        self._csv.close()


@dataclass(frozen=True)
class CaptureReport:
    """Outcome of one ``capture_poses`` run."""

    total: int
    already_done: int
    captured: int
    failed: tuple[Failure, ...]
    fault_counts: dict[str, int] = field(default_factory=dict)
    attempt_failures: dict[str, int] = field(default_factory=dict)
    elapsed_s: float = 0.0
    aborted: bool = False
    remeasured: tuple[str, ...] = ()  # poses re-measured at once because the first reading looked like a glitch
    still_flagged: tuple[str, ...] = ()  # poses whose re-measured reading was flagged again (kept, reported)

    @property
    def remaining(self) -> int:
        """Poses neither captured (now or before) nor marked failed in this run."""
        return self.total - self.already_done - self.captured - len(self.failed)

    def summary(self) -> str:
        faults = ", ".join(f"{k} {v}" for k, v in sorted(self.fault_counts.items())) or "none"
        text = (
            f"{self.captured} captured, {self.already_done} already done, {len(self.failed)} failed, "
            f"{self.remaining} remaining of {self.total} poses in {self.elapsed_s:.1f} s; faults retried: {faults}"
        )
        if self.aborted:
            text += " (stopped: run again to resume)"
        return text


class _Skipped(Exception):
    pass


def stdin_prompt(message: str) -> str:
    """Ask on stderr, read one line from stdin; raises ``CaptureAborted`` when stdin is closed."""
    sys.stderr.write(message)
    sys.stderr.flush()
    line = sys.stdin.readline()
    if not line:
        raise CaptureAborted("stdin closed: capture stopped (run again to resume)")
    return line.strip()


def _ask_operator(rig: Rig, pose: Pose, prompt: Callable[[str], str]) -> None:
    qtxt = " ".join(f"{v:.3f}" for v in pose.q_deg)
    where = f"Move the robot to pose {pose.pose_id} (plane {pose.plane}, q = {qtxt}) with the dial touching the plane"
    j = rig.joints
    if isinstance(j, ManualJointSource):
        while True:
            ans = prompt(f"{where}, then type the six joint values shown on the pendant (Enter: exactly the planned "
                         "pose, 'skip': skip it): ")  # fmt: skip
            if ans.lower() == "skip":
                raise _Skipped
            if not ans:
                j.set(pose.q_deg)
                return
            try:
                j.set(check_q(ans.replace(",", " ").split(), "entered joint values"))
                return
            except ValueError as exc:
                sys.stderr.write(f"{exc}; try again\n")
    if isinstance(j, CsvJointSource):
        j.select(pose.pose_id)
    ans = prompt(f"{where}, then press Enter ('skip': skip it): ")
    if ans.lower() == "skip":
        raise _Skipped


@contextlib.contextmanager
def _stop_held() -> Iterator[None]:
    """Ctrl-C / SIGTERM held until the block ends (main thread only; signals go nowhere else): a stop that lands
    while a sample is written (its fsync can take a while) takes effect once the sample is counted too, so the
    report counts every sample on disk."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[tuple[int, object]] = []
    old = {n: signal.signal(n, lambda num, frame: got.append((num, frame))) for n in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for n, handler in old.items():
            signal.signal(n, handler)
        for num, frame in got[:1]:  # the first stop, handled as it would have been
            handler = old[signal.Signals(num)]
            if callable(handler):
                handler(num, frame)  # type: ignore[arg-type]
            elif handler == signal.SIG_DFL:
                signal.raise_signal(num)


def capture_poses(
    rig: Rig,
    poses: Sequence[Pose],
    sink: SampleSink,
    failures: FailureSink | None = None,
    *,
    prompt: Callable[[str], str] | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    screen: GlitchScreen | None = None,
) -> CaptureReport:
    """Capture every pose not yet in ``sink``; retry faults with backoff; record failures; never raise per pose.

    Joint sources that can move are commanded (``move_to``) and the capture waits for the joints to reach the
    pose; others make the operator move the robot (``prompt``, default stdin). Stops cleanly (``aborted``) on
    Ctrl-C or a closed stdin: everything captured so far is on disk.
    """
    t_start = time.monotonic()
    ids = [p.pose_id for p in poses]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ValueError(f"duplicate pose_id {dup!r} in the pose list")
    if isinstance(rig.joints, CsvJointSource):
        missing = [i for i in ids if i not in rig.joints.poses]
        if missing:
            raise ValueError(f"{rig.joints.path}: no joint values for pose(s) {', '.join(missing[:10])}")
    done = sink.done_pose_ids()
    todo = [p for p in poses if p.pose_id not in done]
    already = len(poses) - len(todo)
    ask = prompt or stdin_prompt
    s = rig.settings
    attempts_max = s.retries + 1
    failed: list[Failure] = []
    attempt_failures: Counter[str] = Counter()
    move_faults: Counter[str] = Counter()
    faults_before = Counter(rig.fault_counts)
    captured = 0
    aborted = False
    bar = tqdm(total=len(poses), initial=already, file=sys.stderr, disable=not progress, unit="pose", leave=True)
    say = log or (lambda m: tqdm.write(m, file=sys.stderr))

    def fail(pose: Pose, kind: str, attempts: int, message: str) -> None:
        f = Failure(pose.pose_id, pose.plane, pose.q_deg, kind, attempts, time.time(), message)
        failed.append(f)
        if failures is not None:
            failures.append_failure(f)
        say(f"pose {pose.pose_id}: FAILED ({kind}) after {attempts} attempt(s): {message}")

    remeasured: list[str] = []
    still_flagged: list[str] = []
    try:
        for pose in todo:
            last: Exception | None = None
            sample: Sample | None = None
            attempt = 0
            try:
                for attempt in range(1, attempts_max + 1):
                    try:
                        if rig.joints.can_move:
                            try:
                                rig.joints.move_to(pose.q_deg)
                            except DeviceFault as exc:
                                move_faults[exc.kind] += 1
                                raise
                            target: tuple[float, ...] | None = pose.q_deg
                        else:
                            if attempt == 1:
                                _ask_operator(rig, pose, ask)
                            elif isinstance(rig.joints, CsvJointSource):
                                rig.joints.select(pose.pose_id)
                            target = None
                        sample = rig.capture(pose.plane, pose.pose_id, target_q=target)
                        break
                    except OutOfRangeError as exc:
                        last = exc
                        attempt_failures[exc.kind] += 1
                        break
                    except (DeviceFault, CaptureError, OSError, termios.error, ValueError) as exc:
                        # OSError / termios / ValueError: a driver failure pyserial or pymodbus did not wrap
                        last = exc
                        attempt_failures[getattr(exc, "kind", "error")] += 1
                        if attempt < attempts_max:
                            wait = s.backoff_s * 2 ** (attempt - 1)
                            say(f"pose {pose.pose_id}: attempt {attempt}/{attempts_max} failed "
                                f"({getattr(exc, 'kind', 'error')}): {exc}; "
                                f"retrying in {wait:.2g} s")  # fmt: skip
                            sleep(wait)
            except _Skipped:
                fail(pose, "skipped", attempt, "skipped by the operator")
                bar.update(1)
                continue
            if sample is not None and screen is not None:
                why = screen.check(sample.plane, sample.q_deg, sample.L_mm)
                if why is not None:
                    say(f"pose {pose.pose_id}: {why}")
                    remeasured.append(pose.pose_id)
                    try:
                        again = rig.capture(pose.plane, pose.pose_id, target_q=pose.q_deg if rig.joints.can_move else None)
                        sample = again
                        if screen.check(sample.plane, sample.q_deg, sample.L_mm) is not None:
                            still_flagged.append(pose.pose_id)
                            say(f"pose {pose.pose_id}: the re-measured reading is off too; kept and reported")
                    except (DeviceFault, CaptureError, OSError, ValueError) as exc:
                        say(f"pose {pose.pose_id}: re-measure failed ({exc}); the first reading is kept and reported")
                        still_flagged.append(pose.pose_id)
                if pose.pose_id not in still_flagged:
                    screen.add(sample.plane, sample.q_deg, sample.L_mm)
            if sample is not None:
                with _stop_held():
                    sink.append(sample)
                    captured += 1
            else:
                assert last is not None
                kind = getattr(last, "kind", "error")
                fail(pose, kind, attempt, str(last))
            bar.update(1)
    except (KeyboardInterrupt, CaptureAborted) as exc:
        aborted = True
        say(f"capture stopped: {str(exc) or 'interrupted'}")
    finally:
        bar.close()
    seen = Counter(rig.fault_counts)
    seen.subtract(faults_before)
    seen.update(move_faults)
    return CaptureReport(
        total=len(poses),
        already_done=already,
        captured=captured,
        failed=tuple(failed),
        fault_counts={k: v for k, v in seen.items() if v > 0},
        attempt_failures=dict(attempt_failures),
        elapsed_s=time.monotonic() - t_start,
        aborted=aborted,
        remeasured=tuple(remeasured),
        still_flagged=tuple(still_flagged),
    )


def session_files(session_dir: str | Path) -> tuple[Path, Path]:
    """(samples.csv, failures.csv) inside a session folder."""
    d = Path(session_dir)
    return d / SAMPLES_FILE, d / FAILURES_FILE


def samples_to_dataset(samples: Iterable[Sample], source: str = "captured session") -> Dataset:
    """A ``robocal.data.Dataset`` (order = timestamp; extra: pose_id, timestamp, n_readings)."""
    ss = list(samples)
    n = len(ss)
    q = np.array([s.q_deg for s in ss], dtype=float).reshape(n, 6)
    ts = np.array([s.timestamp for s in ss], dtype=float)
    ds = Dataset.from_arrays(
        q,
        np.array([s.L_mm for s in ss], dtype=float),
        np.array([s.D_mm for s in ss], dtype=float),
        np.array([s.plane for s in ss], dtype=str).reshape(n),
        order=ts,
        source=source,
    )
    extra = {
        "pose_id": np.array([s.pose_id for s in ss], dtype=str).reshape(n),
        "timestamp": ts,
        "n_readings": np.array([s.n_readings for s in ss], dtype=np.int64),
    }
    return replace(ds, extra=extra)


def load_captured_dataset(path: str | Path) -> Dataset:
    """The samples of a session folder (or a samples CSV) as a ``Dataset``; a torn last line is ignored (the file
    is not modified, so this is safe while a capture is running)."""
    p = Path(path)
    f = p / SAMPLES_FILE if p.is_dir() else p
    if not f.exists():
        raise ValueError(f"{f}: no samples file")
    return samples_to_dataset(CsvSink(f, read_only=True).samples(), source=str(f))
