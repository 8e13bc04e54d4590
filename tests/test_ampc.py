"""M8 AMPC (robocal.solvers.ampc): its equations one by one, and the solver against the reference LM on the
simulated rig and on HSR-P.

The contract every solver shares (result fields, history, callback stop, max_iter, options) is tested once for
all of them in tests/test_solvers.py; this file holds what is particular to AMPC. Fits go through the pipeline of
robocal.calibrate.fit: set-up-only LM, identifiability, then the solver from the set-up solution. On the simulated
rig the sensor noise is known, so the weights are fixed to it (``auto_weights=False``) and each fit is one solve.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocal.calibrate import Fit, fit, split_indices
from robocal.data import Dataset, concat
from robocal.kinematics import PRESETS, fk_batch
from robocal.problem import CalibrationProblem, ProblemConfig
from robocal.sim import SimRig, make_rig, tcp_distance_error
from robocal.solvers.ampc import AMPCOptions, AMPCState, solve_ampc
from robocal.solvers.common import ScaledView
from robocal.solvers.loop import start_point

EXTRA_KEYS = {"constraint_rms", "constraint_mean", "multiplier_norm", "lagrangian", "at_bound", "lam"}


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(v) ** 2)))


@dataclass(frozen=True)
class SimCase:
    rig: SimRig
    data: Dataset
    config: ProblemConfig
    q_hold: np.ndarray  # held-out poses for the TCP-to-TCP distance error

    def tcp_error(self, f: Fit) -> float:
        return rms(tcp_distance_error(f.problem.robot_of(f.result.x), self.rig.true, self.q_hold))

    def fit(self, method: str, config: ProblemConfig | None = None, **kw: Any) -> Fit:
        return fit(self.data, self.rig.nominal, config or self.config, "identifiable", method, **kw)


def _case(seed: int, per_plane: bool, **rig_kw: Any) -> SimCase:
    rig = make_rig(seed, per_plane_anchors=per_plane, clean=True, **rig_kw)
    data, _ = rig.dataset(160, seed=seed + 10)  # 480 samples on three planes
    cfg = ProblemConfig(anchor="per-plane" if per_plane else "shared", sigma_L_mm=rig.sigma_L_mm,
                        sigma_D_mm=rig.sigma_D_mm, auto_weights=False, sigma_q_deg=0.0)
    q_hold, _ = rig.plan_poses(40, np.random.default_rng(100 + seed))
    return SimCase(rig, data, cfg, q_hold)


@pytest.fixture(scope="module", params=[(3, False), (4, True)], ids=["shared-anchor", "per-plane-anchors"])
def case(request: pytest.FixtureRequest) -> SimCase:
    seed, per_plane = request.param
    return _case(seed, per_plane)


@pytest.fixture(scope="module")
def fits(case: SimCase) -> tuple[Fit, Fit]:
    return case.fit("lm"), case.fit("ampc")


@pytest.fixture(scope="module")
def sim() -> SimCase:
    return _case(3, False)


@pytest.fixture(scope="module")
def sim_lm(sim: SimCase) -> Fit:
    return sim.fit("lm")


@pytest.fixture(scope="module")
def sim_problem(sim_lm: Fit) -> tuple[CalibrationProblem, np.ndarray]:
    """The kinematic problem of the pipeline and its start point (the set-up-only solution)."""
    return sim_lm.problem, sim_lm.setup_result.x


# --------------------------------------------------------------------------- the equations, one method each
def _state(prob: CalibrationProblem, x0: np.ndarray, **kw: Any) -> AMPCState:
    opts = AMPCOptions(**kw)
    view = ScaledView(prob, start_point(prob, x0), loss=opts.loss, f_scale=opts.f_scale)
    return AMPCState.start(view, opts)


def _plane_moved(prob: CalibrationProblem, x0: np.ndarray, offset_mm: float, tilt_deg: float) -> np.ndarray:
    """x0 with every plane shifted along its normal and tilted (the set-up solution has them fitted)."""
    x = x0.copy()
    ip = prob.i_plane + 3 * np.arange(len(prob.plane_labels))
    x[ip] += tilt_deg
    x[ip + 2] += offset_mm
    return x


def _plane_sq(st: AMPCState, x: np.ndarray) -> np.ndarray:
    """Σ φ² per plane at x."""
    phi = st.plane_terms(st.lay.evaluate(x))[0]
    return np.bincount(st.lay.pj, weights=phi**2)


def test_start_state(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    st = _state(prob, x0)
    np.testing.assert_array_equal(st.point.x, x0)  # composing the start state gives the start back
    assert np.all(st.Gam == 0) and st.lam == 1e-9
    np.testing.assert_allclose(np.linalg.norm(st.gamma, axis=1), 1.0)
    n, c, _, _ = prob.plane_normals(x0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", n, st.W), c, atol=1e-9)  # W_j lies on plane j


def test_w_update_eq10_zeroes_the_mean_plane_residual(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    """(10) with Γ = 0 and no damping: W_j moves along γ_j until the weighted mean of φ on plane j is 0; only the
    plane offsets change."""
    prob, x0 = sim_problem
    x0 = _plane_moved(prob, x0, 0.05, 0.0)
    st = _state(prob, x0)
    assert np.min(np.abs(st.plane_terms(st.point)[2])) > 5.0  # mean φ in σ_D units
    s = st.w_update(st.point, 0.0)
    x = st.lay.compose(st.u, st.t, st.W + s[:, None] * st.gamma)
    np.testing.assert_allclose(st.plane_terms(st.lay.evaluate(x))[2], 0.0, atol=1e-9)
    changed = np.flatnonzero(x != x0)
    np.testing.assert_array_equal(changed, st.lay.ip + 2)


def test_gamma_update_eq11_is_a_gauss_newton_step_on_the_tilts(sim_lm: Fit) -> None:
    """(11) after (10), from the optimum with the planes moved: the tilt step takes Σφ² of every plane back to
    the dial noise (φ is nearly linear in small tilts), and turns γ without moving W_j off the plane."""
    prob, x_opt = sim_lm.problem, sim_lm.result.x
    st = _state(prob, _plane_moved(prob, x_opt, 0.05, 0.01))
    s = st.w_update(st.point, 0.0)
    W1 = st.W + s[:, None] * st.gamma
    x1 = st.lay.compose(st.u, st.t, W1)
    d = st.gamma_update(st.point, s, 0.0)
    assert np.all(np.abs(d) > 0)
    x2 = st.lay.compose(st.u, st.t + d, W1)
    before, after, optimum = _plane_sq(st, x1), _plane_sq(st, x2), _plane_sq(st, x_opt)
    assert np.all(before > 10 * optimum) and np.all(after < 1.01 * optimum)
    n2, c2, _, _ = prob.plane_normals(x2)
    np.testing.assert_allclose(np.einsum("ij,ij->i", n2, W1), c2, atol=1e-9)


def test_u_system_eq12_is_the_problem_normal_equations(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    """(12) at Γ = 0, ρ = 1: the Hessian and gradient in u are the Gauss–Newton normal equations of the problem's
    own weighted least squares (what LM solves), restricted to the kinematic and sensor block."""
    prob, x0 = sim_problem
    st = _state(prob, x0)
    view = st.lay.view
    _, r, J = view.linearize(np.zeros(view.n))
    kin = np.isin(view.idx, st.lay.uidx)
    H, g, _ = st.u_system(st.point)
    np.testing.assert_allclose(g, (J.T @ r)[kin], rtol=1e-9, atol=1e-9 * np.abs(g).max())
    np.testing.assert_allclose(H, (J.T @ J)[np.ix_(kin, kin)], rtol=1e-9, atol=1e-12)
    assert not np.allclose(st.u_system(st.point)[1], _state(prob, x0, rho=2.0).u_system(st.point)[1])


def test_multiplier_update_eq13(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    """(13): Γ_j ← Γ_j + η ρ mean_ω φ_ij, twice from the same point adds the same increment."""
    prob, x0 = sim_problem
    st = _state(prob, x0, eta=0.5, rho=2.0)
    phi, om, _ = st.plane_terms(st.point)
    pj = st.lay.pj
    expected = 0.5 * 2.0 * np.bincount(pj, weights=om * phi) / np.bincount(pj, weights=om)
    st.multiplier_update(st.point)
    np.testing.assert_allclose(st.Gam, expected, rtol=1e-12)
    st.multiplier_update(st.point)
    np.testing.assert_allclose(st.Gam, 2 * expected, rtol=1e-12)


def test_history_extras(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    res = solve_ampc(prob, x0)
    assert res.method == "ampc" and res.success
    for h in res.history:
        assert set(h.extra) == EXTRA_KEYS
    last = res.history[-1]
    assert last.extra["constraint_rms"] == pytest.approx(last.block_rms["plane"], rel=1e-9)
    assert res.history[0].extra["multiplier_norm"] == 0.0 and res.history[0].extra["lam"] == 1e-9
    assert res.cost < 1e-3 * res.history[0].cost


# --------------------------------------------------------------------------- accuracy and speed vs LM
def test_converges_to_the_noise_floor(case: SimCase, fits: tuple[Fit, Fit]) -> None:
    _, fa = fits
    res = fa.result
    assert res.success and res.status > 0, res.message
    last = res.history[-1]
    # 480 samples, ~40 parameters: the residual RMS sits just below the sensor noise
    assert 0.85 * case.rig.sigma_L_mm < last.block_rms["cable"] < 1.1 * case.rig.sigma_L_mm
    assert 0.85 * case.rig.sigma_D_mm < last.block_rms["plane"] < 1.1 * case.rig.sigma_D_mm
    # the multiplier's constraint (mean Φ per plane = 0) is met, and Φ itself is dial noise
    assert last.extra["constraint_mean"] < 1e-3 * case.rig.sigma_D_mm
    assert last.extra["constraint_rms"] == pytest.approx(last.block_rms["plane"], rel=1e-9)


def test_recovers_the_errors_as_well_as_lm(case: SimCase, fits: tuple[Fit, Fit]) -> None:
    fl, fa = fits
    nominal = rms(tcp_distance_error(case.rig.nominal, case.rig.true, case.q_hold))
    e_lm, e_ampc = case.tcp_error(fl), case.tcp_error(fa)
    assert e_ampc < 0.05 * nominal
    assert e_ampc <= 1.1 * e_lm
    # same fixed point as LM (ρ = 1: the problem's own weighted least squares)
    assert fa.result.cost == pytest.approx(fl.result.cost, rel=1e-7)


def test_needs_no_more_iterations_than_lm(case: SimCase, fits: tuple[Fit, Fit]) -> None:
    """AMPC against LM at the solver's own default damping (the M3 baseline); the pipeline's LM starts with less
    damping (robocal.estimate.PIPELINE_MU0) and is never slower than that baseline."""
    from robocal.solvers.lm import LMOptions

    fl, fa = fits
    baseline = case.fit("lm", solver_options={"mu0": LMOptions().mu0})
    assert fl.result.success and baseline.result.success
    assert fa.result.nit <= baseline.result.nit
    assert fl.result.nit <= baseline.result.nit
    assert fl.result.cost == pytest.approx(baseline.result.cost, rel=1e-7)


# --------------------------------------------------------------------------- bounds, loss, variants
def _gradient(prob: CalibrationProblem, x: np.ndarray) -> np.ndarray:
    """Gradient of the cost in the scaled free parameters at x (scaled at x)."""
    view = ScaledView(prob, x)
    _, r, J = view.linearize(np.zeros(view.n))
    return np.asarray(J.T @ r)


def test_box_bounds_respected(sim: SimCase) -> None:
    """A plausibility box much tighter than the injected errors: many DH parameters end on it."""
    cfg = ProblemConfig(anchor="shared", sigma_L_mm=sim.rig.sigma_L_mm, sigma_D_mm=sim.rig.sigma_D_mm,
                        auto_weights=False, sigma_q_deg=0.0, bound_len_mm=0.3, bound_ang_deg=0.03)
    fl, fa = sim.fit("lm", cfg), sim.fit("ampc", cfg)
    prob, res = fa.problem, fa.result
    assert res.success
    assert np.all(res.x >= prob.lower) and np.all(res.x <= prob.upper)
    on_bound = (res.x <= prob.lower) | (res.x >= prob.upper)
    assert on_bound.sum() >= 5
    assert res.history[-1].extra["at_bound"] == on_bound.sum()
    # first-order optimality on the box: the gradient vanishes for the parameters inside it and pushes the ones
    # on a bound outwards
    g, g0 = _gradient(prob, res.x), float(np.max(np.abs(_gradient(prob, fa.setup_result.x))))
    idx = np.flatnonzero(prob.free)
    at_lo, at_hi = res.x[idx] <= prob.lower[idx], res.x[idx] >= prob.upper[idx]
    inner = ~(at_lo | at_hi)
    assert np.max(np.abs(g[inner])) < 1e-6 * g0
    assert np.all(g[at_lo] >= -1e-6 * g0) and np.all(g[at_hi] <= 1e-6 * g0)
    assert res.cost <= fl.result.cost * (1 + 1e-9)
    # at the optimum in no more iterations than LM (a last sweep that lowers the cost by rounding noise, 1e-14
    # relative, comes and goes with the last bits of the Jacobian: not counted)
    reached = next(h.nit for h in res.history if abs(h.cost - res.cost) <= 1e-12 * res.cost)
    assert reached <= fl.result.nit


def test_robust_loss_matches_lm() -> None:
    """Cable glitches: with soft_l1 both solvers reach the same robust optimum, far better than least squares."""
    c = _case(5, False, glitch_rate=0.03)
    fl = c.fit("lm", loss="soft_l1", f_scale=3.0)
    fa = c.fit("ampc", loss="soft_l1", f_scale=3.0, solver_options={"loss": "soft_l1", "f_scale": 3.0})
    f_ls = c.fit("ampc")
    assert fa.result.success
    assert fa.result.cost == pytest.approx(fl.result.cost, rel=1e-6)
    assert c.tcp_error(fa) <= 1.1 * c.tcp_error(fl)
    assert c.tcp_error(fa) < 0.5 * c.tcp_error(f_ls)
    # with the robust loss AMPC's IRLS model takes about as many iterations as LM at the solver's own default damping
    # (the M3 baseline; the pipeline's LM, less damped, takes fewer)
    from robocal.solvers.lm import LMOptions

    baseline = c.fit("lm", loss="soft_l1", f_scale=3.0, solver_options={"mu0": LMOptions().mu0})
    assert fa.result.nit <= 1.25 * baseline.result.nit, (fa.result.nit, baseline.result.nit)
    assert fl.result.nit <= baseline.result.nit


def test_rho_weights_the_plane_block(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    base = solve_ampc(prob, x0).history[-1].block_rms
    stiff = solve_ampc(prob, x0, rho=10.0).history[-1].block_rms
    assert stiff["plane"] < base["plane"] and stiff["cable"] > base["cable"]


def test_without_plane_block_is_gauss_newton(sim: SimCase) -> None:
    cfg = ProblemConfig(anchor="shared", sigma_L_mm=sim.rig.sigma_L_mm, sigma_D_mm=sim.rig.sigma_D_mm,
                        auto_weights=False, sigma_q_deg=0.0, use_plane=False)
    fl, fa = sim.fit("lm", cfg), sim.fit("ampc", cfg)
    assert fa.result.success
    assert fa.result.cost == pytest.approx(fl.result.cost, rel=1e-7)
    assert all(h.extra["multiplier_norm"] == 0.0 and h.extra["constraint_rms"] == 0.0 for h in fa.result.history)


def test_point_rows_are_fitted_like_the_cable_rows(sim: SimCase) -> None:
    """3D tracker points: AMPC fits their rows with the cable rows and reaches LM's optimum (it used to leave
    them out of its model while reporting a cost that included them)."""
    ds = sim.data.subset(np.arange(0, len(sim.data), 4))
    p, _ = fk_batch(sim.rig.true.params[None], ds.q_deg)
    pts = p[0] + np.random.default_rng(0).normal(0.0, 0.01, p[0].shape)
    pts[1::2] = np.nan  # every other sample measured
    ds = replace(ds, extra=dict(ds.extra, x=pts[:, 0], y=pts[:, 1], z=pts[:, 2]))
    fl, fa = fit(ds, sim.rig.nominal, sim.config, "identifiable", "lm"), fit(ds, sim.rig.nominal, sim.config,
                                                                              "identifiable", "ampc")
    assert fa.problem.n_points > 0 and fa.result.success
    assert fa.result.cost == pytest.approx(fl.result.cost, rel=1e-7)
    assert fa.result.history[-1].block_rms["point"] == pytest.approx(fl.result.history[-1].block_rms["point"],
                                                                     rel=1e-5)


def test_fixed_lambda_as_in_the_paper(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    ref = solve_ampc(prob, x0)
    res = solve_ampc(prob, x0, adapt=False)
    assert res.success
    assert res.cost == pytest.approx(ref.cost, rel=1e-7)
    assert res.nfev == res.nit + 1  # no step redone
    assert all(h.extra["lam"] == 1e-9 for h in res.history)


def test_literal_gauss_seidel_sweep_is_slow(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    """(10), (11), (12) one after the other, as printed: it descends, but far slower than the joint step."""
    prob, x0 = sim_problem
    joint = solve_ampc(prob, x0)
    gs = solve_ampc(prob, x0, sweep="gauss-seidel", max_iter=20)
    assert gs.status == 0 and gs.nit == 20 and len(gs.history) == 21
    assert np.all(gs.x >= prob.lower) and np.all(gs.x <= prob.upper)
    costs = [h.cost for h in gs.history]
    assert costs[-1] < 1e-2 * costs[0]
    assert gs.cost > 1.05 * joint.cost  # not converged after 20 sweeps; the joint step was, in fewer


# --------------------------------------------------------------------------- HSR-P
def _load_hsrp(path: Path) -> Dataset:
    try:
        from robocal.io import load_dataset
    except ImportError:  # robocal.io not there: the sheets as published, obvious entry errors dropped
        import pandas as pd

        parts = []
        for sheet, frame in pd.read_excel(path, sheet_name=None).items():
            a = frame.apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
            ok = np.isfinite(a).all(axis=1) & (np.abs(a[:, 7]) < 20)
            parts.append(Dataset.from_arrays(a[ok, :6], a[ok, 6], a[ok, 7], [str(sheet)] * int(ok.sum()),
                                             order=np.flatnonzero(ok).astype(float)))
        return concat(parts)
    return load_dataset(path, exclude_outliers=True)


@pytest.fixture(scope="module")
def hsrp(hsrp_path: Path) -> Dataset:
    return _load_hsrp(hsrp_path)


def _hsrp_fits(ds: Dataset, seed: int, loss: str, lm_options: dict[str, Any]) -> tuple[Fit, Fit, Dataset]:
    train, test = split_indices(ds, 0.2, seed, per_plane=200)  # the paper's protocol: 200 per plane, 4:1
    robot = PRESETS["HSR-JR680"]
    cfg = ProblemConfig(sigma_q_deg=0.0)  # AMPC weights each row by its own σ: without joint noise, the same problem
    fl = fit(ds.subset(train), robot, cfg, "identifiable", "lm", loss=loss, solver_options=lm_options)
    fa = fit(ds.subset(train), robot, cfg, "identifiable", "ampc", loss=loss, solver_options={"loss": loss})
    return fl, fa, ds.subset(test)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hsrp_robust_not_worse_than_lm(hsrp: Dataset, seed: int) -> None:
    fl, fa, test = _hsrp_fits(hsrp, seed, "soft_l1", {})
    assert fl.result.success and fa.result.success
    e_lm = rms(fl.problem.sample_residuals(fl.result.x, test)[0])
    e_ampc = rms(fa.problem.sample_residuals(fa.result.x, test)[0])
    assert e_ampc <= 1.02 * e_lm
    assert fa.result.nit <= fl.result.nit


@pytest.mark.parametrize("seed", [1, 2])
def test_hsrp_least_squares_same_optimum_as_converged_lm(hsrp: Dataset, seed: int) -> None:
    """With the plain least-squares loss LM needs hundreds of steps here (its default 100 stop it early, which
    on these glitchy splits happens to predict better); run to convergence it reaches AMPC's optimum."""
    fl, fa, test = _hsrp_fits(hsrp, seed, "linear", {"max_iter": 3000})
    assert fl.result.success and fa.result.success
    e_lm = rms(fl.problem.sample_residuals(fl.result.x, test)[0])
    e_ampc = rms(fa.problem.sample_residuals(fa.result.x, test)[0])
    assert e_ampc <= 1.02 * e_lm
    assert fa.result.cost <= fl.result.cost * (1 + 1e-6)
    assert fa.result.nit <= fl.result.nit
