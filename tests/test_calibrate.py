"""Perturb → simulate → recover on the project's simulated rig, and the pipeline's model choices."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robocal.calibrate import CalibrationOptions, calibrate, fit, split_indices
from robocal.kinematics import DH_NAMES, RobotModel
from robocal.problem import ProblemConfig
from robocal.sim import SimRig, make_rig, tcp_distance_error


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def model_of(res: dict) -> RobotModel:
    return RobotModel.from_dict({"name": "cal", "dh": res["dh"]})


@pytest.fixture(scope="module")
def rig_and_data():
    rig = make_rig(seed=11, dh_error_mm=1.0, dh_error_deg=0.1, clean=True)
    ds, _ = rig.dataset(80, seed=3, tilt_deg=12.0)
    return rig, ds


def test_recovers_injected_errors_sevenfold(rig_and_data) -> None:
    rig, ds = rig_and_data
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, config=ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)))
    assert res["model_selection"]["kinematics"] in ("identifiable", "strong")
    q_hold, _ = rig.plan_poses(40, np.random.default_rng(99))
    before = rms(tcp_distance_error(rig.nominal, rig.true, q_hold))
    after = rms(tcp_distance_error(model_of(res), rig.true, q_hold))
    assert before > 0.5
    assert after < before / 7, (before, after)
    # held-out cable residual drops to the sensor noise level
    assert res["metrics"]["test"]["rmse_mm"] < 0.1 < res["metrics"]["before"]["rmse_mm"]
    # identifiable parameters recovered (those the gauge does not absorb)
    delta_true = rig.true.params - rig.nominal.params
    delta_hat = model_of(res).params - rig.nominal.params
    fixed = {d["name"] for d in res["fixed_parameters"]}
    from robocal.kinematics import DH_NAMES

    for i, name in enumerate(DH_NAMES):
        if name in fixed or name.startswith(("d", "theta1", "a1", "alpha1")):
            continue  # d's and the first joint trade off against the anchor/plane gauge
        if name.startswith("a"):
            assert abs(delta_hat[i] - delta_true[i]) < 0.35, name


def test_result_schema(rig_and_data) -> None:
    rig, ds = rig_and_data
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=1, kinematics="identifiable"))
    json.dumps(res)  # serialisable as is
    # the DH four, and the Hayati tilt: the HSR-JR680's J2 ∥ J3 pair has one the fit estimates
    assert len(res["dh"]) == 6 and set(res["dh"][0]) == {"alpha_deg", "a_mm", "d_mm", "theta_offset_deg", "beta_deg"}
    assert res["dh"][1]["beta_deg"] != 0.0 and all(r["beta_deg"] == 0.0 for i, r in enumerate(res["dh"]) if i != 1)
    assert {"planes", "position_mm", "cable_offset_mm"} <= set(res["anchors"][0])
    assert [p["label"] for p in res["planes"]] == ["P1", "P2", "P3"]
    for key in ("before", "train", "test"):
        assert set(res["metrics"][key]) == {"rmse_mm", "mean_mm", "max_mm"}
    assert res["iterations"] >= 1 and res["time_s"] > 0
    assert all({"name", "reason"} <= set(d) for d in res["fixed_parameters"])
    assert {"theta1", "theta6"} <= {d["name"] for d in res["fixed_parameters"]}
    assert len(res["history"]) == res["iterations"] + 1
    assert res["n_train"] + res["n_test"] == len(ds)


def test_anchor_auto_detects_moved_sensor() -> None:
    moved = make_rig(seed=5, per_plane_anchors=True)
    ds, _ = moved.dataset(40, seed=1)
    res = calibrate(ds, moved.nominal, CalibrationOptions(seed=0))
    assert res["model_selection"]["anchor"] == "per-plane"
    assert len(res["anchors"]) == 3
    assert "moved" in res["model_selection"]["evidence"]["anchor"]["reason"]
    fixed_sensor = make_rig(seed=5, per_plane_anchors=False)
    ds2, _ = fixed_sensor.dataset(40, seed=1)
    res2 = calibrate(ds2, fixed_sensor.nominal, CalibrationOptions(seed=0))
    assert res2["model_selection"]["anchor"] == "shared"
    assert _anchor_check(fixed_sensor, res2) < 16.27  # χ²(3) at 99.9 %: within its own covariance
    # on the standard DH model (no tilt, which these 40 poses a plane with one tool orientation barely separate
    # from the anchor) and with the empirical-Bayes prior (as tight as the rig's DH errors, which otherwise move the
    # anchor in this gauge too), the anchor is also within 2 mm of the truth -- of an untilted robot: the rig's
    # default β2 (-0.29° on this seed) would go into the anchor (10.9 mm off, χ² 239, at a held-out RMS of 0.079 mm)
    untilted = make_rig(seed=5, per_plane_anchors=False, tilt_deg=0)
    ds3, _ = untilted.dataset(40, seed=1)
    res3 = calibrate(ds3, untilted.nominal, CalibrationOptions(seed=0, prior="auto",
                                                                config=ProblemConfig(tilts=False)))
    assert _anchor_check(untilted, res3) < 16.27
    assert len(res3["anchors"]) == 1 and res3["anchors"][0]["planes"] == ["P1", "P2", "P3"]
    np.testing.assert_allclose(_anchor_err(untilted, res3), 0.0, atol=2.0)


def _anchor_err(rig: SimRig, res: dict) -> np.ndarray:
    """The shared anchor's error (3,) mm against the truth in the calibration's gauge."""
    # d1 and θ1 are held at nominal (a gauge of the base frame with the anchor): the anchor absorbs their true errors
    dd = rig.true.params - rig.nominal.params
    th = np.radians(-dd[DH_NAMES.index("theta1")])
    rz = np.array([[np.cos(th), -np.sin(th), 0.0], [np.sin(th), np.cos(th), 0.0], [0.0, 0.0, 1.0]])
    expected = rz @ (np.asarray(rig.anchors["P1"]) - [0.0, 0.0, dd[DH_NAMES.index("d1")]])
    return np.asarray(res["anchors"][0]["position_mm"]) - expected


def _anchor_check(rig: SimRig, res: dict) -> float:
    """χ² of the shared anchor's error with its own covariance (3 degrees of freedom)."""
    err = _anchor_err(rig, res)
    names = res["covariance"]["names"]
    idx = [names.index(f"anchor[shared].{c}") for c in "xyz"]
    cov = np.asarray(res["covariance"]["matrix"])[np.ix_(idx, idx)]
    return float(err @ np.linalg.solve(cov, err))


