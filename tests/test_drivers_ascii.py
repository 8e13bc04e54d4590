"""ASCII line drivers (indicator request/stream, robot controller) over ptys; manual and pendant-CSV joints."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers.ascii import AsciiLineSensor, LineJointController
from drivers.base import DeviceError, GarbageError
from drivers.capture import CsvSink, capture_poses, load_captured_dataset
from drivers.config import JointsConfig, build_rig
from drivers.joints import CsvJointSource, ManualJointSource, Pose, read_poses, write_poses
from drivers.poses import plan_poses_for_config
from drivers.sim_server import SimulatedRigServer
from robocal.sim import make_rig


@pytest.mark.parametrize("protocol", ["ascii", "ascii-stream"])
def test_ascii_indicator_reads_truth(protocol: str) -> None:
    truth = make_rig(0, sigma_L_mm=0.0, sigma_D_mm=0.0, sigma_q_deg=0.0)
    with SimulatedRigServer(seed=0, rig=truth, dial_protocol=protocol) as srv:
        assert srv.config is not None
        assert srv.config.dial.request == ("?" if protocol == "ascii" else "")
        _, D_true = srv.physics.readings()
        rig = build_rig(srv.config)
        try:
            values = [rig.dial.read() for _ in range(5)]
        finally:
            rig.close()
        port = srv.config.dial.serial
        scaled = AsciiLineSensor("dial", port, srv.config.dial.request, srv.config.dial.regex, scale=2.0, offset=1.0)
        wrong = AsciiLineSensor("dial", port, srv.config.dial.request, r"B(\d+)")
        try:
            assert scaled.read().value == pytest.approx(2 * D_true + 1, abs=2e-4)
            scaled.close()
            with pytest.raises(GarbageError, match=r"dial: answer b'01A\+\d{4}\.\d{4}' does not match 'B\(\\\\d\+\)'"):
                wrong.read()
        finally:
            scaled.close()
            wrong.close()
    for r in values:
        assert r.value == pytest.approx(D_true, abs=1e-4)
        assert r.raw.startswith(b"01A+")


def test_capture_with_ascii_stream_dial(tmp_path: Path) -> None:
    with SimulatedRigServer(seed=1, dial_protocol="ascii-stream", repeatability_deg=0.0) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 4)
        rig = build_rig(srv.config)
        sink = CsvSink(tmp_path / "samples.csv")
        try:
            report = capture_poses(rig, poses, sink, progress=False, log=lambda m: None)
        finally:
            rig.close()
            sink.close()
    assert report.captured == 4
    ds = load_captured_dataset(tmp_path)
    _, D = srv.rig.true_readings(ds.q_deg, ds.plane)
    assert np.max(np.abs(ds.D_mm - D)) < 0.03


def test_line_controller_move_and_read() -> None:
    with SimulatedRigServer(seed=2, move_time_s=0.6, repeatability_deg=0.0) as srv:
        assert srv.config is not None and srv.config.joints.serial is not None
        ser = srv.config.joints.serial
        ctl = LineJointController("robot", ser, answer_regex=r"(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)")
        fixed = LineJointController("robot", ser, move_command="")
        try:
            target = (5.0, -45.0, 170.0, 10.0, 40.0, 30.0)
            ctl.move_to(target)
            mid = np.array(ctl.read().value)
            time.sleep(0.7)
            end = ctl.read()
            assert np.allclose(end.value, target, atol=1e-4)
            assert not np.allclose(mid, target, atol=1e-3)  # it moved over time, not instantly
            assert end.raw == " ".join(f"{v:.4f}" for v in target).encode()
            with pytest.raises(ValueError, match=r"robot: move target: expected 6 numbers, got 3"):
                ctl.move_to([1, 2, 3])
            ctl.close()
            assert not fixed.can_move
            with pytest.raises(DeviceError, match="robot: this controller does not accept move commands"):
                fixed.move_to(target)
            assert np.allclose(fixed.read().value, target, atol=1e-4)
            fixed.close()
            odd = LineJointController("robot", ser, get_command="where")
            with pytest.raises(DeviceError, match="robot: ERR unknown command"):
                odd.read()
            odd.close()
        finally:
            ctl.close()
            fixed.close()


def test_manual_joint_source() -> None:
    j = ManualJointSource()
    with pytest.raises(DeviceError, match="joints: no joint values entered yet"):
        j.read()
    with pytest.raises(ValueError, match=r"joints: entered values: expected 6 numbers, got 5"):
        j.set([1, 2, 3, 4, 5])
    with pytest.raises(ValueError, match=r"values must be finite"):
        j.set([1, 2, 3, 4, 5, float("nan")])
    j.set([1, 2, 3, 4, 5, 6])
    assert j.read().value == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    with pytest.raises(DeviceError, match="cannot move the robot"):
        j.move_to([0] * 6)


def test_pose_csv_round_trip_and_errors(tmp_path: Path) -> None:
    poses = [Pose("a", "P1", (1.0, 2.0, 3.0, 4.0, 5.0, 6.123456)), Pose("b", "P2", (0.0,) * 6)]
    write_poses(tmp_path / "p.csv", poses)
    assert (tmp_path / "p.csv").read_text().splitlines()[0] == "q1,q2,q3,q4,q5,q6,plane,pose_id"
    assert read_poses(tmp_path / "p.csv") == poses
    cases = {
        "q1,q2,q3,q4,q5,plane,pose_id\n": r"missing column 'q6' \(header: q1, q2, q3, q4, q5, plane, pose_id\)",
        "q1,q2,q3,q4,q5,q6,pose_id\n1,2,3,4,5,6,a\n": "missing column 'plane'",
        "q1,q2,q3,q4,q5,q6,plane,pose_id\n1,2,x,4,5,6,P1,a\n": r"row 1: column 'q3' is not a number: 'x'",
        "q1,q2,q3,q4,q5,q6,plane,pose_id\n1,2,3,4,5,6,P1,a\n1,2,3,4,5,6,P1,a\n":
            r"row 2: duplicate pose_id 'a' \(first at row 1\)",
        "q1,q2,q3,q4,q5,q6,plane,pose_id\n1,2,3,4,5,6,,a\n": "row 1: empty plane",
    }  # fmt: skip
    for text, msg in cases.items():
        (tmp_path / "bad.csv").write_text(text)
        with pytest.raises(ValueError, match=msg):
            read_poses(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match=r"nope.csv: file not found"):
        read_poses(tmp_path / "nope.csv")


def test_capture_with_pendant_csv(tmp_path: Path) -> None:
    """Joint values from a pendant export; the operator moves the robot (here: the simulator) and presses Enter."""
    with SimulatedRigServer(seed=3, repeatability_deg=0.0) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 3)
        pendant = tmp_path / "pendant.csv"
        write_poses(pendant, poses)
        cfg = replace(srv.config, joints=JointsConfig("csv", path=str(pendant)))
        rig = build_rig(cfg)
        assert isinstance(rig.joints, CsvJointSource)
        by_id = {p.pose_id: p for p in poses}
        asked: list[str] = []

        def operator(msg: str) -> str:
            asked.append(msg)
            pid = msg.split("pose ", 1)[1].split(" ", 1)[0]
            srv.physics.move_to(by_id[pid].q_deg)
            time.sleep(srv.move_time_s + 0.02)
            return ""

        sink = CsvSink(tmp_path / "samples.csv")
        try:
            report = capture_poses(rig, poses, sink, prompt=operator, progress=False, log=lambda m: None)
            with pytest.raises(ValueError, match=r"pendant.csv: no joint values for pose\(s\) zz"):
                capture_poses(rig, [Pose("zz", "P1", poses[0].q_deg)], sink, prompt=operator, progress=False)
        finally:
            rig.close()
            sink.close()
    assert report.captured == 3 and len(asked) == 3 and asked[0].endswith("then press Enter ('skip': skip it): ")
    ds = load_captured_dataset(tmp_path)
    L, D = srv.rig.true_readings(ds.q_deg, ds.plane)
    assert np.max(np.abs(ds.L_mm - L)) < 0.1 and np.max(np.abs(ds.D_mm - D)) < 0.03
