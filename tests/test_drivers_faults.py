"""Every fault kind of the simulator, seen through the real drivers over ptys, and the capture surviving them."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from drivers.base import CrcError, DeviceDisconnected, DeviceFault, DeviceTimeout, GarbageError
from drivers.capture import CsvFailureLog, CsvSink, capture_poses, load_captured_dataset
from drivers.config import build_rig
from drivers.poses import plan_poses_for_config
from drivers.rig import Rig
from drivers.sim_server import SIM_CAPTURE, SimulatedRigServer

T = TypeVar("T")


def _rig(srv: SimulatedRigServer) -> Rig:
    assert srv.config is not None
    return build_rig(srv.config)


def _read_until_ok(read, deadline_s: float = 30.0):  # type: ignore[no-untyped-def]
    """(the first good reading, the faults before it); ``deadline_s`` is a hang guard, not a measure."""
    t_end = time.monotonic() + deadline_s
    errors: list[DeviceFault] = []
    while time.monotonic() < t_end:
        try:
            return read(), errors
        except DeviceFault as exc:
            errors.append(exc)
            time.sleep(0.02)
    raise AssertionError(f"device did not recover within {deadline_s} s: {errors[-3:]}")


def _without_hang(call: Callable[[], T], guard_s: float = 30.0) -> T:
    """``call()`` in a daemon thread; a hang (no return within ``guard_s``, far beyond any driver timeout here)
    fails the test instead of blocking the suite. What it returned or raised is passed on."""
    out: list[T] = []
    err: list[BaseException] = []

    def run() -> None:
        try:
            out.append(call())
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            err.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(guard_s)
    assert not t.is_alive(), f"hung: no return within {guard_s} s"
    if err:
        raise err[0]
    return out[0]


@pytest.mark.parametrize(
    "kind,exc_type,pattern",
    [
        ("timeout", DeviceTimeout, r"no answer from device \d within 0.1 s"),
        ("crc", CrcError, r"CRC error in answer"),
        ("garbage", GarbageError, r"unexpected bytes"),
    ],
)
def test_modbus_transport_faults(kind: str, exc_type: type, pattern: str) -> None:
    # the client waits out its timeout in every case (a bad frame is skipped, a good one awaited); the bad answer
    # must arrive within it, which it did not within 0.1 s once on a loaded machine (a parallel suite at load 8:
    # the CRC case failed as a timeout)
    with SimulatedRigServer(seed=2, faults=1.0, fault_kinds=[kind], timeout_s=0.1 if kind == "timeout" else 0.5) as srv:
        rig = _rig(srv)
        try:
            for dev in (rig.cable, rig.dial):
                with pytest.raises(exc_type, match=pattern):
                    dev.read()
            assert srv.injected[kind] >= 2
            srv.set_faults(0.0)
            r = rig.cable.read()  # the same client recovers once the line is clean
            assert 400 < r.value < 700
        finally:
            rig.close()


@pytest.mark.parametrize("kind,exc_type", [("timeout", DeviceTimeout), ("garbage", GarbageError)])
def test_line_protocol_faults(kind: str, exc_type: type) -> None:
    with SimulatedRigServer(seed=2, faults=1.0, fault_kinds=[kind], timeout_s=0.1, dial_protocol="ascii") as srv:
        rig = _rig(srv)
        try:
            with pytest.raises(exc_type):
                rig.joints.read()
            with pytest.raises(exc_type):
                rig.dial.read()
            with pytest.raises(exc_type):
                rig.joints.move_to([0, -50, 177, 0, 52, 20])
            srv.set_faults(0.0)
            q = rig.joints.read().value
            assert len(q) == 6
            assert 0.5 < rig.dial.read().value < 12
        finally:
            rig.close()


@pytest.mark.parametrize("device", ["cable", "dial", "joints"])
def test_unplug_and_replug(device: str) -> None:
    with SimulatedRigServer(seed=3, faults=1.0, fault_kinds=["unplug"], timeout_s=0.1, unplug_s=0.4) as srv:
        rig = _rig(srv)
        assert srv.dir is not None
        link = srv.dir / ("robot" if device == "joints" else device)
        dev = {"cable": rig.cable, "dial": rig.dial, "joints": rig.joints}[device]
        try:
            with pytest.raises(DeviceDisconnected):
                dev.read()  # the request makes the device unplug: port lost (or no answer, then lost)
            srv.set_faults(0.0)
            value, errors = _read_until_ok(dev.read)  # the same client reconnects once the port is back
            assert errors, "reads during the unplug must fail"
            assert all(isinstance(e, (DeviceDisconnected, DeviceTimeout)) for e in errors)
            assert any("cannot open" in str(e) for e in errors)
            assert link.exists() and srv.injected["unplug"] == 1
            assert value.value is not None
        finally:
            rig.close()


def test_unstable_readings_are_waited_out(tmp_path: Path) -> None:
    """Every move is followed by 0.3 s of wandering readings (±0.5 mm on L): the samples must be the settled ones."""
    # timeout_s: no timeout faults here, and the direct move below is not retried: a write descheduled past the
    # 0.2 s default of a faulty rig (a loaded machine, parallel tests) failed the test
    with SimulatedRigServer(seed=4, faults=1.0, fault_kinds=["unstable"], wander_s=0.3, repeatability_deg=0.0,
                            timeout_s=1.0) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 6)
        rig = _rig(srv)
        # a hold spanning more than one wander period (0.08 s): a window can only look stable once the wander is
        # below the tolerance (with a hold shorter than half a period a crest can look stable: see bench_capture)
        rig.settings = replace(rig.settings, hold_s=0.1)
        sink = CsvSink(tmp_path / "samples.csv")
        try:
            # the wander is real: right after arrival the readings move by much more than the tolerance
            rig.joints.move_to(poses[0].q_deg)
            time.sleep(srv.move_time_s + 0.01)
            Ls = [rig.cable.read().value for _ in range(8)]
            assert max(Ls) - min(Ls) > 0.2
            report = capture_poses(rig, poses, sink, progress=False, log=lambda m: None)
        finally:
            rig.close()
            sink.close()
        assert srv.physics.unstable_moves == len(poses) + 1
    assert report.captured == 6 and not report.failed
    ds = load_captured_dataset(tmp_path)
    L, D = srv.rig.true_readings(ds.q_deg, ds.plane)
    assert np.max(np.abs(ds.L_mm - L)) < 0.1  # a wandering value would be off by up to 0.5 mm
    assert np.max(np.abs(ds.D_mm - D)) < 0.03


def test_capture_with_all_faults_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    # real time, scaled down (timeout 0.1 → 0.05 s, unplug 0.2 → 0.1 s, backoff 0.05 → 0.02 s: 9.8 → 5.1 s): poses
    # are still both recovered and given up (seed 5: 9 captured, 3 failed); the backoff arithmetic is checked on a
    # fake clock in tests/test_drivers_capture.py
    with SimulatedRigServer(seed=5, faults=0.1, timeout_s=0.05, unplug_s=0.1, repeatability_deg=0.0,
                            capture=replace(SIM_CAPTURE, backoff_s=0.02)) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 12)
        rig = _rig(srv)
        sink, fails = CsvSink(tmp_path / "samples.csv"), CsvFailureLog(tmp_path / "failures.csv")
        try:
            report = capture_poses(rig, poses, sink, fails, progress=False, log=lambda m: None)
        finally:
            rig.close()
            sink.close()
            fails.close()
        injected = sum(srv.injected.values())
    assert injected > 0 and sum(report.fault_counts.values()) > 0
    assert report.captured > 0  # not everything given up: recovery is exercised too
    captured = [s.pose_id for s in CsvSink(tmp_path / "samples.csv", read_only=True).samples()]
    failed = [f.pose_id for f in CsvFailureLog(tmp_path / "failures.csv", read_only=True).failures()]
    assert len(captured) == len(set(captured))
    assert set(captured) | set(failed) == {p.pose_id for p in poses}
    assert not set(captured) & set(failed)
    assert report.captured == len(captured) and len(report.failed) == len(failed)
    ds = load_captured_dataset(tmp_path)
    L, D = srv.rig.true_readings(ds.q_deg, ds.plane)
    assert np.max(np.abs(ds.L_mm - L)) < 0.1 and np.max(np.abs(ds.D_mm - D)) < 0.03


def test_capture_marks_persistently_failing_pose(tmp_path: Path) -> None:
    """A dead dial (every request times out): each pose is retried then recorded as failed, not skipped."""
    with SimulatedRigServer(seed=6, timeout_s=0.05) as srv:
        assert srv.config is not None
        poses = plan_poses_for_config(srv.config, 2)
        srv.set_faults(1.0, ["timeout"])
        rig = _rig(srv)
        rig.settings = replace(rig.settings, retries=1, backoff_s=0.01)
        sink, fails = CsvSink(tmp_path / "samples.csv"), CsvFailureLog(tmp_path / "failures.csv")
        msgs: list[str] = []
        try:
            report = capture_poses(rig, poses, sink, fails, progress=False, log=msgs.append)
        finally:
            rig.close()
            sink.close()
            fails.close()
    assert report.captured == 0 and [f.pose_id for f in report.failed] == [p.pose_id for p in poses]
    rows = CsvFailureLog(tmp_path / "failures.csv", read_only=True).failures()
    assert [r.kind for r in rows] == ["timeout", "timeout"] and all(r.attempts == 2 for r in rows)
    assert "no answer" in rows[0].message
    assert any("FAILED (timeout) after 2 attempt(s)" in m for m in msgs)
    assert any("attempt 1/2 failed (timeout)" in m for m in msgs)


def test_hung_pty_reads_time_out(monkeypatch: pytest.MonkeyPatch) -> None:
    """A device that never answers (a pty nobody serves): every driver gives up within its timeout."""
    import os
    import tty

    import serial

    from drivers.ascii import AsciiLineSensor, LineJointController
    from drivers.modbus import ModbusBus, ModbusRegisterSensor
    from drivers.registers import RegisterMap
    from drivers.serialport import SerialSettings

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        settings = SerialSettings(os.ttyname(slave), baudrate=115200, timeout_s=0.2)
        bus = ModbusBus(settings)
        devices = [
            ModbusRegisterSensor("cable", bus, 1, RegisterMap()),
            AsciiLineSensor("dial", settings, request="?"),
            AsciiLineSensor("dial", settings, request=""),  # streaming device that went silent
            LineJointController("robot", settings),
        ]
        # giving up within the timeout, deterministically: one request per read (no retry loop behind the
        # driver's back: the streaming one sends none) and the timeout named is the configured one; a hang fails
        # through the guard
        writes: list[bytes] = []
        write = serial.Serial.write

        def counted(self: serial.Serial, data: bytes) -> int | None:
            writes.append(bytes(data))
            return write(self, data)

        monkeypatch.setattr(serial.Serial, "write", counted)
        for dev, n_requests in zip(devices, (1, 1, 0, 1), strict=True):
            writes.clear()
            with pytest.raises(DeviceTimeout, match=r"no answer (from device 1 )?within 0.2 s"):
                _without_hang(dev.read)
            assert len(writes) == n_requests, (dev, writes)
            dev.close()
        stream = AsciiLineSensor("dial", settings, request="")
        stream.port._port()  # opened (pyserial discards pending input on open)
        os.write(master, b"01A+0001.5")  # a partial line, then silence
        with pytest.raises(DeviceTimeout, match=r"no answer within 0.2 s \(partial b'01A\+0001.5'\)"):
            _without_hang(stream.read)
        stream.close()
    finally:
        os.close(master)
        os.close(slave)
