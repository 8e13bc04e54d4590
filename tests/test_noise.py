"""The noise model: joint gains, whitening, variance components (Förstner / ML), floors, robustness, EB prior."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robocal.estimate import fit, setup_only
from robocal.noise import NoiseLevels, component_step, levels_of, settle_at
from robocal.problem import CalibrationProblem, ProblemConfig
from robocal.sim import make_rig
from robocal.solvers.lm import solve_lm

STATED_LOW = dict(sigma_L_mm=0.001, sigma_D_mm=0.0005, sigma_q_deg=0.0001)  # floors well below the truth


def _settled(rig_kw: dict, n: int = 150, seed: int = 0, method: str = "forstner", **cfg: object) -> NoiseLevels:
    rig = make_rig(seed, clean=True, **rig_kw)
    ds, _ = rig.dataset(n, seed=seed + 1, tilt_deg=20.0)
    # the true kinematics: the components then measure the noise alone
    prob = CalibrationProblem(ds, rig.true, ProblemConfig(anchor="shared", auto_weights=False, **{**STATED_LOW, **cfg}))
    sp = setup_only(prob)
    x = solve_lm(sp, loss="soft_l1").x  # a robust fit: the components' mask then leaves the glitches out
    stated = levels_of(prob)
    p2, _, _ = settle_at(sp, x, stated, method=method)
    return levels_of(p2)


def test_joint_gains_match_finite_differences() -> None:
    rig = make_rig(2, clean=True)
    ds, _ = rig.dataset(10, seed=1, tilt_deg=15.0)
    prob = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor="shared"))
    x = prob.x0
    gc, gp = prob.joint_gains(x)
    h = 1e-4
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        refs = {pl: prob.n0[k] for k, pl in enumerate(prob.plane_labels)}  # the same plane chart
        up = CalibrationProblem(replace(ds, q_deg=ds.q_deg + dq), rig.nominal, prob.config, plane_refs=refs)
        dn = CalibrationProblem(replace(ds, q_deg=ds.q_deg - dq), rig.nominal, prob.config, plane_refs=refs)
        rc_u, rp_u = up.sample_residuals(x)
        rc_d, rp_d = dn.sample_residuals(x)
        np.testing.assert_allclose((rc_u - rc_d) / (2 * h), gc[:, j], atol=1e-5 * (1 + np.abs(gc[:, j]).max()))
        np.testing.assert_allclose((rp_u - rp_d) / (2 * h), gp[:, j], atol=1e-5 * (1 + np.abs(gp[:, j]).max()))


def test_whitening_makes_each_pair_unit_covariance() -> None:
    rig = make_rig(3, clean=True)
    ds, _ = rig.dataset(20, seed=1, tilt_deg=15.0)
    prob = CalibrationProblem(ds, rig.nominal, ProblemConfig(sigma_q_deg=0.003))
    C = prob.sample_covariance(*prob.noise)
    W = prob.whitening()
    WCW = W @ C @ W.transpose(0, 2, 1)
    np.testing.assert_allclose(WCW, np.broadcast_to(np.eye(2), WCW.shape), atol=1e-9)
    # the plane rows stay the pure constraint Φ/σ_p (what AMPC's multipliers act on)
    assert np.all(W[:, 1, 0] == 0.0)


def test_sensor_noise_recovered_without_joint_noise() -> None:
    lv = _settled({"sigma_L_mm": 0.03, "sigma_D_mm": 0.01}, sigma_q_deg=0.0)
    assert lv.sigma_L_mm == pytest.approx(0.03, rel=0.15)
    assert lv.sigma_D_mm == pytest.approx(0.01, rel=0.15)


def test_repeatability_recovered_when_it_dominates() -> None:
    lv = _settled({"sigma_q_deg": 0.004})
    assert lv.sigma_q_deg[0] == pytest.approx(0.004, rel=0.15)


def test_ml_and_forstner_agree_and_ml_is_not_larger() -> None:
    f = _settled({"sigma_L_mm": 0.03, "sigma_D_mm": 0.01}, sigma_q_deg=0.0, method="forstner")
    m = _settled({"sigma_L_mm": 0.03, "sigma_D_mm": 0.01}, sigma_q_deg=0.0, method="ml")
    assert m.sigma_L_mm <= f.sigma_L_mm * (1 + 1e-9) and m.sigma_L_mm == pytest.approx(f.sigma_L_mm, rel=0.1)


def test_never_below_the_stated_noise() -> None:
    lv = _settled({"sigma_L_mm": 0.01, "sigma_D_mm": 0.002}, sigma_L_mm=0.05, sigma_D_mm=0.02, sigma_q_deg=0.0)
    assert lv.sigma_L_mm == 0.05 and lv.sigma_D_mm == 0.02


def test_glitches_do_not_inflate_the_cable_noise() -> None:
    clean = _settled({"sigma_L_mm": 0.03}, sigma_q_deg=0.0)
    glitchy = _settled({"sigma_L_mm": 0.03, "glitch_rate": 0.03, "glitch_mm": 5.0}, sigma_q_deg=0.0)
    assert glitchy.sigma_L_mm == pytest.approx(clean.sigma_L_mm, rel=0.2)


def test_component_step_reports_redundancy_summing_to_the_rows() -> None:
    rig = make_rig(4, clean=True, sigma_q_deg=0.002)
    ds, _ = rig.dataset(60, seed=2, tilt_deg=15.0)
    prob = CalibrationProblem(ds, rig.true, ProblemConfig(anchor="shared", auto_weights=False))
    sp = setup_only(prob)
    x = solve_lm(sp).x
    raw_r, raw_J = sp.raw_residual_and_jacobian(x)
    step = component_step(sp, raw_r, raw_J, levels_of(sp))
    total = sum(v for k, v in step.redundancy.items() if not k.startswith("prior"))
    n_free = int(sp.free.sum())
    # the redundancy of the data rows is what the free parameters leave of them
    assert total == pytest.approx(sp.data_rows - n_free, rel=0.02)


def test_final_fit_reports_its_noise_estimate() -> None:
    rig = make_rig(5, sigma_q_deg=0.002)
    ds, _ = rig.dataset(80, seed=3, tilt_deg=15.0)
    f = fit(ds, rig.nominal, ProblemConfig(anchor="shared", drift_order=1), "identifiable", loss="tukey",
            prior="auto")
    est = f.noise
    assert est is not None and est.converged and est.iterations >= 2
    assert est.levels.sigma_q_deg[0] == pytest.approx(0.002, rel=0.3)
    d = est.to_dict()
    assert set(d["redundancy"]) >= {"cable", "plane", "joint", "prior_length", "prior_angle"}
    # the empirical-Bayes prior spread moved from the stated 2 mm / 0.5° towards the rig's 1 mm / 0.1°
    assert 0.2 < f.problem.config.prior_len_mm < 2.0 and 0.02 < f.problem.config.prior_ang_deg < 0.5


@pytest.mark.parametrize("seed", [2, 3])
def test_accelerated_settle_reaches_the_fixed_point_in_fewer_steps(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The extrapolated iteration (SQUAREM) against the plain one on a realistic rig (repeatability, drift, glitches,
    kinematic errors fitted with the nominal kinematics: the components trade against each other and converge
    slowly): fewer steps, and closer to the fixed point (the plain iteration run to a 1e-8 step)."""
    import robocal.noise as noise_mod

    # tests the settle speed, not the tilt (seed 3 tilted converges in 8-9 steps either way: nothing to accelerate)
    rig = make_rig(seed, tilt_deg=0)
    ds, _ = rig.dataset(120, seed=seed + 1)
    prob = CalibrationProblem(ds, rig.nominal, ProblemConfig(anchor="shared", auto_weights=False))
    sp = setup_only(prob)
    x = solve_lm(sp, loss="soft_l1").x
    stated = levels_of(prob)
    fast, _, n_fast = settle_at(sp, x, stated)
    monkeypatch.setattr(noise_mod, "SQUAREM_MAX_STEP", 1.0)  # never beyond the plain two steps
    plain, _, n_plain = settle_at(sp, x, stated)
    ref, _, _ = settle_at(sp, x, stated, tol=1e-8, max_iter=5000)
    off_fast, off_plain = levels_of(fast).change(levels_of(ref)), levels_of(plain).change(levels_of(ref))
    assert n_fast * 1.5 < n_plain
    assert off_fast < 0.05 and off_fast < off_plain


