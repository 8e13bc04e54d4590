"""robocal compensate: batched damped IK on the calibrated model, rejection reasons, TARGETS.csv, the CLI."""

from __future__ import annotations

import copy
import io
import json
import subprocess
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from procutil import run_module

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.compensate import (
    IKOptions,
    Targets,
    compensate,
    corrected_csv,
    pose_error,
    pose_matrix,
    predicted_sigma_mm,
    rigid_fit,
    rotation_log,
    solve_ik,
    summary,
    tcp_pose,
)
from robocal.export import parse_result, rpy_matrix, tool_matrix
from robocal.kinematics import DH_NAMES, PRESETS
from robocal.sim import HSRP_SEED_Q, make_rig
from robocal.targets_io import TargetsError, parse_targets, write_atomic

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def result(sim_result: dict[str, Any]) -> dict[str, Any]:
    """A real RESULT.json dictionary (conftest: the simulated rig calibrated), this module's own copy."""
    return copy.deepcopy(sim_result)


@pytest.fixture(scope="module")
def kin(result: dict[str, Any]) -> Any:
    return parse_result(result)


def working_zone(n: int, seed: int = 0) -> np.ndarray:
    """Joint targets around the HSR-P working pose, away from the wrist singularity."""
    q = HSRP_SEED_Q + np.random.default_rng(seed).uniform(-20.0, 20.0, (n, 6))
    q[:, 2] = HSRP_SEED_Q[2] - np.abs(q[:, 2] - HSRP_SEED_Q[2])  # stay on the bent side of the elbow
    return q


def euler_xyz(R: np.ndarray) -> np.ndarray:
    """rx, ry, rz (deg) with R = Rz(rz)·Ry(ry)·Rx(rx), away from the gimbal case (for building test targets)."""
    ry = np.arcsin(-R[:, 2, 0])
    rx = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    rz = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.degrees(np.stack([rx, ry, rz], axis=1))


def robocal(*args: str) -> subprocess.CompletedProcess[str]:
    return run_module("app.cli", *args, timeout=120, cwd=REPO)


