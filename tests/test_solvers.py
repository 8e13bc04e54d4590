"""Every registered solver (robocal.solvers.available()) on the simulated rig, through the one interface.

Ground truth: robocal.sim.make_rig(seed=3) has known DH errors (~1 mm, ~0.1°). Each method is run the way the
pipeline runs it (robocal.calibrate.fit: set-up fit with nominal kinematics by LM, identifiability, then the method
from that start) on 60 samples per plane. Criteria:

- fair, gauge-free accuracy: the held-out TCP-to-TCP distance error (robocal.sim.tcp_distance_error) of the
  calibrated kinematics must be well below that of the nominal kinematics (every method), and cut at least
  5-fold by the gradient-based methods; the held-out cable error must drop below the start's (nominal kinematics
  with the set-up fitted on the same data);
- interface: result fields, history = nit + 1 records, callback stop, box bounds, seeded reproducibility;
- options: one frozen dataclass per solver; an unknown key or an invalid value is rejected with an exact message;
  ``loss``/``f_scale`` are accepted by every solver and change its result on glitchy data (closer to the truth for
  the gradient-based methods and the filters);
- the registry knows M1..M9; M9 (MCS + AMPC) is resolved, not silently aliased to a solver.

Also checks the vectorised evaluation the population solvers rely on (fk_batch, residual_batch, sample_subset,
ScaledView.cost_batch) against the reference per-vector path.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import numpy as np
import pytest

from robocal.calibrate import Fit, fit
from robocal.data import Dataset
from robocal.estimate import PIPELINE_MU0
from robocal.kinematics import fk_batch, fk_jacobian
from robocal.problem import CalibrationProblem, ProblemConfig
from robocal.sim import SimRig, make_rig, tcp_distance_error
from robocal.solvers import PAPER_IDS, SOLVERS, available, get_solver, resolve_method
from robocal.solvers.base import IterationRecord, SolverResult
from robocal.solvers.common import ScaledView

METHODS = available()
GRADIENT = ("lm", "ls", "ekf", "ukf", "ampc")
STOCHASTIC = ("pso", "sa", "pf")
# the paper's model (its 24 DH parameters, no Hayati tilt): M1–M8 are the paper's methods, compared on it; the tilt
# is tested in tests/test_kinematics.py and tests/test_tilt.py
CFG = ProblemConfig(anchor="shared", sigma_L_mm=0.02, sigma_D_mm=0.005, auto_weights=False, sigma_q_deg=0.0,
                    tilts=False)
COMMON = ("f_scale", "loss", "max_iter", "seed", "block_rms")
# the options each solver takes (user-facing: solver_options of the CLI / RESULT.json)
OPTIONS: dict[str, tuple[str, ...]] = {
    "lm": ("ftol", "gtol", "mu0", "xtol"),
    "ls": ("ftol", "gtol", "max_halvings", "xtol"),
    "ampc": ("adapt", "eta", "lam", "max_retries", "rho", "sweep", "tol"),
    "pso": ("cognitive", "ftol", "inertia", "n_particles", "patience", "radius", "setup_ang_deg", "setup_len_mm",
            "social", "v_max"),
    "sa": ("adapt", "cooling", "ftol", "n_chains", "patience", "setup_ang_deg", "setup_len_mm", "step0",
           "steps_per_level", "t0", "target_accept"),
    "ekf": ("batch_size", "ftol", "max_retries", "process_noise", "setup_ang_deg", "setup_len_mm"),
    "ukf": ("alpha", "batch_size", "beta", "ftol", "kappa", "max_retries", "process_noise", "setup_ang_deg",
            "setup_len_mm"),
    "pf": ("batch_size", "ess_target", "ftol", "inflation", "init_spread", "n_particles", "patience", "roughening",
           "setup_ang_deg", "setup_len_mm"),
}


def _valid(method: str) -> str:
    return ", ".join(sorted(OPTIONS[method] + COMMON))


def _seed_opts(method: str, seed: int) -> dict[str, Any]:
    # every solver takes a seed (the deterministic ones ignore it); LM gets the pipeline's initial damping, so that a
    # direct call reproduces the pipeline's fit
    return {"seed": seed, **({"mu0": PIPELINE_MU0} if method == "lm" else {})}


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
    # SA (M4) stops at its iteration budget well short of the optimum (as in the paper's Table III)
    bound = 0.8 if method == "sa" else 0.7
    assert calibrated < bound * nominal, f"{method}: TCP distance RMS {calibrated:.3f} mm vs nominal {nominal:.3f} mm"
    # held-out cable error below the start (nominal kinematics, set-up fitted on the same data)
    rc_start, _ = f.setup_problem.sample_residuals(f.setup_result.x, held_out)
    rc_fit, _ = f.problem.sample_residuals(res.x, held_out)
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
    assert set(res.history[0].block_rms) == {"cable", "cable_kept", "plane"}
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


@pytest.mark.parametrize("method", METHODS)
def test_stop_requested_by_the_callback_wins_over_convergence(method: str, fits: dict[str, Fit], rig: SimRig,
                                                             data: Dataset) -> None:
    """A callback that asks to stop on the last iteration a run would take anyway: status -1, not converged."""
    f = _fit(fits, rig, data, method)
    last = f.result.nit
    res = get_solver(method)(f.problem, f.setup_result.x, callback=lambda rec: rec.nit >= last, **_seed_opts(method, 0))
    assert res.status == -1 and res.nit == last and res.cost == f.result.cost


def test_lm_numbers_its_history_consecutively_across_rejected_steps(rig: SimRig) -> None:
    """A rejected LM step is not an iteration of the history (nit = record index, as for every solver)."""
    big = make_rig(seed=3, clean=True, dh_error_mm=3.0, dh_error_deg=0.5)  # large errors: LM rejects some steps
    prob = CalibrationProblem(big.dataset(20, seed=1)[0], big.nominal, CFG)
    res = get_solver("lm")(prob)
    assert res.nfev > res.nit + 1  # at least one step was rejected
    assert [h.nit for h in res.history] == list(range(res.nit + 1))


# --------------------------------------------------------------------------- options
def test_registry_has_the_paper_methods() -> None:
    assert METHODS == sorted(OPTIONS)
    assert {k: PAPER_IDS[k] for k in ("M1", "M2", "M3", "M4", "M5", "M6", "M7", "M8")} == {
        "M1": "pso", "M2": "ekf", "M3": "lm", "M4": "sa", "M5": "ukf", "M6": "ls", "M7": "pf", "M8": "ampc"}
    for mid, name in PAPER_IDS.items():
        if mid != "M9":
            assert get_solver(mid) is get_solver(name) is SOLVERS[name]
            assert get_solver(mid.lower()) is SOLVERS[name]


@pytest.mark.parametrize(("name", "expected"), [
    ("M9", ("ampc", True)), ("m9", ("ampc", True)), ("mcs-ampc", ("ampc", True)), ("M8", ("ampc", False)),
    ("ampc", ("ampc", False)), ("M3", ("lm", False)), ("LM", ("lm", False)), (" pso ", ("pso", False)),
])
def test_resolve_method(name: str, expected: tuple[str, bool]) -> None:
    assert resolve_method(name) == expected


def test_m9_is_not_silently_a_solver() -> None:
    """M9 = MCS + AMPC needs the pose selection: get_solver refuses it instead of returning AMPC (M8)."""
    for name in ("M9", "mcs-ampc"):
        with pytest.raises(ValueError) as exc:
            get_solver(name)
        assert str(exc.value) == (f"method {name!r} is MCS + AMPC (pose selection, then the 'ampc' solver), not a "
                                  f"solver; resolve_method({name!r}) gives ('ampc', True)")


@pytest.mark.parametrize("name", ["M10", "foo", "", "M0"])
def test_unknown_method(name: str) -> None:
    message = (f"unknown method {name!r}; choose one of ampc, ekf, lm, ls, pf, pso, sa, ukf, mcs-ampc or M1..M9")
    for fn in (resolve_method, get_solver):
        with pytest.raises(ValueError) as exc:
            fn(name)
        assert str(exc.value) == message


@pytest.mark.parametrize("method", METHODS)
def test_options_are_one_frozen_dataclass(method: str) -> None:
    solver = SOLVERS[method]
    opts = solver.options()
    assert dataclasses.is_dataclass(opts)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.max_iter = 3  # type: ignore[misc]
    assert solver.options.names() == tuple(sorted(OPTIONS[method] + COMMON))
    # the signature documents the options with their defaults (the benchmark looks for "seed" in it)
    params = inspect.signature(solver).parameters
    assert list(params)[:3] == ["problem", "x0", "callback"]
    assert {k: p.default for k, p in list(params.items())[3:]} == dataclasses.asdict(opts)
    assert opts.loss == "linear" and opts.f_scale == 3.0


@pytest.mark.parametrize("method", METHODS)
def test_unknown_option_rejected_with_exact_message(method: str, rig: SimRig, data: Dataset) -> None:
    prob = CalibrationProblem(data, rig.nominal, CFG)
    with pytest.raises(ValueError) as exc:
        get_solver(method)(prob, foo=1)
    assert str(exc.value) == f"{method}: unknown option 'foo' (valid: {_valid(method)})"
    with pytest.raises(ValueError) as exc:
        get_solver(method)(prob, max_iters=5, tolerance=1e-3)
    assert str(exc.value) == f"{method}: unknown options 'max_iters', 'tolerance' (valid: {_valid(method)})"


@pytest.mark.parametrize(("method", "kw", "message"), [
    ("lm", {"max_iter": 0}, "lm: max_iter must be an integer of at least 1, got 0"),
    ("lm", {"max_iter": 2.5}, "lm: max_iter must be an integer of at least 1, got 2.5"),
    ("lm", {"max_iter": "10"}, "lm: max_iter must be an integer of at least 1, got '10'"),
    ("lm", {"loss": "cauchy"}, "lm: loss must be one of linear, huber, soft_l1, got 'cauchy'"),
    ("lm", {"f_scale": 0.0}, "lm: f_scale must be a positive number, got 0.0"),
    ("lm", {"ftol": -1.0}, "lm: ftol must be a non-negative number, got -1.0"),
    ("lm", {"mu0": float("inf")}, "lm: mu0 must be a positive number, got inf"),
    ("ls", {"max_halvings": -1}, "ls: max_halvings must be an integer of at least 0, got -1"),
    ("ls", {"seed": -3}, "ls: seed must be an integer of at least 0, got -3"),
    ("ampc", {"rho": -1.0}, "ampc: rho must be a positive number, got -1.0"),
    ("ampc", {"lam": 0.0}, "ampc: lam must be a positive number, got 0.0"),
    ("ampc", {"eta": 2.0}, "ampc: eta must be below 2 (the multiplier update diverges otherwise), got 2.0"),
    ("ampc", {"tol": float("nan")}, "ampc: tol must be a positive number, got nan"),
    ("ampc", {"sweep": "jacobi"}, "ampc: sweep must be one of joint, gauss-seidel, got 'jacobi'"),
    ("ampc", {"adapt": "yes"}, "ampc: adapt must be True or False, got 'yes'"),
    ("ampc", {"max_retries": -1}, "ampc: max_retries must be an integer of at least 0, got -1"),
    ("pso", {"n_particles": 1}, "pso: n_particles must be an integer of at least 2, got 1"),
    ("pso", {"inertia": 0.5}, "pso: inertia must be two numbers (start, end), got 0.5"),
    ("pso", {"v_max": True}, "pso: v_max must be a positive number, got True"),
    ("sa", {"cooling": 1.0}, "sa: cooling must be between 0 and 1 (exclusive), got 1.0"),
    ("sa", {"target_accept": 0}, "sa: target_accept must be between 0 and 1 (exclusive), got 0"),
    ("ekf", {"process_noise": -1e-9}, "ekf: process_noise must be a non-negative number, got -1e-09"),
    ("ekf", {"batch_size": 0}, "ekf: batch_size must be an integer of at least 1, got 0"),
    ("ukf", {"alpha": 0.0}, "ukf: alpha must be a positive number, got 0.0"),
    ("ukf", {"beta": float("nan")}, "ukf: beta must be a finite number, got nan"),
    ("pf", {"inflation": 0.9}, "pf: inflation must be a number of at least 1, got 0.9"),
    ("pf", {"ess_target": 1.5}, "pf: ess_target must be between 0 and 1 (exclusive), got 1.5"),
])
def test_invalid_option_values_rejected_with_exact_message(method: str, kw: dict[str, Any], message: str,
                                                           rig: SimRig, data: Dataset) -> None:
    prob = CalibrationProblem(data, rig.nominal, CFG)
    with pytest.raises(ValueError) as exc:
        get_solver(method)(prob, **kw)
    assert str(exc.value) == message


@pytest.mark.parametrize("method", METHODS)
def test_start_point_checked_and_projected_onto_the_box(method: str, rig: SimRig, data: Dataset) -> None:
    prob = CalibrationProblem(data, rig.nominal, CFG)
    with pytest.raises(ValueError) as exc:
        get_solver(method)(prob, prob.x0[:-1])
    assert str(exc.value) == f"{method}: x0 must have shape ({prob.n_params},), got ({prob.n_params - 1},)"
    x0 = prob.x0.copy()
    x0[1] = prob.upper[1] + 5.0  # a DH length far outside its plausibility box
    res = get_solver(method)(prob, x0, callback=lambda rec: True)
    assert res.nit == 0 and np.all(res.x >= prob.lower) and np.all(res.x <= prob.upper)
    if method not in STOCHASTIC:  # the start itself (a population method returns its best initial member)
        assert res.x[1] == prob.upper[1]


def test_integral_floats_are_integers() -> None:
    """Options from JSON may carry 50.0 for 50."""
    opts = SOLVERS["pso"].options.parse("pso", {"max_iter": 50.0, "inertia": [0.8, 0.3]})
    assert opts.max_iter == 50 and isinstance(opts.max_iter, int) and opts.inertia == (0.8, 0.3)


# --------------------------------------------------------------------------- robust loss
@pytest.fixture(scope="module")
def glitchy() -> tuple[SimRig, Dataset, ProblemConfig, np.ndarray]:
    """3 % of the cable readings off by 3–6 mm (150–300 σ)."""
    rig = make_rig(5, glitch_rate=0.03, glitch_mm=3.0, clean=True)
    data = rig.dataset(60, seed=15)[0]
    cfg = ProblemConfig(anchor="shared", sigma_L_mm=rig.sigma_L_mm, sigma_D_mm=rig.sigma_D_mm, auto_weights=False,
                        sigma_q_deg=0.0)
    return rig, data, cfg, rig.plan_poses(30, np.random.default_rng(105))[0]


@pytest.mark.parametrize("method", METHODS)
def test_robust_loss_handled_by_every_solver(method: str,
                                             glitchy: tuple[SimRig, Dataset, ProblemConfig, np.ndarray]) -> None:
    rig, data, cfg, q = glitchy
    err: dict[str, float] = {}
    for loss in ("linear", "soft_l1"):
        f = fit(data, rig.nominal, cfg, "identifiable", method, loss=loss, f_scale=3.0, solver_options={"seed": 0})
        res = f.result
        # the cost the solver reports is the problem's cost under the loss it was given
        view = ScaledView(f.problem, res.x, loss=loss, f_scale=3.0)
        assert res.cost == pytest.approx(float(np.sum(view.robust(f.problem.residual(res.x))[0])), rel=1e-9)
        err[loss] = _rms(tcp_distance_error(f.problem.robot_of(res.x), rig.true, q))
    assert err["linear"] > 0.2  # the glitches spoil least squares
    if method in GRADIENT:  # the gradient solvers and the filters down-weight the glitches: back to the noise floor
        assert err["soft_l1"] < 0.1 * err["linear"], err
    else:
        assert err["soft_l1"] != err["linear"]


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