@pytest.mark.parametrize("df", [1, 2, 3, 4, 5, 9, 10, 29, 30, 99, 100])
def test_t_quantile_matches_scipy(df: int) -> None:
    """The model choice's 95 % band uses robocal's own t quantile (scipy.special costs 0.1 s of import in every
    fresh process); it equals scipy's to 1e-10 over the tails a band uses."""
    from scipy.special import stdtrit

    from robocal.metrics import t_quantile

    for p in (0.025, 0.1, 0.5, 0.6, 0.9, 0.95, 0.975, 0.995, 0.9995):
        assert t_quantile(p, df) == pytest.approx(float(stdtrit(df, p)), rel=1e-10, abs=1e-12), p
    assert np.isnan(t_quantile(0.975, 0))
    with pytest.raises(ValueError, match=r"^t_quantile: df must be an integer, got 2.5$"):
        t_quantile(0.975, 2.5)  # type: ignore[arg-type]


def test_normal_quantile_matches_scipy() -> None:
    from scipy.special import ndtri

    from robocal.metrics import normal_quantile

    for p in (1e-9, 0.001, 0.25, 0.5, 0.9, 1 - 0.25 / 1000, 1 - 0.25 / 33_000):
        assert normal_quantile(p) == pytest.approx(float(ndtri(p)), rel=1e-12, abs=1e-14)


def test_reading_and_the_model_choice_band_import_no_scipy() -> None:
    """Reading a CSV (its screening's normal quantile) and the model choice's 95 % band (its t quantile) import
    no scipy module in a fresh process: scipy.special alone cost the command 0.1 s."""
    import subprocess
    import sys

    code = """
import sys
import numpy as np
from robocal.calibrate import calibrate
from robocal.io import load_dataset_bytes
from robocal.io.screening import size_factor
from robocal.modelchoice import band95

rows = ["q1,q2,q3,q4,q5,q6,L,D,plane"] + [f"{i},{i % 7},{i % 5},1,2,3,{600 + i % 11},{i % 3},P{1 + i % 3}"
                                          for i in range(60)]
data = load_dataset_bytes(("\\n".join(rows) + "\\n").encode(), "d.csv")
assert len(data) == 60 and size_factor(33_000, 1000) > 1.2 and band95(np.array([0.1, 0.2, 0.15]))[0] > 0
print(sorted(m for m in sys.modules if m == "scipy" or m.startswith("scipy.")))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
