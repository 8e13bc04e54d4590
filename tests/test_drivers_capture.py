"""Settled capture (Rig), the durable CSV sink, resumable capture and the operator path, against the simulator."""

from __future__ import annotations

import itertools
import re
import time
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.base import DeviceTimeout, OutOfRangeError, Reading, SettleTimeout
from drivers.capture import (
    SAMPLE_COLUMNS,
    CsvFailureLog,
    CsvSink,
    SampleSink,
    capture_poses,
    load_captured_dataset,
)
from drivers.config import JointsConfig, build_rig
from drivers.joints import ManualJointSource, Pose
from drivers.poses import plan_poses_for_config
from drivers.rig import CaptureSettings, Rig, Sample
from drivers.sim_server import SIM_CAPTURE, SimulatedRigServer, capture_simulated_session

Q0 = (1.0, -50.0, 177.0, 0.0, 52.0, 20.0)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


class Scripted:
    """A fake device returning scripted values (or raising scripted faults); each read takes ``dt`` seconds."""

    can_move = False

    def __init__(self, name: str, values: Iterable[Any], clock: Clock, dt: float = 0.0) -> None:
        self.name = name
        self.values = iter(values)
        self.clock = clock
        self.dt = dt

    def read(self) -> Reading:
        self.clock.t += self.dt
        v = next(self.values)
        if isinstance(v, Exception):
            raise v
        return Reading(v, self.clock.t, b"")

    def move_to(self, q: Any) -> None:
        raise AssertionError("not a moving source")

    def close(self) -> None:
        pass


DT = 1 / 64  # s per reading cycle (exact in binary, so the hold test counts exactly)


def make_rig(L: Iterable[Any], D: Iterable[Any], q: Iterable[Any] | None = None, **kw: Any) -> tuple[Rig, Clock]:
    clock = Clock()
    settings = CaptureSettings(tolerance_L_mm=0.1, tolerance_D_mm=0.02, tolerance_q_deg=0.01, hold_s=4 * DT,
                               timeout_s=1.0, retries=2, backoff_s=0.25, poll_s=0.0, **kw)  # fmt: skip
    joints = Scripted("joints", q if q is not None else itertools.repeat(Q0), clock, dt=DT)
    rig = Rig(Scripted("cable", L, clock), Scripted("dial", D, clock), joints, settings,
              cable_range_mm=(100.0, 1500.0), dial_stroke_mm=(0.5, 12.0), clock=clock, sleep=clock.sleep,
              parallel=False)  # fmt: skip
    return rig, clock


def test_settle_waits_for_a_stable_run_and_averages_it() -> None:
    wander = [600.0, 601.0, 599.5, 600.7, 600.2]
    settled = [600.00, 600.04, 599.98, 600.02, 600.01, 600.03, 599.99, 600.0]
    rig, clock = make_rig(wander + settled + [650.0] * 50, itertools.repeat(6.0))
    s = rig.capture("P1", "P1-001")
    # the sample is the mean of the stable run only (hold = 4 reading intervals: 5 readings)
    assert s.n_readings == 5
    assert s.L_mm == pytest.approx(np.mean(settled[:5]), abs=1e-12)
    assert s.D_mm == 6.0 and s.q_deg == Q0 and s.pose_id == "P1-001" and s.plane == "P1"
    assert clock.t == 10 * DT


def test_settle_timeout_message() -> None:
    rig, _ = make_rig(itertools.cycle([600.0, 600.5]), itertools.repeat(6.0))
    with pytest.raises(SettleTimeout, match=r"readings did not settle at pose X within 1 s \(spread L 0.500 mm, D 0.000 mm, joints 0.0000°; "
                       r"tolerance L 0.1 mm, D 0.02 mm, joints 0.01°, hold 0.0625 s\)"):
        rig.capture("P1", "X")


def test_target_not_reached_message() -> None:
    rig, _ = make_rig(itertools.repeat(600.0), itertools.repeat(6.0))
    target = list(Q0)
    target[2] += 0.2
    with pytest.raises(SettleTimeout, match=r"robot did not reach the pose at pose X within 1 s \(max joint error 0.200° > 0.05°\)"):
        rig.capture("P1", "X", target_q=target)


@pytest.mark.parametrize(
    "L,D,msg",
    [
        (1600.0, 6.0, r"cable: reading 1600.000 mm is outside the range \[100, 1500\] mm"),
        (600.0, 0.0, r"dial: reading 0.000 mm is outside the stroke \[0.5, 12\] mm \(no contact with the plane\?\)"),
        (600.0, 12.5, r"dial: reading 12.500 mm is outside the stroke \[0.5, 12\] mm \(pressed beyond the stroke\)"),
    ],
)
def test_out_of_range_rejected_with_clear_message(L: float, D: float, msg: str) -> None:
    rig, _ = make_rig(itertools.repeat(L), itertools.repeat(D))
    with pytest.raises(OutOfRangeError, match=msg):
        rig.capture("P1")