# --------------------------------------------------------------------------- rotations and the IK
def test_rotation_log_is_axis_angle_including_pi() -> None:
    rng = np.random.default_rng(0)
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.r_[rng.uniform(0, np.pi, 197), 0.0, np.pi, np.pi - 1e-9]
    K = np.zeros((200, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    R = np.eye(3) + np.sin(ang)[:, None, None] * K + (1 - np.cos(ang))[:, None, None] * K @ K
    v = rotation_log(R)
    assert np.allclose(np.linalg.norm(v, axis=1), ang, atol=1e-7)
    nz = ang > 1e-6
    sign = np.sign(np.einsum("ij,ij->i", v[nz], axis[nz]))  # at π, ±axis are the same rotation
    assert np.allclose(v[nz] / ang[nz, None] * sign[:, None], axis[nz], atol=1e-6)


def test_corrected_joints_reach_the_intended_pose_on_the_calibrated_model(kin: Any) -> None:
    q = working_zone(300)
    comp = compensate(kin, Targets.from_joints(q))
    assert comp.ok.all(), comp.failures()[:3]
    # in the base frame closest to the nominal one: G·FK_calibrated(q)·tool = the intended pose
    assert comp.base.over == "the calibration's 120 measured poses"
    T_int = np.linalg.inv(comp.base.G) @ tcp_pose(kin.nominal, kin.tool, q)
    dp, dphi = pose_error(tcp_pose(kin.calibrated, kin.tool, comp.q), T_int)  # independent check of the claim
    assert np.max(np.linalg.norm(dp, axis=1)) < 1e-5 and np.max(np.linalg.norm(dphi, axis=1)) < 1e-9
    assert np.allclose(comp.residual_mm, np.linalg.norm(dp, axis=1), atol=1e-12)
    # the correction is what moves the calibrated robot back: before it, it misses by the calibration's change
    dp0, _ = pose_error(tcp_pose(kin.calibrated, kin.tool, q), T_int)
    assert np.allclose(comp.uncorrected_mm, np.linalg.norm(dp0, axis=1)) and comp.uncorrected_mm.min() > 0.1
    # that is the non-rigid part of the change: the full change (the calibrated model's own base frame) is larger
    own = compensate(kin, Targets.from_joints(q), base="calibrated")
    assert own.base.over == "none" and np.array_equal(own.base.G, np.eye(4))
    full, _ = pose_error(tcp_pose(kin.calibrated, kin.tool, q), tcp_pose(kin.nominal, kin.tool, q))
    assert np.allclose(own.uncorrected_mm, np.linalg.norm(full, axis=1))
    assert np.sqrt(np.mean(comp.uncorrected_mm**2)) < 0.5 * np.sqrt(np.mean(own.uncorrected_mm**2))
    assert np.array_equal(comp.dq, comp.q - q) and 0 < np.abs(comp.dq).max() < 2.0
    assert not comp.limits_checked


def test_a_rigid_change_of_the_base_is_not_compensated_but_reported(kin: Any) -> None:
    """θ1 and d1 move the whole arm rigidly: a cable-and-dial rig cannot see that, so compensation leaves it out
    (here without a gauge in RESULT.json: the base frame is fitted over the targets) and names it."""
    rigid = kin.nominal.params.copy()
    rigid[DH_NAMES.index("theta1")] += 0.2
    rigid[DH_NAMES.index("d1")] += 3.0
    k = replace(kin, calibrated=kin.nominal.with_params(rigid), accuracy=None)
    q = working_zone(40, seed=5)
    comp = compensate(k, Targets.from_joints(q))
    assert comp.ok.all() and comp.base.over == "the 40 targets"
    assert np.abs(comp.dq).max() < 1e-7 and comp.uncorrected_mm.max() < 1e-6
    assert comp.base.rotation_deg == pytest.approx(0.2, abs=1e-9)
    assert np.allclose(comp.base.xyz_mm, [0.0, 0.0, 3.0], atol=1e-9)
    assert comp.base.rpy_deg == pytest.approx([0.0, 0.0, 0.2], abs=1e-9)
    assert "Base frame offset (not compensated" in comp.base.describe()
    own = compensate(k, Targets.from_joints(q), base="calibrated")  # the calibrated frame: the full change
    assert own.ok.all() and np.allclose(own.dq[:, 0], -0.2, atol=1e-6) and own.uncorrected_mm.min() > 3.0


def test_compensation_never_moves_the_true_robot_further_from_its_targets() -> None:
    """Issue 21.3: the simulated rig, its truth known, calibrated with the defaults. Seed 8: in the calibrated
    model's own base frame the true tool went further from the targets (2.2 → 3.1 mm RMS); in the base frame
    closest to the nominal one it does not, and the part the rig measures (after the best rigid fit) falls > 5×."""
    rig = make_rig(seed=8)
    ds, _ = rig.dataset(80, seed=9)
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions(seed=8)),
                                default=lambda v: v.tolist() if hasattr(v, "tolist") else list(v)))
    k = parse_result(res)
    rng = np.random.default_rng(10_008)
    q = ds.q_deg[rng.integers(0, len(ds), 200)] + rng.normal(0.0, 2.0, (200, 6))
    comp = compensate(k, Targets.from_joints(q))
    ok = comp.ok
    assert ok.sum() >= 190
    goal = tcp_pose(k.nominal, k.tool, q[ok])[:, :3, 3]
    before = tcp_pose(rig.true, k.tool, q[ok])[:, :3, 3]
    after = tcp_pose(rig.true, k.tool, comp.q[ok])[:, :3, 3]

    def rms(p: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((p - goal) ** 2, axis=1))))

    def nonrigid(p: np.ndarray) -> float:
        M = rigid_fit(p, goal)
        return rms(p @ M[:3, :3].T + M[:3, 3])

    assert rms(after) <= rms(before)
    assert nonrigid(after) * 5 <= nonrigid(before)
    lines = summary(comp, predicted_sigma_mm(k, comp.q))
    assert lines[0].startswith(f"{ok.sum()} targets corrected") and "predicts the corrected targets within" in lines[2]
    assert lines[-1] == comp.base.describe() and comp.base.shift_mm > 0.5


