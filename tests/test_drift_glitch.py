"""Below the geometric floor: drift along the recording, glitch flagging, CV model choice, predict."""

from __future__ import annotations

import numpy as np
import pytest

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.kinematics import RobotModel
from robocal.predict import predict_arrays
from robocal.problem import ProblemConfig
from robocal.sim import make_rig, tcp_distance_error

CFG = ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)


def rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def test_drift_recovered_within_20_percent() -> None:
    rig = make_rig(seed=13, drift_mm=0.5, clean=True)
    ds, _ = rig.dataset(80, seed=6)
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, drift="auto", config=CFG))
    assert res["model_selection"]["drift_order"] >= 1
    for pl, true_mm in rig.drift_mm.items():
        # the simulated drift is linear over each recording, spanning drift_mm; the sign is absorbed in the span
        assert abs(res["drift"]["span_mm"][pl] - abs(true_mm)) <= 0.2 * abs(true_mm), (pl, res["drift"]["span_mm"])
    q_hold, _ = rig.plan_poses(30, np.random.default_rng(7))
    model = RobotModel.from_dict({"dh": res["dh"]})
    with_drift = rms(tcp_distance_error(model, rig.true, q_hold))
    # kinematics recovered as well as on the same rig without drift
    rig0 = make_rig(seed=13, drift_mm=0.0, clean=True)
    ds0, _ = rig0.dataset(80, seed=6)
    res0 = calibrate(ds0, rig0.nominal, CalibrationOptions(seed=0, config=CFG))
    without = rms(tcp_distance_error(RobotModel.from_dict({"dh": res0["dh"]}), rig0.true, q_hold))
    nominal = rms(tcp_distance_error(rig.nominal, rig.true, q_hold))
    assert with_drift < max(1.5 * without, 0.05) and with_drift < nominal / 7


def test_drift_none_chosen_without_drift() -> None:
    rig = make_rig(seed=14, clean=True)
    ds, _ = rig.dataset(60, seed=1)
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, drift="auto", config=CFG))
    assert res["model_selection"]["drift_order"] == 0


def test_exported_kinematics_carry_no_drift_but_predict_does() -> None:
    rig = make_rig(seed=15, drift_mm=0.8, clean=True)
    ds, _ = rig.dataset(60, seed=2)
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, drift="poly:1", test_fraction=0.0, config=CFG))
    assert set(res["dh"][0]) == {"alpha_deg", "a_mm", "d_mm", "theta_offset_deg", "beta_deg"}
    L_pred, _ = predict_arrays(res, ds)
    with_drift = rms(L_pred - ds.L_mm)
    res_nodrift = dict(res, drift={"order": 0})
    L0, _ = predict_arrays(res_nodrift, ds)
    assert with_drift < 0.05 < rms(L0 - ds.L_mm)


@pytest.mark.parametrize("seed", [0, 1])
def test_glitches_flagged(seed: int) -> None:
    rig = make_rig(seed=16 + seed, glitch_rate=0.02, clean=True)
    ds, glitch = rig.dataset(100, seed=seed)
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, loss="soft_l1", config=CFG))
    flagged = {(i["row"]) for i in res["data_issues"] if i["kind"] == "glitch"}
    true_rows = set(ds.row[glitch].tolist())
    clean_rows = set(ds.row[~glitch].tolist())
    assert len(true_rows) >= 3
    assert len(flagged & true_rows) >= 0.8 * len(true_rows)
    assert len(flagged & clean_rows) <= 0.02 * len(clean_rows)
    msg = next(i["message"] for i in res["data_issues"] if i["kind"] == "glitch")
    assert "re-measure" in msg and "robust σ" in msg


def test_training_rms_without_glitches_is_what_the_fit_lowers() -> None:
    """The live plot's training RMS (block_rms ``cable_kept``) leaves the gross glitches out: with a few 5-20 mm
    glitches the RMS over every sample stays at millimetres while the robust fit reaches the sensor noise (the
    wizard's all-samples curve stayed flat at 2.6 mm); it equals the RESULT's training RMS at the end."""
    rig = make_rig(seed=16, glitch_rate=0.02, clean=True)
    ds, glitch = rig.dataset(100, seed=0)
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, test_fraction=0.0, refit_all=False, config=CFG))
    last = res["history"][-1]["block_rms"]
    assert glitch.sum() >= 3
    assert last["cable"] > 0.5 and last["cable_kept"] < 0.05
    assert last["cable_kept"] == pytest.approx(res["metrics"]["train"]["rmse_mm"], rel=0.05)


def test_model_selection_evidence_reported() -> None:
    rig = make_rig(seed=18)
    ds, _ = rig.dataset(50, seed=0)
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, config=CFG))
    ms = res["model_selection"]
    assert ms["kinematics"] in ("strong", "identifiable")
    ev = ms["evidence"]
    assert len(ev["kinematics"]["cv_rmse_mm"]["nominal"]) == ev["folds"]
    lo, hi = ev["expected_change_mm"]["band95"]
    assert lo > 0 and hi >= lo  # kinematic errors on the rig: a clear, positive expected gain
    assert "expected to lower" in res["summary"]
