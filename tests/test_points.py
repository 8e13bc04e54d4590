"""3D point measurements (laser tracker): a position residual with an unknown base transform."""

from __future__ import annotations

import numpy as np
import pytest

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.data import Dataset
from robocal.kinematics import RobotModel, fk_jacobian
from robocal.problem import CalibrationProblem, ProblemConfig
from robocal.sim import make_rig, tcp_distance_error


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def with_tracker(ds: Dataset, rig, rng: np.random.Generator, every: int = 1, sigma: float = 0.01) -> Dataset:
    """Tracker points (tracker frame: rotated 35° about z, shifted) for every ``every``-th sample, NaN elsewhere."""
    R = rot_z(35.0) @ np.array([[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    t = np.array([2500.0, -800.0, 150.0])
    p, _, _, _ = fk_jacobian(rig.true, ds.q_deg)
    pts = p @ R.T + t + rng.normal(0, sigma, p.shape)
    pts[np.arange(len(ds)) % every != 0] = np.nan
    extra = dict(ds.extra, x=pts[:, 0], y=pts[:, 1], z=pts[:, 2])
    return Dataset(ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, ds.order, ds.row, ds.sheet, extra, ds.issues, ds.source)


@pytest.fixture(scope="module")
def rig_data():
    rig = make_rig(seed=41)
    ds, _ = rig.dataset(40, seed=3)
    return rig, with_tracker(ds, rig, np.random.default_rng(0), every=2)


def test_point_block_jacobian_matches_finite_differences(rig_data) -> None:
    rig, ds = rig_data
    pb = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor="shared", drift_order=1))
    assert pb.n_points == 60 and "base.rz" in pb.names and pb.blocks["point"].stop - pb.blocks["point"].start == 180
    x = pb.x0 + np.random.default_rng(1).normal(0, 0.02, pb.n_params)
    # the analytic derivatives on the raw rows (mm); the noise weighting is a fixed linear map on them
    _, J = pb.raw_residual_and_jacobian(x)
    h = 1e-6
    Jn = np.zeros_like(J)
    for k in range(pb.n_params):
        e = np.zeros(pb.n_params)
        e[k] = h
        Jn[:, k] = (pb._eval(x + e, jac=False, scaled=False)[0] - pb._eval(x - e, jac=False, scaled=False)[0]) / (2 * h)
    assert np.max(np.abs(J - Jn) / (np.abs(J).max(axis=0) + 1e-9)) < 1e-5
    np.testing.assert_allclose(pb.residual_and_jacobian(x)[1], pb.whiten(*pb.raw_residual_and_jacobian(x))[1])
    # batched residuals (population solvers) and mini-batches agree with the plain residual
    np.testing.assert_allclose(pb.residual_batch(np.stack([x, x]))[1], pb.residual(x))
    sub = pb.sample_subset(np.arange(0, 120, 3))
    assert sub.n_points == 20 and sub.residual(x).shape == (sub.n_rows,)


def test_kabsch_start_finds_the_tracker_frame(rig_data) -> None:
    rig, ds = rig_data
    pb = CalibrationProblem(ds, rig.nominal, ProblemConfig())
    e = pb.block_rms(pb.x0)["point"]
    assert e < 5.0  # nominal-model errors only, the 35° frame rotation is absorbed by R0


def test_points_calibrate_the_robot(rig_data) -> None:
    rig, ds = rig_data
    res = calibrate(ds, rig.nominal, CalibrationOptions(seed=0, drift="none", kinematics="identifiable",
                                                        config=ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005,
                                                                             sigma_P_mm=0.01)))
    assert res["base_transform"] is not None
    R = np.array(res["base_transform"]["rotation"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    q_hold, _ = rig.plan_poses(30, np.random.default_rng(9))
    rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    before = rms(tcp_distance_error(rig.nominal, rig.true, q_hold))
    after = rms(tcp_distance_error(RobotModel.from_dict({"dh": res["dh"]}), rig.true, q_hold))
    assert after < before / 20, (before, after)
    assert "point" in res["history"][-1]["block_rms"] and res["history"][-1]["block_rms"]["point"] < 0.05


def test_points_through_the_importer(rig_data, tmp_path) -> None:
    from robocal.io import load_dataset, write_csv

    _, ds = rig_data
    path = tmp_path / "tracker.csv"
    write_csv(ds, path)
    back = load_dataset(path)
    pb = CalibrationProblem(back, make_rig(seed=41).nominal, ProblemConfig())
    assert pb.n_points == 60