def test_never_worse_than_nominal_when_robot_is_nominal() -> None:
    rig = make_rig(seed=8, dh_error_mm=0.0, dh_error_deg=0.0, sigma_L_mm=0.1, sigma_D_mm=0.02)
    ds, _ = rig.dataset(40, seed=2, patch_mm=120.0, tilt_deg=3.0)
    for seed in range(3):
        res = calibrate(ds, rig.nominal, CalibrationOptions(seed=seed))
        assert res["metrics"]["test"]["rmse_mm"] <= res["metrics"]["before"]["rmse_mm"] * 1.02


def test_plausibility_bounds_hold(rig_and_data) -> None:
    rig, ds = rig_and_data
    cfg = ProblemConfig(bound_len_mm=0.3, bound_ang_deg=0.02)
    f = fit(ds, rig.nominal, cfg, "identifiable")
    d = f.result.x[:24] - rig.nominal.params
    lim = np.where(np.array([n.startswith(("alpha", "theta")) for n in f.problem.names[:24]]), 0.02, 0.3)
    assert np.all(np.abs(d) <= lim + 1e-9)


def test_split_is_per_plane_and_seeded(rig_and_data) -> None:
    _, ds = rig_and_data
    tr, te = split_indices(ds, 0.2, 4)
    tr2, te2 = split_indices(ds, 0.2, 4)
    np.testing.assert_array_equal(tr, tr2)
    assert len(np.intersect1d(tr, te)) == 0 and len(tr) + len(te) == len(ds)
    for pl in ds.planes:
        assert np.sum(ds.plane[te] == pl) == 16
    tr0, te0 = split_indices(ds, 0.0, 0)
    assert te0.size == 0 and tr0.size == len(ds)


def test_test_fraction_zero_trains_on_everything(rig_and_data) -> None:
    rig, ds = rig_and_data
    res = calibrate(ds, rig.nominal, CalibrationOptions(test_fraction=0.0, kinematics="nominal"))
    assert res["n_train"] == len(ds) and res["metrics"]["test"] is None


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"anchor": "two"}, "--anchor must be shared, per-plane or auto"),
        ({"test_fraction": 1.0}, r"--test-fraction must be in \[0, 1\)"),
        ({"drift": "poly:x"}, "--drift must be none, auto or poly:K"),
    ],
)
def test_option_validation(kwargs, msg) -> None:
    with pytest.raises(ValueError, match=msg):
        CalibrationOptions(**kwargs)
