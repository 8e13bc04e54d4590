"""robocal export: RESULT.json parsing, the significance gate, URDF (checked with yourdfpy), joint offsets, DH CSV."""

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
import yourdfpy
from procutil import run_module

from robocal.export import (
    FIXED,
    NOT_SIGNIFICANT,
    SIGNIFICANT,
    NoCalibratedKinematics,
    ResultError,
    base_frame_note,
    dh_csv,
    export_text,
    gate,
    joint_offsets_csv,
    parse_result,
    tool_matrix,
    urdf_text,
    with_robot,
)
from robocal.kinematics import DH_NAMES, PRESETS, fk

REPO = Path(__file__).resolve().parents[1]


def _plain(o: Any) -> Any:
    return json.loads(json.dumps(o, default=lambda v: v.tolist() if hasattr(v, "tolist") else list(v)))


@pytest.fixture(scope="module")
def result(sim_result: dict[str, Any]) -> dict[str, Any]:
    """A real RESULT.json dictionary (conftest: the simulated rig calibrated), this module's own copy."""
    return copy.deepcopy(sim_result)


def robocal(*args: str) -> subprocess.CompletedProcess[str]:
    return run_module("app.cli", *args, timeout=120, cwd=REPO)


# --------------------------------------------------------------------------- parsing
def test_parse_reads_calibrated_and_nominal(result: dict[str, Any]) -> None:
    kin = parse_result(result)
    assert np.allclose(kin.nominal.params, PRESETS["HSR-JR680"].params, atol=1e-12)
    cal = np.array([[j[k] for k in ("alpha_deg", "a_mm", "d_mm", "theta_offset_deg")] for j in result["dh"]]).T.ravel()
    assert np.array_equal(kin.calibrated.params, cal)
    assert set(kin.fixed) == {d["name"] for d in result["fixed_parameters"]}
    assert np.all(np.isnan(kin.std[[DH_NAMES.index(n) for n in kin.fixed]]))
    assert kin.cov is not None and not kin.tool_given and np.array_equal(kin.tool, np.eye(4)) and kin.limits_deg is None
    # the covariance's DH block lines up with the std columns of dh_table
    free = [k for k, n in enumerate(DH_NAMES) if n not in kin.fixed]
    assert np.allclose(np.sort(np.sqrt(np.diag(kin.cov))), np.sort(kin.std[free]), rtol=1e-9)
    assert parse_result({k: v for k, v in result.items() if k != "covariance"}).cov is None


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: r.pop("dh_table"), "RESULT.json: missing key 'dh_table'"),
    (lambda r: r.pop("model_selection"), "RESULT.json: missing key 'model_selection'"),
    (lambda r: r["model_selection"].pop("kinematics"), "RESULT.json: model_selection missing key 'kinematics'"),
    (lambda r: r["dh_table"][2].pop("delta_a_mm"), "RESULT.json: dh_table[2] missing key 'delta_a_mm'"),
    (lambda r: r["dh_table"][1].__setitem__("std_d_mm", "0.1"),
     "RESULT.json: dh_table[1].std_d_mm must be a finite number, got '0.1'"),
    (lambda r: r["dh_table"][0].__setitem__("a_mm", 1.0), "RESULT.json: dh_table[0].a_mm = 1.0 disagrees with dh[0]"),
    (lambda r: r.__setitem__("dh_table", {}), "RESULT.json: 'dh_table' must be a list of 6 joints"),
    (lambda r: r["dh"][3].__setitem__("d_mm", True), "RESULT.json: dh[3].d_mm must be a finite number, got true"),
    (lambda r: r.__setitem__("fixed_parameters", [{"reason": "x"}]),
     "RESULT.json: fixed_parameters[0] missing key 'name'"),
    (lambda r: r.__setitem__("covariance", {"names": ["a1", "a2"], "matrix": [[1.0, 0.0]]}),
     "RESULT.json: covariance.matrix must be a 2×2 list of lists"),
    (lambda r: r.__setitem__("covariance", {"names": ["a1", "a2"], "matrix": [[1.0, 0.5], [0.0, 1.0]]}),
     "RESULT.json: covariance.matrix is not symmetric"),
    (lambda r: r.__setitem__("tool", {"xyz_mm": [0, 0]}), "RESULT.json: tool.xyz_mm must be a list of 3 numbers"),
    (lambda r: r.__setitem__("limits_deg", [[0, 1]] * 5), "RESULT.json: 'limits_deg' must be a list of 6"),
    (lambda r: r.__setitem__("limits_deg", [[0, 1]] * 5 + [[2, 1]]),
     "RESULT.json: limits_deg[5]: lower 2.0 must be below upper 1.0"),
    (lambda r: r.__setitem__("robot", 3), "RESULT.json: 'robot' must be a string or a robot object, got 3"),
])
def test_parse_rejects_bad_results_with_exact_messages(result: dict[str, Any], edit: Any, message: str) -> None:
    bad = copy.deepcopy(result)
    edit(bad)
    with pytest.raises(ResultError) as exc:
        parse_result(bad)
    assert str(exc.value).startswith(message), str(exc.value)


