"""Calibration problem: residual blocks, analytic Jacobian vs finite differences, set-up initialisation."""

from __future__ import annotations

import numpy as np
import pytest

from robocal.identifiability import analyse
from robocal.problem import CalibrationProblem, ProblemConfig, fit_anchor_linear
from robocal.sim import make_rig


@pytest.fixture(scope="module")
def sim_data():
    rig = make_rig(seed=4, per_plane_anchors=True)
    ds, _ = rig.dataset(25, seed=2)
    return rig, ds


def fd_jacobian(pb: CalibrationProblem, x: np.ndarray, h: float = 1e-6, raw: bool = False) -> np.ndarray:
    def f(v: np.ndarray) -> np.ndarray:
        return pb._eval(v, jac=False, scaled=False)[0] if raw else pb.residual(v)

    J = np.zeros((pb.n_rows, pb.n_params))
    for k in range(pb.n_params):
        e = np.zeros(pb.n_params)
        e[k] = h
        J[:, k] = (f(x + e) - f(x - e)) / (2 * h)
    return J


@pytest.mark.parametrize("anchor", ["shared", "per-plane"])
@pytest.mark.parametrize("drift", [0, 2])
def test_jacobian_matches_finite_differences(sim_data, anchor: str, drift: int) -> None:
    rig, ds = sim_data
    pb = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor=anchor, drift_order=drift))
    x = pb.x0 + np.random.default_rng(0).normal(0, 0.02, pb.n_params)
    # the analytic derivatives live in the raw rows (mm); the weighting (noise model) is a fixed linear map on them
    _, Jraw = pb.raw_residual_and_jacobian(x)
    Jn = fd_jacobian(pb, x, raw=True)
    scale = np.abs(Jraw).max(axis=0) + 1e-9
    assert np.max(np.abs(Jraw - Jn) / scale) < 1e-5
    _, J = pb.residual_and_jacobian(x)
    Jn = fd_jacobian(pb, x)
    scale = np.abs(J).max(axis=0) + 1e-9
    assert np.max(np.abs(J - Jn) / scale) < 1e-4


def test_parameter_names_and_layout(sim_data) -> None:
    rig, ds = sim_data
    pb = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor="per-plane", drift_order=1))
    assert pb.names[:2] == ("alpha1", "alpha2") and pb.names[23] == "theta6"
    assert "anchor[P2].z" in pb.names and "cable_offset[P3]" in pb.names
    assert "plane[P1].t1" in pb.names and "drift[P3].1" in pb.names
    assert pb.names[24:30] == tuple(f"beta{i}" for i in range(1, 7))
    assert pb.n_params == 30 + 3 * 4 + 3 * 3 + 3
    # the HSR-JR680's one parallel pair (J2 ∥ J3): its tilt is free, the other five are not part of the model
    assert [n for n, f in zip(pb.names[24:30], pb.free[24:30], strict=True) if f] == ["beta2"]
    std = CalibrationProblem(ds, rig.nominal, ProblemConfig(tilts=False))
    assert not std.free[24:30].any()
    assert set(pb.blocks) == {"cable", "plane", "prior", "drift_prior"}


def test_true_parameters_give_noise_level_residuals() -> None:
    rig = make_rig(seed=1, sigma_L_mm=0.0, sigma_D_mm=0.0, clean=True)
    ds, _ = rig.dataset(20, seed=0)
    pb = CalibrationProblem(ds, rig.true, ProblemConfig(anchor="shared"))
    x = pb.x0.copy()
    a = rig.anchors["P1"]
    x[pb.i_anchor:pb.i_anchor + 4] = [*a, rig.cable_offset_mm]
    for j, pl in enumerate(rig.planes):
        # express the true plane in the problem's tangent parametrisation
        v = pl.normal / (pl.normal @ pb.n0[j])
        x[pb.i_plane + 3 * j] = np.degrees(v @ pb.e1[j])
        x[pb.i_plane + 3 * j + 1] = np.degrees(v @ pb.e2[j])
        x[pb.i_plane + 3 * j + 2] = pl.offset_mm
    rc, rp = pb.sample_residuals(x)
    assert np.max(np.abs(rc)) < 1e-8 and np.max(np.abs(rp)) < 1e-8


def test_linear_anchor_fit_exact() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-300, 300, (40, 3)) + [1500, 0, 700]
    a = np.array([1200.0, -400.0, 250.0])
    L = np.linalg.norm(p - a, axis=1) - 75.0
    a_hat, o_hat = fit_anchor_linear(p, L)
    np.testing.assert_allclose(a_hat, a, atol=1e-6)
    assert abs(o_hat - 75.0) < 1e-6


def test_identifiability_names_the_gauge_freedoms(sim_data) -> None:
    rig, ds = sim_data
    pb = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor="shared"))
    rep = analyse(pb, pb.x0)
    fixed = {v.name for v in rep.fixed}
    # rotation about / translation along the first axis is absorbed by the free anchor and planes;
    # d2/d3 shift along parallel axes; θ6 turns the tool about its own axis with the TCP on it
    assert {"theta1", "d1", "theta6"} <= fixed
    assert len({"d2", "d3"} & fixed) == 1
    assert all(v.reason for v in rep.fixed)
    assert "cannot be separated" in next(v.reason for v in rep.verdicts if v.name == "d1")
    assert not rep.free[pb.names.index("theta1")]
    assert "fixed at nominal" in rep.markdown()


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="anchor must be 'shared' or 'per-plane'"):
        ProblemConfig(anchor="both")
    with pytest.raises(ValueError, match="sigma_L_mm must be a positive number"):
        ProblemConfig(sigma_L_mm=0)


def test_fk_cache_never_returns_stale_kinematics() -> None:
    """The per-thread FK cache (repeated evaluations of one DH vector) keys on the joint data's content."""
    from robocal.kinematics import fk_jacobian
    from robocal.problem import _FK

    rig = make_rig(seed=5)
    q = rig.plan_poses(10, np.random.default_rng(0))[0].copy()
    p1, _, J1, _ = _FK.get(rig.nominal, q, None, jac=True)
    assert not p1.flags.writeable and J1 is not None and not J1.flags.writeable
    q[3, 2] += 1.0  # the same array, changed in place: must not hit the entry of its old content
    p2, _, _, _ = _FK.get(rig.nominal, q, None, jac=False)
    want = fk_jacobian(rig.nominal, q)[0]
    np.testing.assert_allclose(p2, want, atol=1e-12)
    assert np.abs(p2[3] - p1[3]).max() > 1e-3
    other = rig.nominal.with_params(rig.nominal.params + 0.01)
    np.testing.assert_allclose(_FK.get(other, q, None, jac=True)[0], fk_jacobian(other, q)[0], atol=1e-12)
