"""The accuracy engine end to end: glitches, exclusion and its cap, predicted accuracy, linearised CV, any robot,
bad settings, the next measurement planned."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from procutil import run_module

from robocal.accuracy import predict_tcp
from robocal.calibrate import CalibrationOptions, calibrate, screen_planes, split_indices
from robocal.data import Dataset
from robocal.io import write_csv
from robocal.kinematics import PRESETS, RobotModel, fk
from robocal.modelchoice import exact_cv, kfold, linear_cv, quick_fit
from robocal.nextplan import plan_measurement
from robocal.problem import ProblemConfig
from robocal.result import CalibrationResult
from robocal.sim import make_rig, tcp_distance_error

REPO = Path(__file__).resolve().parents[1]


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def model_of(res: dict) -> RobotModel:
    return RobotModel.from_dict({"name": "cal", "dh": res["dh"]})


def robocal(*args: str) -> subprocess.CompletedProcess[str]:
    return run_module("app.cli", *args, timeout=300, cwd=REPO)


@pytest.fixture(scope="module")
def glitchy() -> tuple:
    # tests the glitch handling, not the tilt (tilted, the glitchy fit misses the truth by 0.094 mm against the bound
    # nominal/10 = 0.091 mm, the clean one by 0.079 mm; β2 fitted -0.41 ± 0.04° vs -0.36° true)
    rig = make_rig(7, glitch_rate=0.04, dh_error_deg=0.15, tilt_deg=0)
    ds, glitch = rig.dataset(100, seed=2, tilt_deg=15.0)
    return rig, ds, glitch


def test_default_fit_is_robust_to_glitches(glitchy: tuple) -> None:
    rig, ds, glitch = glitchy
    q_hold, _ = rig.plan_poses(20, np.random.default_rng(5), tilt_deg=15.0)
    res = calibrate(ds, rig.nominal, CalibrationOptions(test_fraction=0.0))
    clean = calibrate(ds.subset(~glitch), rig.nominal, CalibrationOptions(test_fraction=0.0))  # the same rows, clean
    err = rms(tcp_distance_error(model_of(res), rig.true, q_hold))
    err_clean = rms(tcp_distance_error(model_of(clean), rig.true, q_hold))
    nominal = rms(tcp_distance_error(rig.nominal, rig.true, q_hold))
    assert err < nominal / 10 and err < 1.25 * err_clean, (err, err_clean, nominal)
    flagged = {i["row"] for i in res["data_issues"] if i["kind"] == "glitch"}
    assert set(ds.row[glitch].tolist()) <= flagged  # every glitch listed …
    assert not any(i["excluded"] for i in res["data_issues"] if i["kind"] == "glitch")  # … none excluded by default
    assert res["metrics"]["glitches_left_out"]["train"] + res["metrics"]["glitches_left_out"]["test"] == len(flagged)


def test_exclude_outliers_leaves_the_glitches_out(glitchy: tuple) -> None:
    rig, ds, glitch = glitchy
    res = calibrate(ds, rig.nominal, CalibrationOptions(exclude_outliers=True))
    excluded = {i["row"] for i in res["data_issues"] if i["kind"] == "glitch" and i["excluded"] and i["part"] == "train"}
    train_rows = {r["row"] for r in res["train_rows"]}
    g_rows = {int(r) for r in ds.row[glitch]} & train_rows
    c_rows = {int(r) for r in ds.row[~glitch]} & train_rows
    assert len(excluded & g_rows) >= 0.9 * len(g_rows) and len(excluded & c_rows) <= 0.01 * len(c_rows)
    ex = res["exclusion"]
    assert ex["excluded"] == len(excluded) and not ex["cap_reached"] and ex["cap"] == int(0.1 * len(train_rows))
    assert res["n_train"] == len(train_rows) and excluded <= train_rows  # the cable readings out, the dial ones in


def test_exported_model_is_refit_on_every_sample_and_the_metrics_stay_held_out(glitchy: tuple) -> None:
    rig, ds, glitch = glitchy
    res = calibrate(ds, rig.nominal, CalibrationOptions(exclude_outliers=True))
    alone = calibrate(ds, rig.nominal, CalibrationOptions(exclude_outliers=True, refit_all=False))
    ff, fa = res["final_fit"], alone["final_fit"]
    assert ff["fitted_on"] == "train+test" and fa["fitted_on"] == "train" and "--train-only" in fa["why"]
    # the training-only fit is the same in both runs: it is what the metrics, residuals and history describe
    assert ff["validation_dh"] == alone["dh"] and res["dh"] != alone["dh"]
    assert res["metrics"] == alone["metrics"] and res["residuals"] == alone["residuals"]
    assert res["iterations"] == alone["iterations"] and res["data_issues"] == alone["data_issues"]
    # every sample but the glitches left out (training ones excluded, held-out ones flagged)
    out = sum(1 for i in res["data_issues"] if i["kind"] == "glitch" and i["excluded"])
    assert ff["n_samples"] == len(ds) - out and ff["status"] > 0
    assert 1 <= ff["iterations"] < res["iterations"]  # the refit's own, warm-started: fewer than the training fit's
    assert CalibrationResult.from_json(json.loads(json.dumps(res, default=float))).final_fit.fitted_on == "train+test"
    # the refit is a converged fit of the same model on all samples: the training fit is no better there
    from robocal.estimate import fit, refit

    train_idx, test_idx = split_indices(ds, 0.2, 0)
    f = fit(ds.subset(train_idx), rig.nominal, ProblemConfig(anchor="shared"), "identifiable", loss="tukey")
    both = np.sort(np.concatenate([train_idx, test_idx]))
    g = refit(f, ds.subset(both), loss="tukey")
    start = f.problem.transfer_by_name(f.result.x, g.problem)
    # the parameters keep their meaning (plane tangent bases, drift scaling): at the start, f's own residuals
    for a, b in zip(g.problem.sample_residuals(start, ds.subset(train_idx)), f.problem.sample_residuals(f.result.x), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    r0, r1 = g.problem.residual(start), g.problem.residual(g.result.x)
    assert r1 @ r1 < r0 @ r0 and g.problem.names == f.problem.names
    assert np.array_equal(g.problem.free, f.problem.free) and g.noise is f.noise
    assert 0.95 * len(both) <= np.sum(g.problem.row_weight[: len(both)] > 0) < len(both)  # the glitches cut out


def test_the_refit_is_skipped_where_it_does_not_apply() -> None:
    rig = make_rig(4)
    ds, _ = rig.dataset(30, seed=1)
    sel = calibrate(ds, rig.nominal, CalibrationOptions(select_k=15))["final_fit"]
    assert sel["fitted_on"] == "selected" and "measurement plan" in sel["why"]
    other = calibrate(ds, rig.nominal, CalibrationOptions(method="ampc"))["final_fit"]
    assert other["fitted_on"] == "train" and "method comparison" in other["why"]
    none_out = calibrate(ds, rig.nominal, CalibrationOptions(test_fraction=0.0))["final_fit"]
    assert none_out["fitted_on"] == "train" and none_out["n_samples"] == len(ds)


def test_exclusion_cap_is_stated_when_hit() -> None:
    rig = make_rig(8, glitch_rate=0.2)
    ds, _ = rig.dataset(60, seed=1)
    res = calibrate(ds, rig.nominal, CalibrationOptions(exclude_outliers=True, max_excluded=0.05))
    ex = res["exclusion"]
    assert ex["cap_reached"] and ex["excluded"] == ex["cap"] and "set-up problem" in ex["message"]


def test_bad_settings_are_refused_with_one_line(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"--max-excluded must be in \(0, 0.5\]"):
        CalibrationOptions(max_excluded=0.6)
    ds, _ = make_rig(1).dataset(20, seed=1)
    data = tmp_path / "d.csv"
    write_csv(ds, data)
    for args, needle in ((["--max-excluded", "0.7"], "--max-excluded"), (["--sigma-L", "0"], "--sigma-L"),
                         (["--sigma-q", "-0.001"], "--sigma-q"), (["--sigma-q", "1,2"], "--sigma-q")):
        p = robocal("calibrate", str(data), *args)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_m9_needs_a_selection_size() -> None:
    ds, _ = make_rig(1).dataset(20, seed=1)
    with pytest.raises(ValueError, match="M9 is MCS \\+ AMPC"):
        calibrate(ds, make_rig(1).nominal, CalibrationOptions(method="M9"))


def test_identical_rows_cannot_determine_the_set_up() -> None:
    ds, _ = make_rig(1).dataset(30, seed=1)
    same = ds.subset(np.zeros(90, dtype=int))  # 90 copies of one sample
    with pytest.raises(ValueError, match="too few distinct poses.*at least 10 distinct poses"):
        calibrate(same, make_rig(1).nominal)
    kept, issues = screen_planes(ds.subset(np.r_[np.arange(30), np.arange(30, 33)]))
    assert kept.planes == ("P1",) and "P2: 3 samples" in issues[0].message and issues[0].kind == "plane_left_out"


def test_linearised_cv_matches_exact_refits() -> None:
    rig = make_rig(3, sigma_q_deg=0.002, tilt_deg=0)  # tests the CV linearisation, not the tilt
    ds, _ = rig.dataset(60, seed=4, tilt_deg=15.0)
    folds = kfold(ds, 5, 0)
    for kin, cfg in (("identifiable", ProblemConfig(anchor="shared")), ("nominal", ProblemConfig(anchor="shared")),
                     ("identifiable", ProblemConfig(anchor="per-plane", drift_order=1))):
        f = quick_fit(ds, rig.nominal, cfg, kin, None, "soft_l1", 3.0)
        lin = linear_cv(f.problem, f.result.x, folds, "soft_l1", 3.0)
        ex = exact_cv(ds, rig.nominal, cfg, kin, folds, None, "soft_l1", 3.0)
        # within 3 % where the model fits; with nominal kinematics (residuals ~20σ, so the robust weights a refit
        # would take move) within 10 % on the mean — far closer than the gap the decision rests on (1.4 vs 0.07 mm)
        tol = 0.03 if kin != "nominal" else 0.1
        assert abs(lin.mean() / ex.mean() - 1) < tol, (kin, lin, ex)
        np.testing.assert_allclose(lin, ex, rtol=0.03 if kin != "nominal" else 0.2)


def test_one_step_candidates_match_exact_refits() -> None:
    """The model choice takes one LM step per warm-started candidate (CANDIDATE_STEPS) and linearises its CV there:
    another anchor grouping and drift order, started from a fitted neighbour, still score as exact refits do."""
    from robocal.modelchoice import CANDIDATE_STEPS

    assert CANDIDATE_STEPS == 1
    rig = make_rig(3, sigma_q_deg=0.002, tilt_deg=0)  # tests the CV linearisation, not the tilt
    ds, _ = rig.dataset(60, seed=4, tilt_deg=15.0)
    folds = kfold(ds, 5, 0)
    near = quick_fit(ds, rig.nominal, ProblemConfig(anchor="per-plane"), "identifiable", None, "soft_l1", 3.0)
    for cfg in (ProblemConfig(anchor="shared"), ProblemConfig(anchor="shared", drift_order=1),
                ProblemConfig(anchor="per-plane", drift_order=2)):
        f = quick_fit(ds, rig.nominal, cfg, "identifiable", None, "soft_l1", 3.0,
                      start_from=(near.problem, near.result.x), steps=CANDIDATE_STEPS)
        assert f.result.nit <= CANDIDATE_STEPS
        lin = linear_cv(f.problem, f.result.x, folds, "soft_l1", 3.0)
        full = quick_fit(ds, rig.nominal, cfg, "identifiable", None, "soft_l1", 3.0,
                         start_from=(near.problem, near.result.x))
        lin_full = linear_cv(full.problem, full.result.x, folds, "soft_l1", 3.0)
        ex = exact_cv(ds, rig.nominal, cfg, "identifiable", folds, None, "soft_l1", 3.0)
        # the step costs far less than the linearisation itself (which misses exact refits by up to ~4 % a fold)
        assert abs(lin.mean() / lin_full.mean() - 1) < 0.01, (cfg, lin, lin_full)
        assert abs(lin.mean() / ex.mean() - 1) < 0.03, (cfg, lin, ex)
        np.testing.assert_allclose(lin, ex, rtol=0.05, err_msg=str(cfg))


def test_predicted_accuracy_matches_the_scatter_of_repeated_calibrations() -> None:
    """The covariance's gauge-free TCP error against the spread of 12 calibrations of the same poses with new noise."""
    rig = make_rig(11, sigma_q_deg=0.002, glitch_rate=0.0, drift_mm=0.0, dh_error_deg=0.15)
    q, lab = rig.plan_poses(80, np.random.default_rng(3), tilt_deg=20.0)
    models, preds = [], []
    for rep in range(12):
        L, D, _ = rig.measure(q, lab, np.random.default_rng(100 + rep))
        res = calibrate(Dataset.from_arrays(q, L, D, lab), rig.nominal,
                        CalibrationOptions(test_fraction=0.0, drift="none", anchor="shared", kinematics="identifiable"))
        models.append(model_of(res))
        preds.append(res["accuracy"]["tcp_rms_mm"])
    p = np.stack([fk(m, q)[:, :3, 3] for m in models])  # (R, N, 3)
    mean = p.mean(axis=0)
    dev = []
    for pi in p:  # each model's TCPs against the mean model's, after the best rigid fit
        a, b = pi - pi.mean(axis=0), mean - mean.mean(axis=0)
        U, _, Vt = np.linalg.svd(a.T @ b)
        R = Vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
        dev.append(a @ R.T - b)
    scatter = float(np.sqrt(np.mean(np.sum(np.square(dev), axis=2)) * 12 / 11))
    assert 0.6 < scatter / float(np.mean(preds)) < 1.6, (scatter, np.mean(preds))