def test_a_nominal_model_needs_no_correction(kin: Any) -> None:
    q = working_zone(20)
    comp = compensate(kin, Targets.from_joints(q), model=kin.nominal)
    assert comp.ok.all() and np.abs(comp.dq).max() < 1e-9 and comp.uncorrected_mm.max() < 1e-9


def test_tool_offset_is_applied(kin: Any) -> None:
    tool = tool_matrix([30.0, -10.0, 250.0], [0.0, 20.0, 5.0])
    k = replace(kin, tool=tool, tool_given=True)
    q = working_zone(50, seed=2)
    comp = compensate(k, Targets.from_joints(q))
    assert comp.ok.all()
    dp, dphi = pose_error(tcp_pose(k.calibrated, tool, comp.q), np.linalg.inv(comp.base.G) @ tcp_pose(k.nominal, tool, q))
    assert np.max(np.linalg.norm(dp, axis=1)) < 1e-5
    flange = compensate(kin, Targets.from_joints(q))
    # a full pose match does not depend on the tool (FK·tool = FK*·tool ⇔ FK = FK*), the TCP error before it does
    assert np.allclose(comp.q, flange.q, atol=1e-9)
    assert np.abs(comp.uncorrected_mm - flange.uncorrected_mm).max() > 0.01
    # a Cartesian target is a TCP pose: with the tool the flange must go elsewhere
    T = tcp_pose(k.nominal, tool, q)
    pose = np.concatenate([T[:, :3, 3], euler_xyz(T[:, :3, :3])], axis=1)
    cart_tool = compensate(k, Targets(np.arange(1, 51), q, pose))
    cart_flange = compensate(kin, Targets(np.arange(1, 51), q, pose))
    assert cart_tool.ok.all() and np.allclose(cart_tool.q, comp.q, atol=1e-7)
    assert np.abs(cart_tool.q - cart_flange.q).max() > 1.0


def test_cartesian_targets_match_joint_targets(kin: Any) -> None:
    q = working_zone(40, seed=3)
    T = tcp_pose(kin.nominal, kin.tool, q)
    pose = np.concatenate([T[:, :3, 3], euler_xyz(T[:, :3, :3])], axis=1)
    assert np.allclose(pose_matrix(pose), T, atol=1e-9)
    seeded = Targets(np.arange(1, 41), q + 0.3, pose)  # the joints only seed the nominal IK
    comp_j = compensate(kin, Targets.from_joints(q))
    comp_c = compensate(kin, seeded)
    assert comp_c.ok.all() and comp_c.cartesian.all()
    assert np.allclose(comp_c.q, comp_j.q, atol=1e-7) and np.allclose(comp_c.q_taught, q, atol=1e-7)
    # without joints the nominal IK starts at the home pose; near it, it finds the same configuration
    home = kin.nominal.home_deg + np.random.default_rng(4).uniform(-10, 10, (10, 6))
    Th = tcp_pose(kin.nominal, kin.tool, home)
    pose_h = np.concatenate([Th[:, :3, 3], euler_xyz(Th[:, :3, :3])], axis=1)
    comp_h = compensate(kin, Targets(np.arange(1, 11), np.full((10, 6), np.nan), pose_h))
    assert comp_h.ok.all() and np.allclose(comp_h.q_taught, home, atol=1e-6)


def test_unreachable_singular_and_out_of_limit_targets_are_reported_by_row(kin: Any) -> None:
    q = working_zone(6, seed=5)
    q[1, 4] = 0.0  # wrist straight: singular
    pose = np.full((6, 6), np.nan)
    pose[3] = [9000.0, 0.0, 500.0, 0.0, 180.0, 0.0]  # 9 m away
    q[3] = np.nan
    t = Targets(np.arange(11, 17), q, pose)
    lim = np.array([[-360.0, 360.0]] * 6)
    assert q[4, 4] == np.nanmax(q[:, 4])
    lim[4] = [-360.0, q[4, 4] - 1.0]  # joint 5 of row 15 above its upper limit
    comp = compensate(replace(kin, limits_deg=lim), t)
    assert comp.limits_checked
    assert comp.ok.tolist() == [True, False, True, False, False, True]
    f = comp.failures()
    assert f[0].startswith("row 12: near a singularity")
    assert f[1].startswith("row 14: Cartesian target not reachable by the nominal model from the home pose")
    assert f[2].startswith(f"row 15: outside the joint limits: taught q5 = {q[4, 4]:.4f}° is not in [-360, ")
    # without limits the check is skipped, and says so
    assert not compensate(kin, t).limits_checked and compensate(kin, t).ok[4]
    with pytest.raises(ValueError, match="2 target|3 target"):
        corrected_csv(comp, t)


