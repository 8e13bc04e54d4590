"""Hayati's tilt end to end (issue 21): a true robot whose J3 axis is tilted about link 2's y (J2 ∥ J3 nominally)
is simulated, calibrated with the default options, and what the user takes away — RESULT.json's model, the URDF, the
DH CSV — is scored against the simulator's truth."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.data import Dataset
from robocal.export import export_text, gate, parse_result
from robocal.kinematics import RobotModel, fk, rpy_matrix
from robocal.modelform import nearest_standard_dh
from robocal.problem import ProblemConfig
from robocal.sim import make_rig, tcp_distance_error

TILT = 0.3  # deg, the size of a real arm's J2/J3 parallelism error


@pytest.fixture(scope="module")
def tilted() -> tuple[Any, Any, np.ndarray, dict[str, Any], dict[str, Any]]:
    rig = make_rig(4, tilt_deg=TILT, glitch_rate=0.0)
    rng = np.random.default_rng(1)
    q, lab = rig.plan_poses(100, rng, tilt_deg=20.0)  # tool orientations varied: what separates a tilt
    L, D, _ = rig.measure(q, lab, rng)
    ds = Dataset.from_arrays(q, L, D, lab)
    q_check = rig.plan_poses(20, np.random.default_rng(9), tilt_deg=20.0)[0]
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions()), default=float))
    std = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions(config=ProblemConfig(tilts=False))),
                                default=float))
    return rig, ds, q_check, res, std


def _model(res: dict[str, Any], name: str = "m") -> RobotModel:
    return RobotModel.from_dict({"name": name, "dh": res["dh"]})


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v**2)))


def test_the_rig_has_the_tilt_and_the_fit_recovers_it(tilted) -> None:
    rig, _, q_check, res, std = tilted
    assert abs(rig.true.beta_deg[1]) == pytest.approx(TILT) and not rig.true.beta_deg[[0, 2, 3, 4, 5]].any()
    m = _model(res)
    s = res["dh_table"][1]["std_beta_deg"]
    assert 0 < s < 0.06 and abs(m.beta_deg[1] - rig.true.beta_deg[1]) < 3 * s
    assert not m.beta_deg[[0, 2, 3, 4, 5]].any()  # not parallel: not part of the model
    # scored against the truth: the tilt model beats the same engine on standard DH
    e_tilt = _rms(tcp_distance_error(m, rig.true, q_check))
    e_std = _rms(tcp_distance_error(_model(std), rig.true, q_check))
    assert "beta_deg" not in std["dh"][1]
    assert e_tilt < 0.7 * e_std, (e_tilt, e_std)
    row = res["dh_table"][1]
    assert row["beta_deg"] == m.beta_deg[1] and row["delta_beta_deg"] == m.beta_deg[1] and row["std_beta_deg"] > 0


def test_result_model_section_is_the_model_any_tool_can_evaluate(tilted) -> None:
    _, ds, _, res, _ = tilted
    m = _model(res)
    sec = res["model"]
    assert sec["kind"] == "dh+hayati"
    names = [p["name"] for p in sec["parameters"]]
    assert names[:2] == ["alpha1", "alpha2"] and names[24:] == [f"beta{i}" for i in range(1, 7)]
    beta2 = sec["parameters"][25]
    assert beta2["value"] == m.beta_deg[1] and beta2["unit"] == "deg" and beta2["estimated"] and beta2["std"] > 0
    assert sec["parameters"][26]["estimated"] is False
    # product of exponentials from the chain alone reproduces the calibrated FK

    def frame(f: dict[str, Any]) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(np.asarray(f["rpy_deg"]))
        T[:3, 3] = f["xyz_mm"]
        return T

    q = ds.q_deg[:25]
    for k in range(q.shape[0]):
        T = np.eye(4)
        for i, j in enumerate(sec["chain"]):
            C = frame(j)
            np.testing.assert_allclose(C[:3, 2], j["axis"], atol=1e-12)
            c, s = np.cos(np.radians(q[k, i])), np.sin(np.radians(q[k, i]))
            Rz = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
            T = T @ C @ Rz @ np.linalg.inv(C)
        np.testing.assert_allclose(T @ frame(sec["flange"]), fk(m, q[k])[0], atol=1e-9)


def test_standard_dh_is_the_nearest_table_and_its_cost_is_computed(tilted) -> None:
    _, ds, _, res, _ = tilted
    m = _model(res)
    sd = res["standard_dh"]
    near = RobotModel.from_dict({"name": "n", "dh": sd["dh"]})
    assert not near.has_tilt and sd["poses"] == len(ds)
    e = np.linalg.norm(fk(near, ds.q_deg)[:, :3, 3] - fk(m, ds.q_deg)[:, :3, 3], axis=1)
    assert sd["tcp_rms_mm"] == pytest.approx(_rms(e), rel=1e-9) and sd["tcp_max_mm"] == pytest.approx(e.max(), rel=1e-9)
    # nearest: no other standard DH table does better (the DH part alone, the tilt just dropped, is far worse)
    dropped = m.with_params(np.r_[m.params, np.zeros(6)])
    e_drop = np.linalg.norm(fk(dropped, ds.q_deg)[:, :3, 3] - fk(m, ds.q_deg)[:, :3, 3], axis=1)
    assert sd["tcp_rms_mm"] < 0.5 * _rms(e_drop)
    again, cost = nearest_standard_dh(m, ds.q_deg)
    assert cost["tcp_rms_mm"] == pytest.approx(sd["tcp_rms_mm"], rel=1e-6)
    assert sd["tcp_rms_mm"] > 1e-3  # a 0.3° tilt is not free to leave out


def test_exports_carry_the_tilt_or_say_what_leaving_it_out_costs(tilted, tmp_path: Path) -> None:
    import yourdfpy

    rig, ds, q_check, res, _ = tilted
    kin = parse_result(res)
    m = _model(res)
    assert kin.calibrated.beta_deg[1] == m.beta_deg[1] and kin.nominal.beta_deg[1] == 0.0
    # URDF: the model exactly, tilt included
    path = tmp_path / "r.urdf"
    path.write_text(export_text(kin, "urdf"), encoding="utf-8")
    u = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
    for qi in q_check[:10]:
        u.update_cfg({f"joint{i + 1}": float(np.radians(qi[i])) for i in range(6)})
        np.testing.assert_allclose(u.get_transform("tcp", "base_link")[:3, 3] * 1000.0, fk(m, qi)[0, :3, 3],
                                   atol=1e-6)
    # the gated URDF keeps the tilt too (the DH gate does not judge it)
    assert gate(kin, 2.0).model(kin).beta_deg[1] == m.beta_deg[1]
    # DH CSV: a beta2 row and the computed cost of a DH-only table; joint offsets: the same sentence
    dh = export_text(kin, "dh-csv")
    sd = res["standard_dh"]
    assert f"misses the calibrated TCP by {sd['tcp_rms_mm']:.4f} mm RMS, {sd['tcp_max_mm']:.4f} mm at most" in dh
    assert any(line.startswith(f"beta2,2,deg,0.0,{float(m.beta_deg[1])!r}") for line in dh.splitlines())
    assert "beta2 = " in export_text(kin, "joint-offsets")
    # a standard DH result says nothing of tilts
    plain = replace(kin, calibrated=kin.calibrated.with_params(np.r_[kin.calibrated.params, np.zeros(6)]))
    assert "Hayati" not in export_text(plain, "dh-csv") and "beta" not in export_text(plain, "dh-csv")


def test_a_robot_with_base_and_tool_frames_predicts_with_them() -> None:
    """A URDF robot's base link below joint 1 and its tool: RESULT.json carries both (robot_base, robot_tool), so
    predict and the calibrated robot are the model the fit used (without them the anchor sits in another frame)."""
    from robocal.accuracy import predict_tcp
    from robocal.kinematics import PRESETS
    from robocal.predict import predict_arrays
    from robocal.result import CalibrationResult

    d = PRESETS["UR5"].to_dict()
    d["base"] = {"xyz_mm": [10.0, 20.0, 300.0], "rpy_deg": [0.0, 0.0, 30.0]}
    d["tool"] = {"xyz_mm": [0.0, 0.0, 80.0], "rpy_deg": [0.0, 0.0, 0.0]}
    robot = RobotModel.from_dict(d)
    rig = make_rig(3, robot=robot, glitch_rate=0.0)
    ds, _ = rig.dataset(40, seed=3)
    res = json.loads(json.dumps(calibrate(ds, robot, CalibrationOptions()), default=float))
    assert res["robot_base"] == d["base"] and res["robot_tool"] == d["tool"]
    L, _ = predict_arrays(res, ds)
    assert _rms(L - ds.L_mm) < 3 * res["metrics"]["test"]["rmse_mm"]
    m = CalibrationResult.from_json(res).calibrated_robot()
    np.testing.assert_array_equal(m.base_transform(), robot.base_transform())
    p, _ = predict_tcp(res, ds.q_deg[:5])
    np.testing.assert_allclose(p, fk(m, ds.q_deg[:5])[:, :3, 3], atol=1e-9)


def test_the_report_names_the_tilt_in_words(tilted) -> None:
    from robocal import report
    from robocal.result import CalibrationResult

    _, _, _, res, std = tilted
    rows = report.dh_table(CalibrationResult.from_json(res)).rows
    tilt = [r for r in rows if r[0].startswith("β")]
    assert len(tilt) == 1 and tilt[0][0] == "β2 (joint 3 axis tilt about y)" and tilt[0][-1] == "estimated"
    assert tilt[0][3] == f"{res['dh'][1]['beta_deg']:.4f}"
    assert not any(r[0].startswith("β") for r in report.dh_table(CalibrationResult.from_json(std)).rows)
    assert report.param_words("beta2 cannot be separated from d2") == \
        "β2 (joint 3 axis tilt about y) cannot be separated from d2"


def test_a_weak_setup_parameter_held_at_its_start_adds_no_prior_variance() -> None:
    """The 'strong' model holds weakly determined parameters at their start; a set-up one (an anchor coordinate a
    tilt can make weak) has no prior and does not reach the TCP: it is left out, not an IndexError."""
    from robocal.accuracy import ParameterCovariance, with_prior_variance
    from robocal.problem import CalibrationProblem

    rig = make_rig(0, tilt_deg=TILT, glitch_rate=0.0)
    ds, _ = rig.dataset(20, seed=0)
    prob = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor="shared"))
    cov = ParameterCovariance(("alpha1",), np.eye(1), 1.0)
    out = with_prior_variance(cov, ["anchor[shared].z", "beta2"], prob)
    assert out.names == ("alpha1", "beta2") and out.matrix[1, 1] == pytest.approx(prob.prior_sigma[25] ** 2)


def test_the_change_figure_has_a_bar_for_the_tilt(tilted) -> None:
    import robocal_plots
    from robocal.result import CalibrationResult

    _, _, _, res, std = tilted
    bar = robocal_plots.dh_delta_figure(CalibrationResult.from_json(res)).data[0]
    assert list(bar.x)[-1] == "β2 (deg)" and bar.y[-1] == res["dh_table"][1]["delta_beta_deg"] and len(bar.x) == 25
    assert len(robocal_plots.dh_delta_figure(CalibrationResult.from_json(std)).data[0].x) == 24


def test_the_simulated_rig_is_tilted_by_default() -> None:
    """make_rig's true robot has REALISTIC["tilt_deg"] (0.2–0.4°) at every nominally parallel pair, none with
    clean=True or tilt_deg=0; the tilt has its own generator, so the other draws of a seed stay; the simulated
    device server (``robocal rig simulate``) serves that tilted truth, the one RIG.toml's seed rebuilds."""
    from drivers.sim_server import SimulatedRigServer
    from robocal.kinematics import PRESETS

    for robot in (None, PRESETS["UR5"]):
        for seed in range(4):
            rig = make_rig(seed, robot=robot)
            par = list(rig.nominal.parallel_links())
            assert par, rig.nominal.name
            b = np.abs(rig.true.beta_deg)
            assert np.all((b[par] >= 0.2) & (b[par] <= 0.4)), (seed, b)
            assert not np.delete(b, par).any()
            flat = make_rig(seed, robot=robot, tilt_deg=0)
            assert not flat.true.beta_deg.any() and not make_rig(seed, robot=robot, clean=True).true.beta_deg.any()
            np.testing.assert_array_equal(flat.true.params, rig.true.params)
            np.testing.assert_array_equal(flat.anchors["P1"], rig.anchors["P1"])
    srv = SimulatedRigServer(seed=3)
    np.testing.assert_array_equal(srv.rig.true.kin_params, make_rig(3).true.kin_params)
    assert np.abs(srv.rig.true.beta_deg[list(srv.rig.nominal.parallel_links())]).min() >= 0.2
    assert srv.build_config(Path("/nonexistent")).simulation.seed == 3


def test_nominal_kinematics_lists_the_kinematic_parameters_of_its_own_model(tilted) -> None:
    """Kept at nominal by the model choice: the 24 DH and the tilt with tilts on, the 24 alone on standard DH."""
    _, ds, _, _, _ = tilted
    for tilts, extra in ((True, {"beta2"}), (False, set())):
        res = calibrate(ds, make_rig(4).nominal,
                        CalibrationOptions(kinematics="nominal", config=ProblemConfig(tilts=tilts)))
        names = {p["name"] for p in res["fixed_parameters"]}
        assert {n for n in names if n.startswith("beta")} == extra
