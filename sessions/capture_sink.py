"""A capture sink that writes into a session (samples.csv through the store, each sample live in Rerun).

It satisfies the drivers' ``SampleSink`` protocol structurally (``done_pose_ids``, ``append``, ``close``,
``repaired_bytes``), so sessions/ does not import drivers/.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from robocal.kinematics import RobotModel, fk_jacobian, get_robot

from . import store
from .recorder import Recorder, get_recorder


class SessionSink:
    """Append captured samples to the session at ``session_dir`` (created if absent)."""

    def __init__(self, session_dir: str | Path, robot: RobotModel | str | None = None, record: bool = True) -> None:
        model = get_robot(robot) if robot is not None else None
        self.session = store.session_at(session_dir, create=True, robot=model)
        info = store.resume_session(self.session)
        self.repaired_bytes = 0
        if info.repaired is not None:
            self.repaired_bytes = 1
            warnings.warn(f"{self.session.samples_path}: {info.repaired.message}", stacklevel=2)
        store.set_status(self.session, "capturing")
        self.robot = model
        self._done = set(info.pose_ids)
        self.recorder: Recorder | None = get_recorder(self.session) if record else None

    def done_pose_ids(self) -> set[str]:
        return set(self._done)

    def append(self, sample: Any) -> None:
        """Store one settled sample (fsynced), then log it; a recorder problem never loses the sample."""
        idx = store.append_sample(self.session, sample.q_deg, sample.L_mm, sample.D_mm, sample.plane,
                                  timestamp=sample.timestamp, source=sample.source, pose_id=sample.pose_id)
        self._done.add(sample.pose_id)
        if self.recorder is not None and self.recorder.enabled:
            tcp = fk_jacobian(self.robot, [sample.q_deg])[0][0] if self.robot is not None else None
            self.recorder.log_sample(idx, sample.q_deg, sample.L_mm, sample.D_mm, sample.plane, tcp=tcp,
                                     timestamp=sample.timestamp)

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.flush()


def session_sink_factory(session_dir: str | Path, robot: str | None = None) -> tuple[SessionSink, Path]:
    """(sink, failures.csv path) for ``robocal capture --session-dir``."""
    sink = SessionSink(session_dir, robot=robot)
    return sink, sink.session.path / "failures.csv"