def test_no_convergence_is_reported(kin: Any) -> None:
    q = working_zone(3, seed=6)
    comp = compensate(kin, Targets.from_joints(q), opts=IKOptions(max_iter=1))
    assert not comp.ok.any() and all("no convergence" in r for r in comp.reason)


def test_ik_is_batched_and_fast_enough_for_a_smoke_check(kin: Any) -> None:
    q = working_zone(1000, seed=8)
    T = tcp_pose(kin.nominal, kin.tool, q)
    ik = solve_ik(kin.calibrated, kin.tool, T, q)
    assert ik.converged.all() and ik.iterations <= 10  # quadratic convergence from the taught joints


# --------------------------------------------------------------------------- TARGETS.csv
@pytest.mark.parametrize(("text", "message"), [
    ("", "T.csv: file is empty"),
    ("   \n\n", "T.csv: file is empty"),
    ("q1,q2,q3,q4,q5,q6\n", "T.csv: no data rows (header only)"),
    ("q1,q2,q3,q4,q5\n1,2,3,4,5\n", "T.csv: missing columns q6 of the joint target set (found: q1, q2, q3, q4, q5)"),
    ("a,b\n1,2\n", "T.csv: missing columns: q1..q6 (joint targets) or x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg"),
    ("1,2,3,4,5,6\n1,2,3,4,5,6\n", "the first line looks like data: a header row is required"),
    ("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n1,2,x3,4,5,6\n", "T.csv: row 2, column q3: not a number: 'x3'"),
    ("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,inf\n", "T.csv: row 1, column q6: not a finite number: 'inf'"),
    ("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n1,,3,4,5,6\n", "T.csv: row 2, column q2: empty cell"),
    ("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n1,2,3,4,5,6,7\n", "T.csv: row 2: expected 6 fields, found 7"),
    ("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n\n1,2,3,4,5,6\n", "T.csv: row 2: empty row"),
    ("q1,Q1,q2,q3,q4,q5,q6\n1,1,2,3,4,5,6\n", "T.csv: duplicate column 'Q1' (columns 1 and 2)"),
    ("q1,q2,q3,q4,q5,q6\n1,a,3,4,5,b\n", "T.csv: row 1, column q2: not a number: 'a' (and 1 more bad cell)"),
])
def test_targets_reader_rejects_bad_files_with_one_line(text: str, message: str) -> None:
    with pytest.raises(TargetsError) as exc:
        parse_targets(text.encode(), "T.csv")
    assert message in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


def test_targets_reader_accepts_joint_cartesian_and_mixed_files() -> None:
    t = parse_targets(b"Name;Q1;q2;q3;q4;q5;q6\r\nP1;1;2;3;4;5;6\r\nP2;-1.5;2e1;3;4;5;6\r\n\r\n", "T.csv")
    assert t.rows.tolist() == [1, 2] and t.q_deg[1, :2].tolist() == [-1.5, 20.0] and t.extra == {"Name": ("P1", "P2")}
    assert not t.is_cartesian.any()
    mixed = ("q1,q2,q3,q4,q5,q6,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n"
             "1,2,3,4,5,6,,,,,,\n"
             ",,,,,,1000,0,500,0,180,0\n"
             "1,2,3,4,5,6,1000,0,500,0,180,0\n")
    t = parse_targets(mixed.encode(), "M.csv")
    assert t.is_cartesian.tolist() == [False, True, True] and t.has_joints.tolist() == [True, False, True]
    with pytest.raises(TargetsError, match=r"M.csv: row 1, column y_mm: empty cell \(the Cartesian set"):
        parse_targets(mixed.replace("1,2,3,4,5,6,,,,,,", "1,2,3,4,5,6,7,,,,,").encode(), "M.csv")
    with pytest.raises(TargetsError, match="M.csv: row 1: empty row"):
        parse_targets(mixed.replace("1,2,3,4,5,6,,,,,,", ",,,,,,,,,,,").encode(), "M.csv")


