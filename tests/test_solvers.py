"""Every registered solver (robocal.solvers.available()) on the simulated rig, through the one interface.

Ground truth: robocal.sim.make_rig(seed=3) has known DH errors (~1 mm, ~0.1°). Each method is run the way the
pipeline runs it (robocal.calibrate.fit: set-up fit with nominal kinematics by LM, identifiability, then the method
from that start) on 60 samples per plane. Criteria:

- fair, gauge-free accuracy: the held-out TCP-to-TCP distance error (robocal.sim.tcp_distance_error) of the
  calibrated kinematics must be well below that of the nominal kinematics (every method), and cut at least
  5-fold by the gradient-based methods; the held-out cable error must drop below the start's (nominal kinematics
  with the set-up fitted on the same data);
- interface: result fields, history = nit + 1 records, callback stop, box bounds, seeded reproducibility.

Also checks the vectorised evaluation the population solvers rely on (fk_batch, residual_batch, sample_subset,
ScaledView.cost_batch) against the reference per-vector path.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import pytest

from robocal.calibrate import Fit, fit
from robocal.data import Dataset
from robocal.kinematics import fk_batch, fk_jacobian
from robocal.problem import CalibrationProblem, ProblemConfig
from robocal.sim import SimRig, make_rig, tcp_distance_error
from robocal.solvers import available, get_solver
from robocal.solvers.base import IterationRecord, SolverResult
from robocal.solvers.common import ScaledView

METHODS = available()
GRADIENT = ("lm", "ls", "ekf", "ukf", "ampc")
STOCHASTIC = ("pso", "sa", "pf")
CFG = ProblemConfig(anchor="shared", sigma_L_mm=0.02, sigma_D_mm=0.005, auto_weights=False, sigma_q_deg=0.0)


def _accepts_seed(method: str) -> bool:
    params = inspect.signature(get_solver(method)).parameters
    return "seed" in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _seed_opts(method: str, seed: int) -> dict[str, Any]:
    return {"seed": seed} if _accepts_seed(method) else {}


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v**2)))


@pytest.fixture(scope="module")
def rig() -> SimRig:
    return make_rig(seed=3, clean=True)


@pytest.fixture(scope="module")
def data(rig: SimRig) -> Dataset:
    return rig.dataset(60, seed=1)[0]


@pytest.fixture(scope="module")
def held_out(rig: SimRig) -> Dataset:
    return rig.dataset(20, seed=2)[0]


@pytest.fixture(scope="module")
def q_check(rig: SimRig) -> np.ndarray:
    return rig.plan_poses(30, np.random.default_rng(99))[0]


@pytest.fixture(scope="module")
def fits(rig: SimRig, data: Dataset) -> dict[str, Fit]:
    """One pipeline fit per method, computed on first use and shared by the tests."""
    return {}


def _fit(fits: dict[str, Fit], rig: SimRig, data: Dataset, method: str) -> Fit:
    if method not in fits:
        fits[method] = fit(data, rig.nominal, CFG, "identifiable", method, solver_options=_seed_opts(method, 0))
    return fits[method]


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("method", METHODS)
def test_improves_on_nominal_kinematics(method: str, fits: dict[str, Fit], rig: SimRig, data: Dataset,
                                        held_out: Dataset, q_check: np.ndarray) -> None:
    f = _fit(fits, rig, data, method)
    res = f.result
    nominal = _rms(tcp_distance_error(rig.nominal, rig.true, q_check))
    calibrated = _rms(tcp_distance_error(f.problem.robot_of(res.x), rig.true, q_check))
    assert nominal > 1.5  # the injected errors are visible
    assert calibrated < 0.7 * nominal, f"{method}: TCP distance RMS {calibrated:.3f} mm vs nominal {nominal:.3f} mm"
    # held-out cable error below the start (nominal kinematics, set-up fitted on the same data)
    rc_start, _ = f.setup_problem.predict(f.setup_result.x, held_out)
    rc_fit, _ = f.problem.predict(res.x, held_out)
    assert _rms(rc_fit) < 0.8 * _rms(rc_start)
    assert res.cost < res.history[0].cost


@pytest.mark.parametrize("method", [m for m in GRADIENT if m in METHODS])
def test_gradient_methods_recover_injected_errors(method: str, fits: dict[str, Fit], rig: SimRig, data: Dataset,
                                                  q_check: np.ndarray) -> None:
    f = _fit(fits, rig, data, method)
    nominal = _rms(tcp_distance_error(rig.nominal, rig.true, q_check))
    calibrated = _rms(tcp_distance_error(f.problem.robot_of(f.result.x), rig.true, q_check))
    assert calibrated * 5.0 <= nominal, f"{method}: {calibrated:.4f} mm vs nominal {nominal:.3f} mm"


@pytest.mark.parametrize("method", ["ls", "ekf", "ukf"])
def test_ls_and_kalman_filters_reach_the_least_squares_optimum(method: str, fits: dict[str, Fit], rig: SimRig,
                                                               data: Dataset) -> None:
    lm_cost = _fit(fits, rig, data, "lm").result.cost
    cost = _fit(fits, rig, data, method).result.cost
    assert cost <= 1.05 * lm_cost, f"{method}: cost {cost:.1f} vs LM {lm_cost:.1f}"


# --------------------------------------------------------------------------- interface
@pytest.mark.parametrize("method", METHODS)
def test_result_fields_and_history(method: str, fits: dict[str, Fit], rig: SimRig, data: Dataset) -> None:
    f = _fit(fits, rig, data, method)
    res, prob = f.result, f.problem
    assert isinstance(res, SolverResult)
    assert res.x.shape == (prob.n_params,) and np.all(np.isfinite(res.x))
    assert len(res.history) == res.nit + 1
    assert all(isinstance(h, IterationRecord) for h in res.history)
    assert [h.nit for h in res.history] == list(range(res.nit + 1))
    assert set(res.history[0].block_rms) == {"cable", "plane"}
    assert res.history[-1].cost == pytest.approx(res.cost)
    assert res.cost == pytest.approx(0.5 * float(np.sum(prob.residual(res.x) ** 2)), rel=1e-9)
    assert res.success == (res.status > 0) and res.status in (-2, -1, 0, 1, 2, 3)
    assert res.message and res.nfev >= res.nit and res.time_s > 0
    assert np.all(np.diff([h.time_s for h in res.history]) >= 0)
    np.testing.assert_array_equal(res.x[~prob.free], f.setup_result.x[~prob.free])  # fixed parameters untouched


@pytest.mark.parametrize("method", METHODS)
def test_callback_sees_every_iteration_and_can_stop(method: str, fits: dict[str, Fit], rig: SimRig,
                                                    data: Dataset) -> None:
    f = _fit(fits, rig, data, method)
    solver = get_solver(method)
    seen: list[IterationRecord] = []

    def stop_after_one(rec: IterationRecord) -> bool:
        seen.append(rec)
        return rec.nit >= 1

    res = solver(f.problem, f.setup_result.x, callback=stop_after_one, **_seed_opts(method, 0))
    assert res.status == -1 and res.message == "stopped by callback" and not res.success
    assert res.nit == 1 and len(res.history) == 2
    assert [r.nit for r in seen] == [0, 1] and seen[-1] == res.history[-1]
    res0 = solver(f.problem, f.setup_result.x, callback=lambda rec: True, **_seed_opts(method, 0))
    assert res0.status == -1 and res0.nit == 0
    np.testing.assert_allclose(res0.x, f.setup_result.x)


@pytest.mark.parametrize("method", METHODS)
def test_bounds_respected(method: str, rig: SimRig) -> None:
    """Plausibility box far tighter than the injected errors: every solution stays inside it."""
    ds = rig.dataset(20, seed=4)[0]
    cfg = ProblemConfig(anchor="shared", sigma_L_mm=0.02, sigma_D_mm=0.005, auto_weights=False, sigma_q_deg=0.0,
                        bound_len_mm=0.2, bound_ang_deg=0.02)
    f = fit(ds, rig.nominal, cfg, "identifiable", method, solver_options=_seed_opts(method, 0))
    x, prob = f.result.x, f.problem
    assert np.all(x >= prob.lower - 1e-9) and np.all(x <= prob.upper + 1e-9)
    at_bound = np.isclose(x, prob.lower) | np.isclose(x, prob.upper)
    assert method in STOCHASTIC or at_bound[:24].any()  # the deterministic ones are pushed onto the box


@pytest.mark.parametrize("method", METHODS)
def test_seeded_reproducibility(method: str, fits: dict[str, Fit], rig: SimRig, data: Dataset) -> None:
    f = _fit(fits, rig, data, method)
    again = get_solver(method)(f.problem, f.setup_result.x, **_seed_opts(method, 0))
    np.testing.assert_array_equal(again.x, f.result.x)
    assert [h.cost for h in again.history] == [h.cost for h in f.result.history]
    if method in STOCHASTIC:
        other = get_solver(method)(f.problem, f.setup_result.x, seed=1)
        assert not np.array_equal(other.x, f.result.x)


@pytest.mark.parametrize("method", METHODS)
def test_max_iter_limit_is_status_zero(method: str, fits: dict[str, Fit], rig: SimRig, data: Dataset) -> None:
    f = _fit(fits, rig, data, method)
    res = get_solver(method)(f.problem, f.setup_result.x, max_iter=1, **_seed_opts(method, 0))
    assert res.nit <= 1
    if res.status == 0:
        assert "max_iter" in res.message and not res.success
    with pytest.raises(ValueError, match="max_iter"):
        get_solver(method)(f.problem, f.setup_result.x, max_iter=0)


# --------------------------------------------------------------------------- vectorised evaluation
@pytest.mark.parametrize("anchor,drift,use_plane", [("shared", 0, True), ("per-plane", 2, True), ("shared", 1, False)])
def test_residual_batch_and_sample_subset_match_reference(anchor: str, drift: int, use_plane: bool) -> None:
    rig = make_rig(seed=5, per_plane_anchors=anchor == "per-plane", clean=True)
    ds = rig.dataset(15, seed=0)[0]
    prob = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor=anchor, drift_order=drift, use_plane=use_plane))
    free = prob.free.copy()
    free[[3, 12]] = False
    prob = prob.with_free(free)
    rng = np.random.default_rng(0)
    X = prob.x0 + rng.normal(0.0, 0.3, (5, prob.n_params))
    R = prob.residual_batch(X)
    for x, r in zip(X, R, strict=True):
        ref, _ = prob.residual_and_jacobian(x)  # the fk_jacobian path
        np.testing.assert_allclose(r, ref, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(prob.residual(x), ref, rtol=1e-9, atol=1e-8)
    idx = np.array([1, 4, 17, 30, 44])
    sub = prob.sample_subset(idx)
    rows = np.concatenate([idx, ds.q_deg.shape[0] + idx]) if use_plane else idx
    r_sub, J_sub = sub.residual_and_jacobian(X[0])
    r_full, J_full = prob.residual_and_jacobian(X[0])
    assert sub.n_rows == sub.data_rows + (prob.n_rows - prob.data_rows) and sub.data_rows == rows.size
    np.testing.assert_array_equal(r_sub[: sub.data_rows], r_full[rows])
    np.testing.assert_array_equal(r_sub[sub.data_rows:], r_full[prob.data_rows:])
    np.testing.assert_array_equal(J_sub[: sub.data_rows], J_full[rows])
    np.testing.assert_allclose(sub.residual_batch(X), np.stack([sub.residual(x) for x in X]), rtol=1e-12, atol=1e-10)
    with pytest.raises(ValueError, match="expected shape"):
        prob.residual_batch(X[:, :-1])


def test_fk_batch_matches_fk_jacobian() -> None:
    rig = make_rig(seed=0, clean=True)
    rng = np.random.default_rng(1)
    q = rng.uniform(-120.0, 120.0, (25, 6))
    X = rig.nominal.params + rng.normal(0.0, 0.5, (4, 24))
    p, z = fk_batch(X, q)
    assert p.shape == (4, 25, 3) and z.shape == (4, 25, 3)
    for k in range(4):
        pk, zk, _, _ = fk_jacobian(rig.nominal.with_params(X[k]), q)
        np.testing.assert_allclose(p[k], pk, atol=1e-9)
        np.testing.assert_allclose(z[k], zk, atol=1e-12)


@pytest.mark.parametrize("loss", ["linear", "huber", "soft_l1"])
def test_cost_batch_matches_cost(loss: str, rig: SimRig, data: Dataset) -> None:
    prob = CalibrationProblem(data, rig.nominal, CFG)
    view = ScaledView(prob, prob.x0, loss=loss, f_scale=2.0)
    U = np.random.default_rng(2).normal(0.0, 50.0, (6, view.n))
    before = view.nfev
    c = view.cost_batch(U)
    assert view.nfev == before + 6
    np.testing.assert_allclose(c, [view.cost(u) for u in U], rtol=1e-10)