def test_parse_refuses_nominal_kinematics(result: dict[str, Any]) -> None:
    nom = copy.deepcopy(result)
    nom["model_selection"]["kinematics"] = "nominal"
    with pytest.raises(NoCalibratedKinematics, match="no calibrated kinematics"):
        parse_result(nom)


def test_tool_and_limits_from_result_robot_object_and_robot_file(result: dict[str, Any]) -> None:
    r = copy.deepcopy(result)
    r["tool"] = {"xyz_mm": [1.0, 2.0, 3.0], "rpy_deg": [0.0, 90.0, 0.0]}
    kin = parse_result(r)
    assert kin.tool_given and np.allclose(kin.tool[:3, 3], [1, 2, 3]) and np.allclose(kin.tool[:3, 2], [1, 0, 0])
    r = copy.deepcopy(result)
    r["robot"] = {"name": "HSR-JR680", "limits_deg": [[-170, 170]] * 6}
    assert parse_result(r).limits_deg is not None
    robot_file = {**PRESETS["HSR-JR680"].to_dict(), "tool": {"xyz_mm": [0, 0, 100]}, "limits_deg": [[-1, 1]] * 6}
    kin = with_robot(parse_result(result), robot_file, "robot.json")
    assert kin.tool[2, 3] == 100 and kin.limits_deg is not None and kin.limits_deg[0, 0] == -1
    other = PRESETS["UR5"].to_dict()
    with pytest.raises(ResultError, match=r"robot.json: nominal alpha1 = 90 differs from the nominal of RESULT.json"):
        with_robot(parse_result(result), other, "robot.json")


# --------------------------------------------------------------------------- significance gate
def test_gate_rule_uses_std_columns_without_covariance(result: dict[str, Any]) -> None:
    kin = parse_result({k: v for k, v in result.items() if k != "covariance"})
    g = gate(kin, 2.0)
    assert g.sigma_source == "dh_table std columns" and not g.adjusted
    for k, name in enumerate(DH_NAMES):
        if name in kin.fixed:
            assert g.status[k] == FIXED and g.exported_delta[k] == 0.0
        elif abs(kin.delta[k]) > 2 * kin.std[k]:
            assert g.status[k] == SIGNIFICANT and g.exported_delta[k] == kin.delta[k]
        else:
            assert g.status[k] == NOT_SIGNIFICANT and g.exported_delta[k] == 0.0
    assert gate(kin, 0.0).exported_delta.tolist() == kin.delta.tolist()  # gate off: everything as calibrated
    with pytest.raises(ValueError, match="n_sigma must be a non-negative number"):
        gate(kin, -1.0)


def _with_cov(result: dict[str, Any], names: list[str], C: np.ndarray) -> dict[str, Any]:
    r = copy.deepcopy(result)
    r["covariance"] = {"names": names + ["anchor[shared].x"], "matrix":
                       np.block([[C, np.zeros((len(names), 1))], [np.zeros((1, len(names))), np.ones((1, 1))]]).tolist()}
    return r