def test_corrected_csv_columns(kin: Any) -> None:
    q = working_zone(5, seed=9)
    t = Targets(np.arange(1, 6), q, np.full((5, 6), np.nan), extra={"name": tuple("abcde")})
    comp = compensate(kin, t)
    df = pd.read_csv(io.StringIO(corrected_csv(comp, t)))
    assert list(df.columns) == (["row", "name"] + [f"q{i}" for i in range(1, 7)] + [f"dq{i}" for i in range(1, 7)]
                                + ["residual_mm", "residual_deg", "uncorrected_mm", "uncorrected_deg"])
    assert np.allclose(df[[f"q{i}" for i in range(1, 7)]].to_numpy(), comp.q, atol=1e-9)
    assert np.allclose(df[[f"dq{i}" for i in range(1, 7)]].to_numpy(), comp.dq, atol=1e-9)


def test_write_atomic_leaves_nothing_on_failure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "C.csv"
    write_atomic(out, "a\n")
    assert out.read_text() == "a\n" and (out.stat().st_mode & 0o777) == 0o644

    def boom(*_: Any) -> None:
        raise OSError("disk full")

    monkeypatch.setattr("os.replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_atomic(tmp_path / "D.csv", "b\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["C.csv"]


# --------------------------------------------------------------------------- CLI
def _files(tmp_path: Path, result: dict[str, Any], q: np.ndarray) -> tuple[Path, Path]:
    rp = tmp_path / "RESULT.json"
    rp.write_text(json.dumps(result))
    tp = tmp_path / "TARGETS.csv"
    pd.DataFrame(q, columns=[f"q{i}" for i in range(1, 7)]).to_csv(tp, index=False)
    return rp, tp


def test_cli_compensate_writes_the_corrected_file(result: dict[str, Any], kin: Any, tmp_path: Path) -> None:
    q = working_zone(30, seed=10)
    rp, tp = _files(tmp_path, result, q)
    out = tmp_path / "CORRECTED.csv"
    p = robocal("compensate", str(rp), str(tp), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "compensated 30 targets" in p.stdout and "joint limits not checked" in p.stdout
    df = pd.read_csv(out)
    assert np.allclose(df[[f"q{i}" for i in range(1, 7)]].to_numpy(), compensate(kin, Targets.from_joints(q)).q,
                       atol=1e-9)
    p = robocal("compensate", str(rp), str(tp))
    assert p.returncode == 0 and p.stdout == out.read_text()
    # the gated model gives a slightly different correction
    p = robocal("compensate", str(rp), str(tp), "--gate", "2")
    assert p.returncode == 0 and p.stdout != out.read_text()
    # what it gives: the prediction for the real robot and the base frame offset left out, named
    p = robocal("compensate", str(rp), str(tp), "--out", str(out))
    said = p.stdout.splitlines()
    assert said[2].startswith("On the real robot the calibration predicts the corrected targets within ")
    assert said[3].startswith("Base frame offset (not compensated: a cable-and-dial rig cannot observe it): ")
    # --base-frame calibrated keeps the calibrated model's own base frame: the full change is corrected
    p = robocal("compensate", str(rp), str(tp), "--base-frame", "calibrated")
    own = compensate(kin, Targets.from_joints(q), base="calibrated")
    assert p.returncode == 0 and np.allclose(pd.read_csv(io.StringIO(p.stdout))[[f"q{i}" for i in range(1, 7)]]
                                             .to_numpy(), own.q, atol=1e-9)
    assert "Base frame: the calibrated model's own" in p.stderr


def test_cli_compensate_failed_targets_exit_2_and_no_file(result: dict[str, Any], tmp_path: Path) -> None:
    q = working_zone(4, seed=11)
    q[2, 4] = 0.0
    rp, tp = _files(tmp_path, result, q)
    out = tmp_path / "CORRECTED.csv"
    p = robocal("compensate", str(rp), str(tp), "--out", str(out))
    assert p.returncode == 2 and not out.exists()
    lines = p.stderr.strip().splitlines()
    assert lines[0] == (f"robocal compensate: error: {tp}: 1 of 4 targets cannot be compensated (no output written):")
    assert lines[1].startswith("  row 3: near a singularity")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["RESULT.json", "TARGETS.csv"]


@pytest.mark.parametrize("case", ["malformed", "empty", "non-numeric", "nominal", "unwritable", "missing", "robot"])
def test_cli_compensate_bad_input_one_line_exit_2_no_file(result: dict[str, Any], tmp_path: Path, case: str) -> None:
    rp, tp = _files(tmp_path, result, working_zone(3))
    out = tmp_path / "CORRECTED.csv"
    args = [str(rp), str(tp), "--out", str(out)]
    expect = ""
    if case == "malformed":
        tp.write_text("q1,q2,q3,q4,q5,q6\n1,2,3\n1,2,3,4,5,6,7\n")
        expect = f"{tp}: row 2: expected 6 fields, found 7"
    elif case == "empty":
        tp.write_text("")
        expect = f"{tp}: file is empty"
    elif case == "non-numeric":
        tp.write_text("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n1,2,3,four,5,6\n")
        expect = f"{tp}: row 2, column q4: not a number: 'four'"
    elif case == "nominal":
        nom = copy.deepcopy(result)
        nom["model_selection"]["kinematics"] = "nominal"
        rp.write_text(json.dumps(nom))
        expect = f"{rp}: no calibrated kinematics"
    elif case == "unwritable":
        out = tmp_path / "no-such-dir" / "CORRECTED.csv"
        args[-1] = str(out)
        expect = f"{out}: directory {out.parent} does not exist"
    elif case == "missing":
        args[1] = str(tmp_path / "NOPE.csv")
        expect = f"{tmp_path / 'NOPE.csv'}: file not found"
    elif case == "robot":
        robot = tmp_path / "ur5.json"
        robot.write_text(json.dumps(PRESETS["UR5"].to_dict()))
        args += ["--robot", str(robot)]
        expect = f"{robot}: nominal alpha1 = 90 differs from the nominal of {rp}"
    p = robocal("compensate", *args)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"robocal compensate: error: {expect}"), p.stderr
    assert not out.exists() and p.stdout == ""


def test_cli_compensate_respects_joint_limits_of_the_robot_file(result: dict[str, Any], tmp_path: Path) -> None:
    q = working_zone(3, seed=12)
    rp, tp = _files(tmp_path, result, q)
    robot = tmp_path / "robot.json"
    lim = [[-170.0, 170.0]] * 6
    lim[2] = [-170.0, 250.0]
    lim[1] = [q[0, 1] + 0.001, 170.0]  # row 1 sits just below joint 2's lower limit
    robot.write_text(json.dumps({**PRESETS["HSR-JR680"].to_dict(), "limits_deg": lim}))
    p = robocal("compensate", str(rp), str(tp), "--robot", str(robot))
    assert p.returncode == 2 and "row 1: outside the joint limits: taught q2" in p.stderr
    lim[1] = [-170.0, 170.0]
    robot.write_text(json.dumps({**PRESETS["HSR-JR680"].to_dict(), "limits_deg": lim}))
    p = robocal("compensate", str(rp), str(tp), "--robot", str(robot))
    assert p.returncode == 0 and "joint limits not checked" not in p.stderr


def test_rpy_matrix_is_fixed_axis_xyz() -> None:
    rx, ry, rz = 10.0, -20.0, 30.0

    def R(axis: int, deg: float) -> np.ndarray:
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        m = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m

    assert np.allclose(rpy_matrix([rx, ry, rz]), R(2, rz) @ R(1, ry) @ R(0, rx), atol=1e-15)


def test_small_numbers_on_axes_in_powers_of_ten() -> None:
    """Axes of small numbers use powers of ten, not SI prefixes, which read as units: the tool-point miss in mm
    ("1µ" mm) and the observability index O6 ("200n")."""
    from robocal_plots import correction_figure, index_curve_figure

    fig = correction_figure([1, 2], np.zeros((2, 6)), [2.0, 3.0], [1e-6, 2e-6])
    assert fig.layout.yaxis2.type == "log" and fig.layout.yaxis2.exponentformat == "power"
    assert index_curve_figure([1, 2], [1e-7, 2e-7], "O6", 2).layout.yaxis.exponentformat == "power"
