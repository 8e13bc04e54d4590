"""app/rig_service on the simulated rig (real drivers on ptys): live readings, single and planned captures into the
session store, resume by pose id, stop; RIG.toml text validation."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

import sessions as store
from app import rig_service, services
from app.state import WizardState
from drivers import RigConfigError
from robocal.kinematics import PRESETS


@pytest.fixture()
def session(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> store.Session:
    monkeypatch.setenv("ROBOCAL_DATA", str(tmp_path / "data"))
    s, _ = services.create_wizard_session(WizardState(operator="rig", robot=PRESETS["HSR-JR680"].to_dict(),
                                                      source="sim", planes_confirmed=True))
    return s


def wait(pred: object, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.05)


def test_simulated_rig_capture_resume_and_stop(session: store.Session) -> None:
    svc = rig_service.connect_sim(session, seed=0, faults=0.0)
    try:
        assert rig_service.get_rig(session) is svc and svc.can_move and svc.cfg.plane_labels == ("P1", "P2", "P3")
        lives = [svc.poll() for _ in range(4)]
        assert all(r.error == "" and r.L_mm is not None and r.q_deg is not None for r in lives)
        assert lives[-1].settled  # the robot stands still at its start pose
        poses = svc.plan(9, seed=0)
        job = svc.start_capture(session, poses[:6])
        with pytest.raises(ValueError, match="already running"):
            svc.start_capture(session, poses)
        wait(lambda: job.finished)
        assert job.captured == 6 and job.failed == 0 and store.sample_count(session) == 6
        assert store.done_pose_ids(session) == {p.pose_id for p in poses[:6]}
        job2 = svc.start_capture(session, poses)  # resume: the first six are skipped
        wait(lambda: job2.finished)
        assert job2.done_before == 6 and job2.captured == 3 and store.sample_count(session) == 9
        smp = svc.capture_here(session, "P3")
        assert smp.pose_id.startswith("P3-manual-") and store.sample_count(session) == 10
        more = svc.plan(30, seed=1)
        job3 = svc.start_capture(session, more)
        wait(lambda: job3.captured >= 1)
        job3.stop.set()
        wait(lambda: job3.finished)
        assert "stopped" in job3.summary and job3.captured < 30
        assert store.sample_count(session) == 10 + job3.captured  # nothing lost, nothing doubled
        st = services.load_state(session)
        loaded = services.load_session_data(session, st)
        assert loaded is not None and len(loaded.ds) == store.sample_count(session)
    finally:
        rig_service.disconnect(session)
    assert rig_service.get_rig(session) is None


def test_rig_toml_validation_messages() -> None:
    with pytest.raises(RigConfigError, match=r"RIG.toml: not valid TOML"):
        rig_service.parse_rig_text("[cable\nport=1")
    with pytest.raises(RigConfigError, match=r"RIG.toml: missing section \[dial\]"):
        rig_service.parse_rig_text('[cable]\ndriver="modbus"\n[joints]\ndriver="manual"\n')
    cfg = rig_service.parse_rig_text(rig_service.RIG_TEMPLATE)
    assert cfg.joints.driver == "manual" and cfg.plane_labels == ("P1",)
    text = rig_service.rig_toml_from_form("/dev/ttyUSB0", "/dev/ttyUSB1", 19200, "line", "/dev/ttyS0", "UR5",
                                          [("floor", 0.0), ("wall", 90.0)])
    cfg = rig_service.parse_rig_text(text)
    assert (cfg.cable.serial.port, cfg.dial.serial.port, cfg.joints.driver, cfg.robot) == \
        ("/dev/ttyUSB0", "/dev/ttyUSB1", "line", "UR5")
    assert cfg.cable.serial.baudrate == 19200 and cfg.plane_labels == ("floor", "wall")


def test_serial_connect_to_a_missing_port_is_a_message(session: store.Session) -> None:
    """Ports open lazily: connecting succeeds, the live reading names the missing port, a capture says why."""
    text = rig_service.rig_toml_from_form("/nonexistent/ttyUSB9", "/nonexistent/ttyUSB9", 9600, "manual")
    svc = rig_service.connect_serial(session, text)
    try:
        assert svc.manual_joints and not svc.can_move
        live = svc.poll()
        assert live.error == "DeviceDisconnected: cable: cannot open /nonexistent/ttyUSB9" and live.L_mm is None
        with pytest.raises(ValueError, match="enter the six joint values"):
            svc.capture_here(session, "P1")
        with pytest.raises(ValueError, match=r"capture failed \(unplug\): .*cannot open /nonexistent/ttyUSB9"):
            svc.capture_here(session, "P1", (0.0, -50.0, 170.0, 0.0, 50.0, 0.0))
        with pytest.raises(ValueError, match="cannot move the robot"):
            svc.start_capture(session, [])
        assert store.sample_count(session) == 0
    finally:
        rig_service.disconnect(session)


@pytest.mark.parametrize("robot_name", ["UR5", "PUMA560"])
def test_simulated_rig_uses_the_sessions_robot_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          robot_name: str) -> None:
    """Issue 12.3: the wizard's simulated rig ignored the session's robot — a UR5 session captured HSR-JR680 data and
    calibrated it against UR5 nominal values. Now the rig is make_rig(seed, robot=<the session's robot>): capture
    on it, then calibrate through the worker, as the wizard does."""
    from app import worker

    monkeypatch.setenv("ROBOCAL_DATA", str(tmp_path / "data"))
    s, _ = services.create_wizard_session(WizardState(operator="rig", robot=PRESETS[robot_name].to_dict(),
                                                      source="sim", planes_confirmed=True))
    svc = rig_service.connect_sim(s, seed=0, faults=0.0)
    try:
        assert svc.cfg.robot == robot_name and svc.sim is not None and svc.sim.nominal.name == robot_name
        assert svc.poll().error == ""
        job = svc.start_capture(s, svc.plan(36, seed=0))
        wait(lambda: job.finished, 120)
        assert job.captured == 36 and job.failed == 0, job.summary
    finally:
        rig_service.disconnect(s)
    st = services.save_fields(s, planes=tuple(services.PlaneSpec(p.label, float(p.tilt_deg or 0.0))
                                              for p in svc.cfg.planes))
    loaded = services.load_session_data(s, st)
    assert loaded is not None and len(loaded.ds) == 36
    w = worker.start_worker(s, loaded.ds, st.robot_model(), [worker.RunSpec("lm", services.build_options(st, "lm"))],
                            st.threshold_mm)
    w.join(120)
    assert w.snapshot().state == "done", w.snapshot().error
    res = store.load_result(s, "lm")
    assert res["robot"] == robot_name
    # the readings are this robot's: held-out cable lengths are predicted to the sensor noise, not metres off
    assert res["metrics"]["test"]["rmse_mm"] < 0.1 and res["metrics"]["before"]["rmse_mm"] < 5.0