def test_gate_prefers_covariance_and_conditions_the_significant_changes(result: dict[str, Any]) -> None:
    kin = parse_result(result)
    # a2 has a large change; make its covariance σ 10× its change (not significant) and correlate it with a1
    ia1, ia2 = DH_NAMES.index("a1"), DH_NAMES.index("a2")
    d1, d2 = kin.delta[ia1], kin.delta[ia2]
    s1, s2 = abs(d1) / 10, abs(d2) * 10  # a1 clearly significant, a2 clearly not
    rho = 0.8
    C = np.array([[s1**2, rho * s1 * s2], [rho * s1 * s2, s2**2]])
    g = gate(parse_result(_with_cov(result, ["a1", "a2"], C)), 2.0)
    assert g.sigma_source == "covariance" and g.adjusted
    assert g.sigma[ia1] == pytest.approx(s1) and g.sigma[ia2] == pytest.approx(s2)
    assert g.status[ia1] == SIGNIFICANT and g.status[ia2] == NOT_SIGNIFICANT and g.exported_delta[ia2] == 0.0
    # Gaussian conditioning: E[a1 | a2 = nominal] = Δa1 − Σ12/Σ22·Δa2
    assert g.exported_delta[ia1] == pytest.approx(d1 - C[0, 1] / C[1, 1] * d2, rel=1e-12)
    assert "a2" in g.at_nominal and "re-adjusted" in g.describe()
    # the other parameters, not in the covariance, still use their std column
    ia3 = DH_NAMES.index("a3")
    assert g.sigma[ia3] == kin.std[ia3]


# --------------------------------------------------------------------------- URDF
def _urdf_fk(text: str, q_deg: np.ndarray, tmp_path: Path) -> np.ndarray:
    path = tmp_path / "robot.urdf"
    path.write_text(text, encoding="utf-8")
    u = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    assert u.actuated_joint_names == [f"joint{i}" for i in range(1, 7)]
    out = np.empty((q_deg.shape[0], 4, 4))
    for i, q in enumerate(np.radians(q_deg)):  # the library's own FK, one configuration at a time
        u.update_cfg(q)
        out[i] = u.get_transform("tcp", "base_link")
    return out


@pytest.mark.parametrize("with_tool", [False, True])
def test_urdf_fk_matches_calibrated_fk_over_1000_poses(result: dict[str, Any], tmp_path: Path, with_tool: bool) -> None:
    kin = parse_result(result)
    if with_tool:  # a tool pitched 90° (the rpy gimbal case) with an offset, and non-zero θ offsets
        kin = replace(kin, tool=tool_matrix([12.5, -30.0, 180.0], [10.0, 90.0, -35.0]), tool_given=True,
                      calibrated=kin.calibrated.with_params(kin.calibrated.params + np.r_[np.zeros(18), 90, -90, 3, 0, 45, 1]))
    g = gate(kin, 0.0)
    q = np.random.default_rng(7).uniform(-180.0, 180.0, (1000, 6))
    T_urdf = _urdf_fk(urdf_text(kin, g), q, tmp_path)
    T_ref = fk(kin.calibrated, q) @ kin.tool
    assert np.max(np.linalg.norm(T_urdf[:, :3, 3] * 1000.0 - T_ref[:, :3, 3], axis=1)) <= 1e-6
    assert np.max(np.abs(T_urdf[:, :3, :3] - T_ref[:, :3, :3])) <= 1e-12


def test_urdf_is_the_gated_model_and_says_so(result: dict[str, Any], tmp_path: Path) -> None:
    kin = parse_result(result)
    g = gate(kin, 2.0)
    assert g.at_nominal, "the fixture should have non-significant changes"
    text = urdf_text(kin, g)
    q = np.random.default_rng(1).uniform(-120.0, 120.0, (50, 6))
    T = _urdf_fk(text, q, tmp_path)
    assert np.allclose(T[:, :3, 3] * 1000.0, fk(g.model(kin), q)[:, :3, 3], atol=1e-6)
    assert not np.allclose(T[:, :3, 3] * 1000.0, fk(kin.calibrated, q)[:, :3, 3], atol=1e-3)
    assert f"Exported at nominal although changed: {', '.join(g.at_nominal)}" in text
    assert 'type="continuous"' in text and "No joint limits" in text


