"""The drivers CLI as subprocesses: rig simulate (clean stop), devices, rig poses, capture, kill -9 and resume."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from procutil import StartedModule, run_module, start_module, wait_for

from drivers.capture import CsvSink, load_captured_dataset
from drivers.joints import read_poses
from drivers.sim_server import SIM_CAPTURE, SimulatedRigServer

REPO = Path(__file__).resolve().parents[1]


def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return run_module("drivers.cli", *args, cwd=REPO, timeout=timeout)


def popen(*args: str) -> StartedModule:
    """``python -m drivers.cli ARGS`` running beside the test (forked from tests/cli_forkserver.py), used like a
    ``subprocess.Popen``."""
    return start_module("drivers.cli", *args, cwd=REPO)


def data_lines(path: Path) -> int:
    return max(0, path.read_bytes().count(b"\n") - 1) if path.exists() else 0


def stop(sim: StartedModule, sig: int = signal.SIGTERM) -> str:
    """Signal the ``rig simulate`` process (SIGTERM, or SIGINT as Ctrl-C); it exits 0 (a clean stop); its stderr."""
    sim.send_signal(sig)
    try:
        _, err = sim.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        sim.kill()
        raise
    assert sim.returncode == 0, err
    return err


def test_simulate_read_plan_capture_and_clean_stop(tmp_path: Path) -> None:
    cfg = tmp_path / "RIG.toml"
    devdir = tmp_path / "dev"
    sim = popen("rig", "simulate", "--seed", "7", "--repeatability", "0", "--config-out", str(cfg), "--dir", str(devdir))
    try:
        wait_for(cfg.exists, 30, "RIG.toml from rig simulate")
        r = cli("devices", "read", "--rig", str(cfg))
        assert r.returncode == 0, r.stdout + r.stderr
        out = r.stdout.splitlines()
        assert out[0].startswith(f"cable (modbus {devdir / 'cable'}): ") and " mm  raw 01 03 04 " in out[0]
        assert out[1].startswith(f"dial (modbus {devdir / 'dial'}): ") and " raw 02 04 04 " in out[1]
        assert out[2].startswith(f"joints (line {devdir / 'robot'}): ")
        poses = tmp_path / "POSES.csv"
        r = cli("rig", "poses", "--config", str(cfg), "--n", "7", "--out", str(poses))
        assert r.returncode == 0, r.stderr
        assert "7 poses written" in r.stderr and "P1: 3, P2: 2, P3: 2" in r.stderr
        with poses.open() as fh:
            assert next(csv.reader(fh)) == ["q1", "q2", "q3", "q4", "q5", "q6", "plane", "pose_id"]
        r = cli("capture", "--rig", str(cfg), "--poses", str(poses), "--session-dir", str(tmp_path / "s"))
        assert r.returncode == 0, r.stderr
        assert "7 captured, 0 already done, 0 failed, 0 remaining of 7 poses" in r.stderr
        assert "pose/s" in r.stderr or "7/7" in r.stderr  # tqdm progress bar on stderr
        r = cli("capture", "--rig", str(cfg), "--poses", str(poses), "--session-dir", str(tmp_path / "s"))
        assert r.returncode == 0 and "0 captured, 7 already done" in r.stderr
        ds = load_captured_dataset(tmp_path / "s")
        from robocal.sim import make_rig

        L, D = make_rig(7).true_readings(ds.q_deg, ds.plane)
        assert np.max(np.abs(ds.L_mm - L)) < 0.1 and np.max(np.abs(ds.D_mm - D)) < 0.03
    finally:
        err = stop(sim)
    assert "simulated rig stopped" in err
    assert not (devdir / "cable").exists() and not (devdir / "robot").exists()


def test_simulate_a_ur5_rig(tmp_path: Path) -> None:
    """``rig simulate --robot UR5``: RIG.toml names the UR5, the arm starts at the centre of the UR5's work zone
    (not at the HSR-JR680's HSR-P pose), and the captured readings are those of the UR5 rig make_rig(7, UR5)."""
    from robocal.kinematics import PRESETS
    from robocal.sim import HSRP_SEED_Q, make_rig, work_zone

    ur5 = PRESETS["UR5"]
    cfg = tmp_path / "RIG.toml"
    sim = popen("rig", "simulate", "--robot", "ur5", "--seed", "7", "--repeatability", "0", "--config-out", str(cfg))
    try:
        wait_for(cfg.exists, 30, "RIG.toml from rig simulate")
        from drivers.config import load_rig_config

        assert load_rig_config(cfg).robot == "UR5"
        r = cli("devices", "read", "--rig", str(cfg))
        assert r.returncode == 0, r.stdout + r.stderr
        joints = r.stdout.splitlines()[2]
        q0 = np.array([float(v) for v in joints.split(": ", 1)[1].split(" deg")[0].split()])
        seed_q = work_zone(ur5).seed_q
        assert np.allclose(q0, seed_q, atol=1e-4) and not np.allclose(q0, HSRP_SEED_Q, atol=1.0)
        poses = tmp_path / "POSES.csv"
        assert cli("rig", "poses", "--config", str(cfg), "--n", "6", "--out", str(poses)).returncode == 0
        r = cli("capture", "--rig", str(cfg), "--poses", str(poses), "--session-dir", str(tmp_path / "s"),
                "--no-progress")  # fmt: skip
        assert r.returncode == 0, r.stderr
        ds = load_captured_dataset(tmp_path / "s")
        L, D = make_rig(7, robot=ur5).true_readings(ds.q_deg, ds.plane)
        assert len(ds) == 6 and np.max(np.abs(ds.L_mm - L)) < 0.1 and np.max(np.abs(ds.D_mm - D)) < 0.03
        L_hsr, _ = make_rig(7).true_readings(ds.q_deg, ds.plane)
        assert np.min(np.abs(ds.L_mm - L_hsr)) > 10.0  # not the HSR-JR680 rig
    finally:
        err = stop(sim)
    assert "simulated rig (UR5, seed 7" in err


def test_simulated_rig_of_a_robot_file(tmp_path: Path) -> None:
    """A robot JSON file: the rig is built on it and RIG.toml gives the file's path (get_robot finds it again)."""
    from robocal.kinematics import PRESETS, get_robot, save_robot

    path = tmp_path / "my_ur5.json"
    save_robot(replace(PRESETS["UR5"], name="my UR5"), path)
    srv = SimulatedRigServer(seed=3, robot=path)
    cfg = srv.build_config(tmp_path)  # the config only, no ptys
    assert cfg.robot == str(path.resolve()) and srv.rig.nominal.name == "my UR5"
    assert np.array_equal(get_robot(cfg.robot).params, PRESETS["UR5"].params)
    assert SimulatedRigServer(seed=3).build_config(tmp_path).robot == "HSR-JR680"  # the default robot
    with pytest.raises(ValueError, match="either the rig or its robot"):
        SimulatedRigServer(rig=srv.rig, robot="UR5")


def test_kill_9_mid_capture_then_resume(tmp_path: Path) -> None:
    with SimulatedRigServer(seed=8, move_time_s=0.1) as srv:
        assert srv.config_path is not None
        poses = tmp_path / "POSES.csv"
        r = cli("rig", "poses", "--config", str(srv.config_path), "--n", "24", "--out", str(poses))
        assert r.returncode == 0, r.stderr
        session = tmp_path / "session"
        samples = session / "samples.csv"
        args = ("capture", "--rig", str(srv.config_path), "--poses", str(poses), "--session-dir", str(session),
                "--no-progress")  # fmt: skip
        p = popen(*args)
        try:
            wait_for(lambda: data_lines(samples) >= 6, 60, "6 samples before the kill")
        finally:
            p.send_signal(signal.SIGKILL)
            p.communicate(timeout=10)
        assert p.returncode == -signal.SIGKILL
        n_before = data_lines(samples)
        assert 6 <= n_before < 24
        with samples.open("ab") as fh:  # as if the power failed in the middle of writing the next line
            fh.write(b"P9-999,P1,1.0,2.")
            fh.flush()
            os.fsync(fh.fileno())
        r = cli(*args)
        assert r.returncode == 0, r.stderr
        assert "dropped a torn last line (16 bytes)" in r.stderr
        assert f"{24 - n_before} captured, {n_before} already done, 0 failed, 0 remaining of 24 poses" in r.stderr
    got = [s.pose_id for s in CsvSink(samples, read_only=True).samples()]
    assert got == [p.pose_id for p in read_poses(poses)]  # nothing lost, nothing duplicated, in order
    assert data_lines(samples) == 24


def test_capture_with_faults_accounts_for_every_pose(tmp_path: Path) -> None:
    # real time, scaled down like tests/test_drivers_faults.py's capture with all faults
    with SimulatedRigServer(seed=9, faults=0.15, timeout_s=0.05, unplug_s=0.1,
                            capture=replace(SIM_CAPTURE, backoff_s=0.02)) as srv:
        assert srv.config_path is not None
        poses = tmp_path / "POSES.csv"
        assert cli("rig", "poses", "--config", str(srv.config_path), "--n", "9", "--out", str(poses)).returncode == 0
        r = cli("capture", "--rig", str(srv.config_path), "--poses", str(poses), "--session-dir", str(tmp_path / "s"),
                "--no-progress", timeout=120)  # fmt: skip
    assert r.returncode in (0, 3), r.stderr
    assert "faults retried: " in r.stderr and "faults retried: none" not in r.stderr
    captured = {s.pose_id for s in CsvSink(tmp_path / "s" / "samples.csv", read_only=True).samples()}
    with (tmp_path / "s" / "failures.csv").open() as fh:
        failed = {row["pose_id"] for row in csv.DictReader(fh)}
    assert captured | failed == {p.pose_id for p in read_poses(poses)}
    assert (r.returncode == 3) == bool(failed)


def test_devices_list_runs() -> None:
    r = cli("devices", "list")
    assert r.returncode == 0
    assert r.stdout.strip()  # either ports (device, description, hwid) or "no serial ports found"


@pytest.mark.parametrize(
    "toml,msg",
    [
        ("[cable]\ndriver='modbus'\n", "missing section [dial]"),
        ("[cable]\n[dial]\n[joints]\n[foo]\n", "unknown section [foo] (allowed: rig, cable, dial, joints, capture, "
                                               "planes, simulation)"),  # fmt: skip
    ],
)
def test_config_errors_exit_2_with_message(tmp_path: Path, toml: str, msg: str) -> None:
    cfg = tmp_path / "RIG.toml"
    cfg.write_text(toml)
    r = cli("devices", "read", "--rig", str(cfg))
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {cfg}: {msg}"


def test_capture_rejects_poses_on_unknown_planes(tmp_path: Path) -> None:
    with SimulatedRigServer(seed=10) as srv:
        poses = tmp_path / "POSES.csv"
        poses.write_text("q1,q2,q3,q4,q5,q6,plane,pose_id\n1,-50,177,0,52,20,P7,x\n")
        r = cli("capture", "--rig", str(srv.config_path), "--poses", str(poses), "--session-dir", str(tmp_path / "s"))
    assert r.returncode == 2
    assert f"error: {poses}: plane(s) P7 not in {srv.config_path} (P1, P2, P3)" in r.stderr


def test_simulate_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    cfg = tmp_path / "RIG.toml"
    sim = popen("rig", "simulate", "--faults", "0.05", "--config-out", str(cfg))
    try:
        wait_for(cfg.exists, 30, "RIG.toml from rig simulate")
        devdir = Path(load_port(cfg)).parent
        assert devdir.exists()
    finally:
        err = stop(sim, signal.SIGINT)
    assert "faults 0.05" in err and "simulated rig stopped" in err
    assert not devdir.exists()  # the temporary device folder is removed


def load_port(cfg: Path) -> str:
    from drivers.config import load_rig_config

    return load_rig_config(cfg).cable.serial.port


def test_capture_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    with SimulatedRigServer(seed=14, move_time_s=0.1) as srv:
        assert srv.config_path is not None
        poses = tmp_path / "POSES.csv"
        assert cli("rig", "poses", "--config", str(srv.config_path), "--n", "30", "--out", str(poses)).returncode == 0
        samples = tmp_path / "s" / "samples.csv"
        p = popen("capture", "--rig", str(srv.config_path), "--poses", str(poses), "--session-dir", str(tmp_path / "s"))
        try:
            wait_for(lambda: data_lines(samples) >= 2, 60, "2 samples")
        finally:
            p.send_signal(signal.SIGTERM)
            _, err = p.communicate(timeout=20)
    assert p.returncode == 130, err
    assert "capture stopped: interrupted" in err and "(stopped: run again to resume)" in err
    n = data_lines(samples)
    assert f"{n} captured, 0 already done, 0 failed, {30 - n} remaining of 30 poses" in err