def test_faults_retried_with_backoff_then_given_up() -> None:
    t = DeviceTimeout("cable: no answer")
    rig, clock = make_rig(itertools.chain([t, t, 600.0], itertools.repeat(600.0)), itertools.repeat(6.0))
    s = rig.capture("P1")
    assert s.faults == 2 and rig.fault_counts["timeout"] == 2
    rig, clock = make_rig(itertools.repeat(t), itertools.repeat(6.0))
    with pytest.raises(DeviceTimeout):
        rig.capture("P1")
    assert rig.fault_counts["timeout"] == 3  # retries=2: the third consecutive fault is final
    assert clock.t == 3 * DT + 0.25 + 0.5  # 3 reads + backoff 0.25, 0.5


def _sample(pid: str, plane: str = "P1") -> Sample:
    return Sample(pid, plane, Q0, 600.123456789, 6.5, 1.7e9 + 0.123456, "test", 5, 0)


def test_csv_sink_is_durable_and_tolerates_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "s" / "samples.csv"
    sink = CsvSink(path)
    assert isinstance(sink, SampleSink)
    sink.append(_sample("a"))
    sink.append(_sample("b"))
    with pytest.raises(ValueError, match=r"pose 'a' is already captured"):
        sink.append(_sample("a"))
    sink.close()
    with path.open("ab") as fh:
        fh.write(b"c,P1,1.0,2.0")  # a crash in the middle of a line
    ro = CsvSink(path, read_only=True)
    assert [s.pose_id for s in ro.samples()] == ["a", "b"]
    assert path.read_bytes().endswith(b"2.0")  # read-only does not touch the file
    sink = CsvSink(path)
    assert sink.repaired_bytes == len(b"c,P1,1.0,2.0")
    assert sink.done_pose_ids() == {"a", "b"}
    sink.append(_sample("c"))
    sink.close()
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(SAMPLE_COLUMNS) and len(lines) == 4
    got = CsvSink(path, read_only=True).samples()
    assert got[0] == _sample("a")  # floats round-trip exactly
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    with pytest.raises(ValueError, match=r"bad.csv: unexpected header 'x,y', expected 'pose_id,plane,q1"):
        CsvSink(tmp_path / "bad.csv")


def test_captured_session_matches_hidden_truth(tmp_path: Path) -> None:
    """60 poses captured through the real drivers; the samples agree with rig.true_readings within the noise."""
    # no faults, so no wander to wait out: a 20 ms hold instead of the simulated rig's 80 ms (8.5 → ~4 s); every
    # sample is still the mean of a settled run of at least two readings
    sess = capture_simulated_session(tmp_path / "session", n_poses=60, seed=11, repeatability_deg=0.0,
                                     capture=replace(SIM_CAPTURE, hold_s=0.02))
    ds = sess.dataset
    assert len(ds) == 60 and sess.report.captured == 60 and not sess.report.failed
    assert ds.planes == ("P1", "P2", "P3") and all(int((ds.plane == p).sum()) == 20 for p in ds.planes)
    assert sorted(ds.extra["pose_id"]) == sorted(p.pose_id for p in sess.poses)
    planned = np.array([p.q_deg for p in sess.poses])
    order = [list(ds.extra["pose_id"]).index(p.pose_id) for p in sess.poses]
    assert np.max(np.abs(ds.q_deg[order] - planned)) < 0.01  # the robot was moved to the planned poses
    assert np.all(np.diff(ds.order) > 0)  # recording order
    L, D = sess.rig.true_readings(ds.q_deg, ds.plane)
    rL, rD = ds.L_mm - L, ds.D_mm - D
    assert np.sqrt(np.mean(rL**2)) < 0.03 and np.max(np.abs(rL)) < 0.1  # sigma_L 0.02 per reading
    assert np.sqrt(np.mean(rD**2)) < 0.008 and np.max(np.abs(rD)) < 0.03  # sigma_D 0.005
    assert abs(np.mean(rL)) < 0.01
    # the errors are really there: the nominal model predicts the readings much worse than the truth
    from robocal.sim import SimRig

    nominal = SimRig(sess.rig.nominal, sess.rig.nominal, sess.rig.planes, sess.rig.anchors)
    Ln, Dn = nominal.true_readings(ds.q_deg, ds.plane)
    assert np.sqrt(np.mean((ds.D_mm - Dn) ** 2)) > 10 * np.sqrt(np.mean(rD**2))