def test_default_export_is_the_calibrated_model_and_names_its_base_frame(result: dict[str, Any],
                                                                         tmp_path: Path) -> None:
    """Issue 21.3: by default every export carries the calibrated model (no significance gate)."""
    kin = parse_result(result)
    assert gate(kin, 2.0).at_nominal, "the fixture has changes a 2-sigma gate would reset"
    text = export_text(kin, "urdf")
    q = np.random.default_rng(2).uniform(-120.0, 120.0, (50, 6))
    assert np.allclose(_urdf_fk(text, q, tmp_path)[:, :3, 3] * 1000.0, fk(kin.calibrated, q)[:, :3, 3], atol=1e-6)
    offsets = pd.read_csv(io.StringIO(export_text(kin, "joint-offsets")), comment="#")
    assert np.array_equal(offsets.correction_deg.to_numpy(), kin.delta[18:24])
    for fmt in ("urdf", "joint-offsets", "dh-csv"):
        t = export_text(kin, fmt)
        assert "Significance gate off" in t and "Base frame: this model is the calibration in its own base frame" in t
        assert "register the base frame on the controller if needed" in t


def test_urdf_with_limits_has_revolute_joints(result: dict[str, Any], tmp_path: Path) -> None:
    kin = replace(parse_result(result), limits_deg=np.array([[-170.0, 170.0]] * 6))
    text = urdf_text(kin, gate(kin))
    path = tmp_path / "r.urdf"
    path.write_text(text)
    u = yourdfpy.URDF.load(str(path), load_meshes=False)
    j = u.joint_map["joint3"]
    assert j.type == "revolute" and j.limit.lower == pytest.approx(np.radians(-170))
    assert j.limit.upper == pytest.approx(np.radians(170))


# --------------------------------------------------------------------------- joint offsets, DH CSV
def test_joint_offsets_sign_convention_reproduces_the_theta_correction(result: dict[str, Any]) -> None:
    kin = parse_result(result)
    g = gate(kin, 2.0)
    text = joint_offsets_csv(kin, g)
    assert "q_new = q_old + correction_deg" in text and "new zero_offset = old zero_offset - correction_deg" in text
    df = pd.read_csv(io.StringIO(text), comment="#")
    assert list(df.joint) == [1, 2, 3, 4, 5, 6]
    corr = df.correction_deg.to_numpy()
    theta = slice(18, 24)
    assert np.array_equal(corr, g.exported_delta[theta])
    # re-mastered readings on the nominal model = the θ-corrected model on the old readings
    q = np.random.default_rng(3).uniform(-90, 90, (20, 6))
    theta_only = kin.nominal.with_params(np.r_[kin.nominal.params[:18], kin.nominal.params[theta] + corr])
    assert np.allclose(fk(kin.nominal, q + corr), fk(theta_only, q), atol=1e-9)
    for i, st in enumerate(df.status):
        assert st == g.status[18 + i]
    assert "not representable as joint offsets" in text  # this calibration also changed a and α


def test_dh_csv_round_trips_and_marks_status(result: dict[str, Any]) -> None:
    kin = parse_result(result)
    g = gate(kin, 2.0)
    df = pd.read_csv(io.StringIO(dh_csv(kin, g)), comment="#", keep_default_na=False)
    assert list(df.parameter) == list(DH_NAMES)
    assert np.array_equal(df.nominal.to_numpy(), kin.nominal.params)
    assert np.array_equal(df.calibrated.to_numpy(), kin.calibrated.params)
    assert np.array_equal(df.delta.to_numpy(), kin.delta)
    assert np.allclose(df.exported.to_numpy(), g.model(kin).params, rtol=0, atol=1e-12)
    for name in g.at_nominal:
        row = df[df.parameter == name].iloc[0]
        assert row.status == NOT_SIGNIFICANT and row.exported == row.nominal
    fixed_row = df[df.parameter == "theta6"].iloc[0]
    assert fixed_row.status == FIXED and fixed_row["std"] == "" and fixed_row.note == kin.fixed["theta6"]


def test_export_text_rejects_unknown_format(result: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match="unknown export format 'sdf'"):
        export_text(parse_result(result), "sdf")