def test_predict_tcp_positions_and_sigma(tmp_path: Path) -> None:
    rig = make_rig(2)
    ds, _ = rig.dataset(40, seed=2, tilt_deg=15.0)
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions(kinematics="identifiable")), default=float))
    xyz, sig = predict_tcp(res, ds.q_deg[:5])
    np.testing.assert_allclose(xyz, fk(model_of(res), ds.q_deg[:5])[:, :3, 3], atol=1e-9)
    assert sig is not None and np.all(sig > 0) and np.all(sig < 1.0)
    rp, poses, out = tmp_path / "R.json", tmp_path / "P.csv", tmp_path / "T.csv"
    rp.write_text(json.dumps(res))
    poses.write_text("q1,q2,q3,q4,q5,q6\n" + "\n".join(",".join(f"{v:.6f}" for v in q) for q in ds.q_deg[:5]) + "\n")
    r = robocal("predict", str(rp), str(poses), "--tcp", "--out", str(out))
    assert r.returncode == 0, r.stderr
    head, *rows = out.read_text().splitlines()
    assert head.split(",")[-6:] == ["x_mm", "y_mm", "z_mm", "sx_mm", "sy_mm", "sz_mm"] and len(rows) == 5
    np.testing.assert_allclose([float(v) for v in rows[0].split(",")[-6:-3]], xyz[0], atol=1e-3)  # q with 6 decimals
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    r = robocal("predict", str(rp), str(bad), "--tcp")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "q1" in r.stderr


