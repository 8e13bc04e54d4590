"""Issue 14, items 16-18 and 20: driver commands exit 2 on bad input, one capture per session at a time, racing
calibrations on a new session folder, the torn-line message, planned poses inside the dial stroke."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from procutil import run_module, start_module, wait_for

from drivers.sim_server import SimulatedRigServer
from robocal.io import write_csv
from robocal.sim import make_rig
from sessions import store

REPO = Path(__file__).resolve().parents[1]


def run(module: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return run_module(module, *args, timeout=timeout, cwd=REPO)


def start(*args: str):  # type: ignore[no-untyped-def]
    """``robocal ARGS`` running beside the test (a separate process, forked from tests/cli_forkserver.py)."""
    return start_module("app.cli", *args, cwd=REPO)


def count(sdir: Path) -> int:
    return store.sample_count(store.Session(sdir.name, sdir)) if (sdir / "samples.csv").exists() else 0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    with SimulatedRigServer(seed=3, dir=tmp_path_factory.mktemp("rig"), move_time_s=0.05) as srv:
        yield srv


@pytest.fixture(scope="module")
def poses(server, tmp_path_factory: pytest.TempPathFactory) -> Path:  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("poses") / "poses.csv"
    r = run("app.cli", "rig", "poses", "--config", str(server.config_path), "--n", "24", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


# ---------------------------------------------------------------------------------- item 16: exit 2, one line


def _bad_inputs(tmp: Path, cfg: Path, poses: Path) -> list[tuple[list[str], str]]:
    bad_toml = tmp / "bad.toml"
    bad_toml.write_text("[cable]\ndriver='modbus'\n")
    text = tmp / "text.csv"
    text.write_text("q1,q2,q3,q4,q5,q6,plane,pose_id\n1,2,x,4,5,6,P1,a\n")
    latin = tmp / "latin.csv"
    latin.write_bytes("q1,q2,q3,q4,q5,q6,plane,pose_id\n1,2,3,4,5,6,P\xe9,a\n".encode("latin-1"))
    s = str(tmp / "s")
    return [
        (["capture", "--rig", str(tmp / "missing.toml"), "--poses", str(poses), "--session-dir", s], "missing.toml"),
        (["capture", "--rig", str(bad_toml), "--poses", str(poses), "--session-dir", s], "missing section [dial]"),
        (["capture", "--rig", str(cfg), "--poses", str(text), "--session-dir", s], "column 'q3' is not a number"),
        (["capture", "--rig", str(cfg), "--poses", str(latin), "--session-dir", s], "latin.csv: not UTF-8 text"),
        (["capture", "--rig", str(cfg), "--poses", str(tmp / "none.csv"), "--session-dir", s], "none.csv: file not found"),
        (["rig", "poses", "--config", str(cfg), "--n", "0", "--out", str(tmp / "p.csv")], "--n must be a positive"),
        (["rig", "poses", "--config", str(bad_toml), "--n", "5", "--out", str(tmp / "p.csv")], "missing section"),
        (["devices", "read", "--rig", str(bad_toml)], "missing section [dial]"),
        (["rig", "simulate", "--faults", "2", "--config-out", str(tmp / "r.toml")], "faults must be a rate"),
        (["rig", "simulate", "--robot", "NOPE", "--config-out", str(tmp / "r.toml")], "unknown robot preset 'NOPE'"),
    ]


@pytest.mark.parametrize("module", ["drivers.cli", "app.cli"])
def test_driver_commands_exit_2_with_one_line(module: str, server, poses: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    for args, needle in _bad_inputs(tmp_path, Path(server.config_path), poses):
        r = run(module, *args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2, (args, r.stderr)
        assert len(lines) == 1 and "Traceback" not in r.stderr and needle in lines[0], (args, r.stderr)
    assert not (tmp_path / "s").exists() or count(tmp_path / "s") == 0


# --------------------------------------------------------------------------- item 17: one capture at a time


def test_a_second_capture_into_the_same_session_is_refused(server, poses: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    sdir = tmp_path / "S"
    args = ("capture", "--rig", str(server.config_path), "--poses", str(poses), "--session-dir", str(sdir),
            "--no-progress")  # fmt: skip
    first = start(*args)
    try:
        wait_for(lambda: count(sdir) >= 2, 60, "the first capture to start")
        n_at_start = count(sdir)
        second = run("app.cli", *args)
        assert n_at_start < 24, "the first capture finished before the second one started: the test proves nothing"
    finally:
        out, err = first.communicate(timeout=120)
    assert second.returncode == 2, second.stderr
    lines = [ln for ln in second.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "session 'S': another capture is writing into it (pid " in lines[0], second.stderr
    assert first.returncode == 0, err
    assert "24 captured, 0 already done, 0 failed, 0 remaining of 24 poses" in err  # the counts are the rows
    ds = store.samples_dataset(store.session_at(sdir))
    assert len(ds) == 24 and len(set(ds.extra["pose_id"].tolist())) == 24
    failures = sdir / "failures.csv"
    assert not failures.exists() or failures.read_text().count("\n") == 1  # header only: no false "unplug"
    again = run("app.cli", *args)  # the lock is gone with the first capture: a re-run skips every pose
    assert again.returncode == 0 and "0 captured, 24 already done" in again.stderr, again.stderr


def test_torn_line_message_gives_the_real_size_and_comes_alone(server, poses: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    sdir = tmp_path / "T"
    s = store.create_session(path=sdir, robot="HSR-JR680")
    store.append_sample(s, [1, -50, 177, 0, 52, 20], 1000.0, 5.0, "P1", pose_id="P1-999")
    fragment = b"1.5,-50.25,177.125,0.0,52.0,20.0,1000.0,5.0,P1,1700000000.0,simulated rig,P1-0"
    with s.samples_path.open("ab") as fh:
        fh.write(fragment)  # as if the machine died in the middle of a line
    r = run("app.cli", "capture", "--rig", str(server.config_path), "--poses", str(poses), "--session-dir", str(sdir),
            "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr
    first = r.stderr.splitlines()[0]
    assert first == (f"{s.samples_path}: dropped a torn last line ({len(fragment)} bytes) from an interrupted run "
                     "(data row 2); kept in samples.torn.txt")  # fmt: skip
    assert "Warning" not in r.stderr
    assert fragment in s.torn_path.read_bytes()
    assert store.sample_count(s) == 25


# ------------------------------------------------------------- item 17: calibrations racing on a new session


def test_four_calibrations_race_on_a_new_session_dir(tmp_path: Path) -> None:
    rig = make_rig(seed=21)
    ds, _ = rig.dataset(20, seed=4)
    data = tmp_path / "good.csv"
    write_csv(ds, data)
    sdir = tmp_path / "NEW"
    procs = [start("calibrate", str(data), "--session-dir", str(sdir), "--run-name", f"r{k}", "--drift", "none",
                   "--kinematics", "strong", "--anchor", "shared", "--quiet") for k in range(4)]  # fmt: skip
    results = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, results, strict=True):
        assert p.returncode == 0, err
        assert "already exists" not in err
    session = store.session_at(sdir)
    assert sorted(store.list_runs(session)) == ["r0", "r1", "r2", "r3"]  # each run's result is saved
    assert store.sample_count(session) == 60  # the samples once
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(str(sdir / "recording.rrd")).store().stream().to_chunks()}
    assert {f"/runs/r{k}/report" for k in range(4)} <= paths  # every run is in the recording
    assert {f"/runs/r{k}/cost" for k in range(4)} <= paths  # with its iterations
    assert not (sdir / "recording.prev.rrd").exists()


# ----------------------------------------------------------------------------- item 20: poses inside the stroke


@pytest.mark.parametrize("rig_seed", [3, 7, 21])  # 7 with plan seed 0: the flaky test's D = 0.502 mm
def test_planned_poses_keep_a_margin_inside_the_dial_stroke(rig_seed: int) -> None:
    from drivers.poses import plan_poses_for_config

    margin_d, margin_l = 0.2, 0.5  # mm: far more than the dial's noise (0.005 mm) and the cable's (0.02 mm)

    cfg = SimulatedRigServer(seed=rig_seed).build_config(Path("/nonexistent"))  # the config only, no ptys
    truth = make_rig(rig_seed)
    lo, hi = cfg.dial.limits_mm
    c_lo, c_hi = cfg.cable.limits_mm
    for seed in range(12):
        got = plan_poses_for_config(cfg, 90, seed=seed)
        q = np.array([p.q_deg for p in got])
        L, D = truth.true_readings(q, np.array([p.plane for p in got]))
        assert len(got) == 90
        assert np.all(D >= lo + margin_d) and np.all(D <= hi - margin_d), (seed, D.min(), D.max())
        assert np.all(L >= c_lo + margin_l) and np.all(L <= c_hi - margin_l)