# --------------------------------------------------------------------------- CLI
def test_cli_export_formats(result: dict[str, Any], tmp_path: Path) -> None:
    result = {k: v for k, v in result.items() if k != "covariance"}  # the fallback path: std columns only
    rp = tmp_path / "RESULT.json"
    rp.write_text(json.dumps(result))
    p = robocal("export", str(rp), "--format", "dh-csv")  # default: the calibrated model, every change (issue 21.3)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    kin = parse_result(result, where=str(rp))
    assert p.stdout == export_text(kin, "dh-csv") == export_text(kin, "dh-csv", 0.0)
    assert "Significance gate off" in p.stdout
    df = pd.read_csv(io.StringIO(p.stdout), comment="#")
    assert np.array_equal(df.exported.to_numpy(), kin.calibrated.params)
    p = robocal("export", str(rp), "--format", "dh-csv", "--gate", "2")  # the gate stays an option
    assert p.returncode == 0, p.stderr
    assert p.stderr.startswith(f"robocal export: warning: {rp} has no covariance: ")
    assert p.stdout == dh_csv(kin, gate(kin, 2.0), (base_frame_note(kin, gate(kin, 2.0)),))
    out = tmp_path / "robot.urdf"
    p = robocal("export", str(rp), "--format", "urdf", "--out", str(out))
    assert p.returncode == 0 and p.stdout == "" and out.read_text().startswith("<?xml")
    robot = tmp_path / "robot.json"
    robot.write_text(json.dumps({**PRESETS["HSR-JR680"].to_dict(), "tool": {"xyz_mm": [0, 0, 150]}}))
    p = robocal("export", str(rp), "--format", "urdf", "--robot", str(robot))
    assert p.returncode == 0, p.stderr
    assert '<origin xyz="0 0 0.15" rpy="0 0 0"/>' in p.stdout and "tool: robot file tool" in p.stdout
    p = robocal("export", str(rp), "--format", "joint-offsets", "--gate", "0")
    assert p.returncode == 0 and "Significance gate off" in p.stdout


def test_cli_export_bad_input_exit_2_and_no_file(result: dict[str, Any], tmp_path: Path) -> None:
    nom = copy.deepcopy(result)
    nom["model_selection"]["kinematics"] = "nominal"
    rp = tmp_path / "NOMINAL.json"
    rp.write_text(json.dumps(nom))
    out = tmp_path / "out.urdf"
    p = robocal("export", str(rp), "--format", "urdf", "--out", str(out))
    assert p.returncode == 2 and not out.exists()
    assert p.stderr.strip().splitlines() == [f"robocal export: error: {rp}: no calibrated kinematics "
                                             "(model_selection.kinematics is 'nominal': the calibration kept the "
                                             "nominal DH and fitted only the sensor set-up); there is nothing to "
                                             "export or compensate"]
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    p = robocal("export", str(bad), "--format", "urdf")
    assert p.returncode == 2 and p.stderr.startswith(f"robocal export: error: {bad}: not valid JSON (line 1, column 2")
    good = tmp_path / "RESULT.json"
    good.write_text(json.dumps(result))
    missing_dir = tmp_path / "nope" / "out.urdf"
    p = robocal("export", str(good), "--format", "urdf", "--out", str(missing_dir))
    assert p.returncode == 2 and f"directory {missing_dir.parent} does not exist" in p.stderr
    assert not missing_dir.parent.exists()
    p = robocal("export", str(good), "--format", "urdf", "--out", str(tmp_path))
    assert p.returncode == 2 and "is a directory" in p.stderr
    p = robocal("export", str(tmp_path / "missing.json"), "--format", "urdf")
    assert p.returncode == 2 and "missing.json: file not found" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    broken = copy.deepcopy(result)  # a gauge whose matrix does not match its names: one line, exit 2
    broken["accuracy"]["gauge"]["rigid_from_params"] = broken["accuracy"]["gauge"]["rigid_from_params"][:5]
    bp = tmp_path / "BROKEN.json"
    bp.write_text(json.dumps(broken))
    p = robocal("export", str(bp), "--format", "urdf", "--out", str(out))
    assert p.returncode == 2 and not out.exists(), p.stderr
    assert p.stderr.strip().splitlines() == [f"robocal export: error: {bp}: accuracy.gauge: rigid_from_params must "
                                             f"be 6 rows of {len(broken['accuracy']['gauge']['dh_names'])} numbers, "
                                             "got shape (5, " + f"{len(broken['accuracy']['gauge']['dh_names'])})"]