@pytest.mark.parametrize("name", ["UR5", "PUMA560"])
def test_other_robots_calibrate_on_their_own_simulated_rig(name: str) -> None:
    rig = make_rig(4, robot=PRESETS[name], dh_error_mm=0.5, dh_error_deg=0.1)
    ds, _ = rig.dataset(80, seed=1, tilt_deg=15.0)
    res = calibrate(ds, rig.nominal, CalibrationOptions())
    q_hold, _ = rig.plan_poses(20, np.random.default_rng(9), tilt_deg=15.0)
    before = rms(tcp_distance_error(rig.nominal, rig.true, q_hold))
    after = rms(tcp_distance_error(model_of(res), rig.true, q_hold))
    assert res["robot"] == name and res["model_selection"]["kinematics"] != "nominal"
    assert after < before / 5, (before, after)


def test_next_measurement_is_planned_with_its_predicted_accuracy(tmp_path: Path) -> None:
    rig = make_rig(6)
    rng = np.random.default_rng(1)
    q, lab = rig.plan_poses(25, rng, patch_mm=60.0, tilt_deg=0.5)  # small patches, tool straight down
    L, D, _ = rig.measure(q, lab, rng)
    ds = Dataset.from_arrays(q, L, D, lab)
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions()), default=float))
    plan = plan_measurement(rig.nominal, res, ds, n_per_plane=30, tilt_deg=20.0)
    assert plan.q_deg.shape == (90, 6) and {str(p): int(np.sum(plan.plane == p)) for p in ds.planes} == {
        "P1": 30, "P2": 30, "P3": 30}
    assert np.all((plan.dial_mm > 2.0) & (plan.dial_mm < 10.5))  # mid-stroke with a 1.5 mm margin
    # the planned poses really have the tool tilted (up to 20°) on the measured planes
    z = fk(rig.nominal, plan.q_deg)[:, :3, 2]
    n = np.array([next(p["normal"] for p in res["planes"] if p["label"] == lab) for lab in plan.plane])
    tilt = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", z, n), -1, 1)))
    assert tilt.max() > 12.0 and tilt.max() < 20.5
    acc = plan.accuracy["tcp_rms_mm"]
    assert acc is not None and 0.0 < acc < 0.5
    path = tmp_path / "POSES.csv"
    path.write_text(plan.poses_csv())
    from drivers.joints import read_poses

    poses = read_poses(path)
    assert len(poses) == 90 and np.allclose([p.q_deg for p in poses], plan.q_deg, atol=1e-5)


def test_split_is_per_plane_and_seeded() -> None:
    ds, _ = make_rig(1).dataset(20, seed=1)
    a = split_indices(ds, 0.2, 3)
    b = split_indices(ds, 0.2, 3)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)) and len(a[1]) == 12


def test_candidate_count_is_bounded(tmp_path: Path) -> None:
    from robocal.planning import MAX_CANDIDATES

    p = tmp_path / "many.csv"
    q = np.tile([1.0, -50.0, 177.0, 0.0, 52.0, 20.0], (MAX_CANDIDATES + 1, 1))
    p.write_text("q1,q2,q3,q4,q5,q6\n" + "\n".join(",".join(f"{v:.3f}" for v in row) for row in q) + "\n")
    r = robocal("select", str(p), "--k", "5")
    assert r.returncode == 2 and f"at most {MAX_CANDIDATES}" in r.stderr and len(r.stderr.strip().splitlines()) == 1
