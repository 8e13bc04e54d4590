"""The capture sink of a session: samples.csv through the store, each sample live in Rerun (CLI and wizard).

It satisfies the drivers' ``SampleSink`` protocol structurally (``done_pose_ids``, ``append``, ``close``,
``repaired_bytes``, ``repair_message``), so sessions/ does not import drivers/. While open it holds the session's
capture lock (``.capture.lock``): a second capture into the same session — another ``robocal capture``, the
wizard, a second tab — is refused at once with one line, instead of two captures driving the rig and
interleaving their poses.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from robocal.fileio import HeldLock
from robocal.kinematics import RobotModel, fk_jacobian, get_robot

from . import store
from .recorder import Recorder, try_recorder


def capture_lock(session: store.Session) -> HeldLock:
    """Take the session's capture lock; RuntimeError naming the holder's pid when another capture has it."""
    return HeldLock(
        session.capture_lock_path,
        lambda pid: f"session {session.id!r}: another capture is writing into it (pid {pid}); "
        "wait for it to finish or stop it, then run this capture again (captured poses are skipped)",
    )


def _session_robot(session: store.Session) -> RobotModel | None:
    try:
        robot = store.read_manifest(session).get("robot")
        return RobotModel.from_dict(robot, where="manifest.json robot") if isinstance(robot, dict) else None
    except (OSError, ValueError):
        return None


class SessionSink:
    """Append captured samples to a session (``session`` or a folder, created if absent).

    ``robot`` (default: the session's) gives the TCP drawn live in the recording; ``record=False`` writes no
    Rerun recording (it is rebuilt from the files when the viewer opens). ``on_append(sample)`` runs after each
    stored sample (the wizard counts them and stops there). :meth:`close` releases the capture lock and closes
    the recorder.
    """

    def __init__(
        self,
        session: store.Session | str | Path,
        robot: RobotModel | str | None = None,
        record: bool = True,
        on_append: Callable[[Any], None] | None = None,
    ) -> None:
        model = get_robot(robot) if isinstance(robot, str) else robot
        if isinstance(session, store.Session):
            self.session = session
        else:
            self.session = store.session_at(session, create=True, robot=model)
        self._lock: HeldLock | None = capture_lock(self.session)
        self.recorder: Recorder | None = None
        try:
            info = store.resume_session(self.session, warn=False)  # the caller reports the repair in one line
            self.repaired_bytes = info.repaired_bytes
            self.repair_message = "" if info.repaired is None else info.repaired.message
            store.set_status(self.session, "capturing")
            self.robot = model if model is not None else _session_robot(self.session)
            self.on_append = on_append
            self.recorder = try_recorder(self.session) if record else None
        except BaseException:
            self.close()
            raise

    def done_pose_ids(self) -> set[str]:
        return store.done_pose_ids(self.session)

    def append(self, sample: Any) -> None:
        """Store one settled sample (fsynced), then log it; a recorder problem never loses the sample."""
        idx = store.append_sample(self.session, sample.q_deg, sample.L_mm, sample.D_mm, sample.plane,
                                  timestamp=sample.timestamp, source=sample.source, pose_id=sample.pose_id or None)
        if self.recorder is not None and self.recorder.enabled:
            tcp = fk_jacobian(self.robot, [sample.q_deg])[0][0] if self.robot is not None else None
            self.recorder.log_sample(idx, sample.q_deg, sample.L_mm, sample.D_mm, sample.plane, tcp=tcp,
                                     timestamp=sample.timestamp)
        if self.on_append is not None:
            self.on_append(sample)

    def close(self) -> None:
        """Close the recorder (writes the recording's footer) and release the capture lock; idempotent."""
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> SessionSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def session_sink_factory(session_dir: str | Path, robot: str | None = None) -> tuple[SessionSink, Path]:
    """(sink, failures.csv path) for ``robocal capture --session-dir``."""
    sink = SessionSink(session_dir, robot=robot)
    return sink, sink.session.path / "failures.csv"
