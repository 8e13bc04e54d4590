"""M8 AMPC (robocal.solvers.ampc) against the reference LM on the simulated rig and on HSR-P.

Everything goes through the pipeline of robocal.calibrate.fit: set-up-only LM, identifiability, then the solver
from the set-up solution. On the simulated rig the sensor noise is known, so the weights are fixed to it
(``auto_weights=False``) and each fit is one solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocal.calibrate import Fit, fit, split_indices
from robocal.data import Dataset, concat
from robocal.kinematics import PRESETS
from robocal.problem import CalibrationProblem, ProblemConfig
from robocal.sim import SimRig, make_rig, tcp_distance_error
from robocal.solvers import get_solver
from robocal.solvers.ampc import solve_ampc
from robocal.solvers.base import IterationRecord
from robocal.solvers.common import ScaledView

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
def sim_problem(sim: SimCase) -> tuple[CalibrationProblem, np.ndarray]:
    """The kinematic problem of the pipeline and its start point (the set-up-only solution)."""
    f = sim.fit("lm")
    return f.problem, f.setup_result.x


# --------------------------------------------------------------------------- registry and options
def test_registered_under_its_names() -> None:
    assert get_solver("ampc") is solve_ampc
    assert get_solver("M8") is solve_ampc
    assert get_solver("M9") is solve_ampc  # MCS + AMPC: the pipeline selects, AMPC solves


@pytest.mark.parametrize(("kw", "message"), [
    ({"max_iter": 0}, "max_iter must be at least 1, got 0"),
    ({"rho": -1.0}, "rho must be a positive number, got -1.0"),
    ({"lam": 0.0}, "lam must be a positive number, got 0.0"),
    ({"eta": 2.0}, "eta must be below 2 (the multiplier update diverges otherwise), got 2.0"),
    ({"tol": float("nan")}, "tol must be a positive number, got nan"),
    ({"sweep": "jacobi"}, "sweep must be one of joint, gauss-seidel, got 'jacobi'"),
    ({"loss": "cauchy"}, "loss must be one of linear, huber, soft_l1, got 'cauchy'"),
])
def test_invalid_options_raise(sim_problem: tuple[CalibrationProblem, np.ndarray], kw: dict[str, Any],
                               message: str) -> None:
    prob, x0 = sim_problem
    with pytest.raises(ValueError) as exc:
        solve_ampc(prob, x0, **kw)
    assert str(exc.value) == message


def test_unknown_options_are_ignored(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    ref = solve_ampc(prob, x0)
    res = solve_ampc(prob, x0, ftol=1e-3, xtol=1.0, mu0=5.0)  # LM options: no effect
    assert res.nit == ref.nit and res.cost == ref.cost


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


def test_needs_no_more_iterations_than_lm(fits: tuple[Fit, Fit]) -> None:
    fl, fa = fits
    assert fl.result.success
    assert fa.result.nit <= fl.result.nit


# --------------------------------------------------------------------------- result, history, callback
def test_history_one_record_per_iteration(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    res = solve_ampc(prob, x0)
    assert res.method == "ampc"
    assert len(res.history) == res.nit + 1
    assert [h.nit for h in res.history] == list(range(res.nit + 1))
    assert res.nfev >= res.nit + 1
    for h in res.history:
        assert set(h.extra) == EXTRA_KEYS
        assert np.isfinite(h.cost) and set(h.block_rms) == {"cable", "plane"}
    times = [h.time_s for h in res.history]
    assert times == sorted(times) and res.time_s >= times[-1]
    assert res.history[0].cost == pytest.approx(0.5 * float(np.sum(prob.residual(x0) ** 2)), rel=1e-9)
    # the returned x is the problem's full vector and its residual is the one AMPC reported
    assert res.x.shape == (prob.n_params,)
    assert res.cost == res.history[-1].cost == pytest.approx(0.5 * float(np.sum(prob.residual(res.x) ** 2)), rel=1e-9)
    assert res.history[-1].block_rms == prob.block_rms(res.x)
    assert res.cost < 1e-3 * res.history[0].cost
    # fixed parameters stay where they were
    assert np.array_equal(res.x[~prob.free], x0[~prob.free])


def test_callback_stops(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    seen: list[IterationRecord] = []

    def stop_at_two(rec: IterationRecord) -> bool:
        seen.append(rec)
        return rec.nit == 2

    res = solve_ampc(prob, x0, callback=stop_at_two)
    assert res.status == -1 and not res.success
    assert res.message == "stopped by callback"
    assert res.nit == 2 and len(res.history) == 3
    assert [r.nit for r in seen] == [0, 1, 2]
    assert seen[-1] is res.history[-1]
    assert res.cost == res.history[-1].cost


def test_callback_can_stop_at_the_start(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    res = solve_ampc(prob, x0, callback=lambda rec: True)
    assert res.status == -1 and res.nit == 0 and len(res.history) == 1
    assert np.array_equal(res.x, x0)


def test_max_iter_is_a_status_not_an_exception(sim_problem: tuple[CalibrationProblem, np.ndarray]) -> None:
    prob, x0 = sim_problem
    res = solve_ampc(prob, x0, max_iter=2)
    assert res.status == 0 and res.nit == 2 and res.message == "reached max_iter=2"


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
    assert res.nit <= fl.result.nit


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
    assert fa.result.nit <= fl.result.nit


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
    e_lm = rms(fl.problem.predict(fl.result.x, test)[0])
    e_ampc = rms(fa.problem.predict(fa.result.x, test)[0])
    assert e_ampc <= 1.02 * e_lm
    assert fa.result.nit <= fl.result.nit


@pytest.mark.parametrize("seed", [1, 2])
def test_hsrp_least_squares_same_optimum_as_converged_lm(hsrp: Dataset, seed: int) -> None:
    """With the plain least-squares loss LM needs hundreds of steps here (its default 100 stop it early, which
    on these glitchy splits happens to predict better); run to convergence it reaches AMPC's optimum."""
    fl, fa, test = _hsrp_fits(hsrp, seed, "linear", {"max_iter": 3000})
    assert fl.result.success and fa.result.success
    e_lm = rms(fl.problem.predict(fl.result.x, test)[0])
    e_ampc = rms(fa.problem.predict(fa.result.x, test)[0])
    assert e_ampc <= 1.02 * e_lm
    assert fa.result.cost <= fl.result.cost * (1 + 1e-6)
    assert fa.result.nit <= fl.result.nit