def test_resume_in_process(tmp_path: Path) -> None:
    with SimulatedRigServer(seed=12, repeatability_deg=0.0) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 9)
        rig = build_rig(srv.config)
        try:
            sink = CsvSink(tmp_path / "samples.csv")
            r1 = capture_poses(rig, poses[:4], sink, progress=False, log=lambda m: None)
            sink.close()
            sink = CsvSink(tmp_path / "samples.csv")
            r2 = capture_poses(rig, poses, sink, progress=False, log=lambda m: None)
            sink.close()
        finally:
            rig.close()
    assert (r1.captured, r2.already_done, r2.captured, r2.remaining) == (4, 4, 5, 0)
    ids = [s.pose_id for s in CsvSink(tmp_path / "samples.csv", read_only=True).samples()]
    assert ids == [p.pose_id for p in poses]


def test_manual_joints_operator_path(tmp_path: Path) -> None:
    """Manual joint entry: the operator moves the robot (here: the simulator) and types or confirms the joints."""
    with SimulatedRigServer(seed=13, repeatability_deg=0.0) as srv:
        assert srv.config is not None
        cfg = replace(srv.config, joints=JointsConfig("manual"))
        poses = plan_poses_for_config(cfg, 3)
        rig = build_rig(cfg)
        assert isinstance(rig.joints, ManualJointSource) and not rig.joints.can_move
        asked: list[str] = []
        by_id = {p.pose_id: p for p in poses}

        def operator(msg: str) -> str:
            asked.append(msg)
            pose = by_id[re.search(r"pose (\S+) \(", msg).group(1)]  # type: ignore[union-attr]
            if len(asked) == 2:
                return "skip"
            srv.physics.move_to(pose.q_deg)
            if len(asked) == 3:
                return "1 2 3"  # a typo: asked again
            if len(asked) == 4:
                return " ".join(f"{v:.4f}" for v in pose.q_deg)
            return ""  # Enter: at the planned pose

        sink, fails = CsvSink(tmp_path / "samples.csv"), CsvFailureLog(tmp_path / "failures.csv")
        try:
            report = capture_poses(rig, poses, sink, fails, prompt=operator, progress=False, log=lambda m: None)
        finally:
            rig.close()
            sink.close()
            fails.close()
    assert "Move the robot to pose P1-001 (plane P1" in asked[0]
    assert len(asked) == 4 and "P2-001" in asked[1] and "P3-001" in asked[2] and "P3-001" in asked[3]
    assert report.captured == 2 and [f.kind for f in report.failed] == ["skipped"]
    ds = load_captured_dataset(tmp_path)
    assert list(ds.extra["pose_id"]) == [poses[0].pose_id, poses[2].pose_id]
    assert np.allclose(ds.q_deg[1], poses[2].q_deg, atol=1e-4)  # the typed values
    L, D = srv.rig.true_readings(ds.q_deg, ds.plane)
    assert np.max(np.abs(ds.L_mm - L)) < 0.1 and np.max(np.abs(ds.D_mm - D)) < 0.03


def test_closed_stdin_stops_cleanly(tmp_path: Path) -> None:
    from drivers.base import CaptureAborted

    rig, _ = make_rig(itertools.repeat(600.0), itertools.repeat(6.0))
    rig.joints = ManualJointSource()

    def eof(msg: str) -> str:
        raise CaptureAborted("stdin closed: capture stopped (run again to resume)")

    sink = CsvSink(tmp_path / "samples.csv")
    report = capture_poses(rig, [Pose("a", "P1", Q0)], sink, prompt=eof, progress=False, log=lambda m: None)
    assert report.aborted and report.captured == 0 and report.remaining == 1
    assert "stopped: run again to resume" in report.summary()


def test_a_stop_during_the_write_still_counts_the_written_sample(tmp_path: Path) -> None:
    """SIGTERM/Ctrl-C landing while a sample is being written (the fsync can take a while on a loaded disk) used to
    abort after the write and before the count: "1 captured ... 29 remaining" with 2 samples on disk (seen in
    test_capture_stops_cleanly_on_sigterm under load). The report counts every sample on disk."""
    import os
    import signal

    class StoppedWhileWriting(CsvSink):
        def append(self, sample: Sample) -> None:
            super().append(sample)
            if len(self.done_pose_ids()) == 2:
                os.kill(os.getpid(), signal.SIGINT)  # the operator's Ctrl-C, delivered as the write returns
                time.sleep(0.05)

    with SimulatedRigServer(seed=12, repeatability_deg=0.0) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 5)
        rig = build_rig(srv.config)
        sink = StoppedWhileWriting(tmp_path / "samples.csv")
        old = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in the CLI (xdist workers ignore it)
        try:
            report = capture_poses(rig, poses, sink, progress=False, log=lambda m: None)
        finally:
            signal.signal(signal.SIGINT, old)
            rig.close()
            sink.close()
    on_disk = CsvSink(tmp_path / "samples.csv", read_only=True).samples()
    assert report.aborted and len(on_disk) == 2
    assert (report.captured, report.remaining) == (2, 3), report.summary()
