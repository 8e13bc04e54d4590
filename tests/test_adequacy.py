"""Model adequacy (issue 21 item 5): every residual block against its noise model; the prediction widened where a
block is not explained. Scored against the simulator's truth, never against our own model."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from robocal.adequacy import EXPLAINED, LEVEL, NOT_EXPLAINED
from robocal.calibrate import CalibrationOptions, calibrate
from robocal.compensate import rigid_fit
from robocal.data import Dataset
from robocal.kinematics import fk
from robocal.metrics import chi2_quantile, chi2_sf
from robocal.report import adequacy_text, render_html, render_markdown, render_text
from robocal.result import CalibrationResult
from robocal.sim import make_rig

N_PER_PLANE, TILT_DEG, GEAR_DEG = 300, 20.0, 0.06


def _rigid_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS TCP position error (mm) of points a against b (N, 3) after the best rigid fit of a onto b."""
    M = rigid_fit(a, b)
    return float(np.sqrt(np.mean(np.sum((a @ M[:3, :3].T + M[:3, 3] - b) ** 2, axis=1))))


def gear_error(q: np.ndarray) -> np.ndarray:
    """A non-DH effect: joints 2 and 3 stand at the reported angle plus a smooth gear error (deg)."""
    g = np.zeros_like(q)
    g[:, 1] = GEAR_DEG * np.sin(np.radians(4.0 * q[:, 1]))
    g[:, 2] = GEAR_DEG * np.sin(np.radians(3.0 * q[:, 2] + 20.0))
    return g


def run(seed: int, mis_modelled: bool, tracker: bool = False) -> tuple[dict, float]:
    """RESULT.json of a default calibration on the accuracy benchmark's rig and the realized TCP error (mm RMS) of its
    model at held-out poses after the best rigid fit, against the truth; ``tracker``: with laser-tracker points
    (σ 0.05 mm per coordinate, the tracker frame = the base frame) on every sample, the gear error included in the
    truth they measure."""
    rig = make_rig(seed, dh_error_mm=1.0, dh_error_deg=0.15, glitch_rate=0.0, sigma_q_deg=0.002, drift_mm=0.1)
    rng = np.random.default_rng(1000 + seed)
    q, lab = rig.plan_poses(N_PER_PLANE, rng, tilt_deg=TILT_DEG)
    order = np.concatenate([np.arange(N_PER_PLANE, dtype=float) for _ in rig.planes])
    err = gear_error if mis_modelled else np.zeros_like
    L, D, _ = rig.measure(q + err(q), lab, rng, order=order)
    ds = Dataset.from_arrays(q, L, D, lab, order=order)
    if tracker:
        p = fk(rig.true, q + err(q))[:, :3, 3] + rng.normal(0.0, 0.05, (len(q), 3))
        ds = Dataset(ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, ds.order, ds.row, ds.sheet,
                     dict(ds.extra, x=p[:, 0], y=p[:, 1], z=p[:, 2]), ds.issues, ds.source)
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions()), allow_nan=False))
    q_hold, _ = rig.plan_poses(20, np.random.default_rng(2000 + seed), tilt_deg=TILT_DEG)
    model = CalibrationResult.from_json(res).calibrated_robot()
    return res, _rigid_rms(fk(model, q_hold)[:, :3, 3], fk(rig.true, q_hold + err(q_hold))[:, :3, 3])


def test_chi2_tail_and_quantile_match_scipy() -> None:
    from scipy.stats import chi2

    for df in (0.7, 1.0, 2.0, 5.5, 31.0, 702.3, 5000.0):
        for x in (1e-3, 0.5 * df, df, 1.3 * df, df + 8 * math.sqrt(2 * df)):
            assert chi2_sf(x, df) == pytest.approx(float(chi2.sf(x, df)), rel=1e-9, abs=1e-300)
        for p in (0.01, 0.5, 0.99):
            assert chi2_quantile(p, df) == pytest.approx(float(chi2.ppf(p, df)), rel=1e-9)
    assert chi2_sf(0.0, 3.0) == 1.0 and math.isnan(chi2_sf(1.0, 0.0))


@pytest.mark.slow
def test_correct_model_every_block_explained_and_prediction_unchanged() -> None:
    """On a rig whose errors are DH errors, no block is flagged over 8 seeds (16 verdicts at level 0.01: a false
    alarm has probability ≈ 0.15 at most), and the accuracy is the covariance's own."""
    verdicts = []
    for seed in range(8):
        res, _ = run(seed, False)
        ad = res["adequacy"]
        assert set(ad["blocks"]) == {"cable", "plane"} and ad["level"] == LEVEL
        for b in ad["blocks"].values():
            verdicts.append(b["verdict"])
            for part in (b["train"], b["test"]):
                assert part["rows"] > 100 and 0.8 < part["rms_mm"] / part["expected_rms_mm"] < 1.25
                assert abs(part["nearest_pose_correlation"]) < 0.1
        assert "widened" not in res["accuracy"] and "covariance_only" not in res["accuracy"]
        assert "explained by their noise model" in (adequacy_text(CalibrationResult.from_json(res)) or ("",))[0]
    assert verdicts.count(EXPLAINED) == len(verdicts)


@pytest.mark.slow
def test_mis_modelled_rig_cable_not_explained_and_prediction_widened_to_realized() -> None:
    """A gear error no DH parameter holds: the cable block is not explained (the estimated noise absorbed its size,
    the residuals at nearby poses agree), and the widened prediction pooled over 10 seeds is within 0.7–1.4 of the
    realized TCP error (the covariance alone: about 3× optimistic)."""
    real, pred, cov, cable = [], [], [], []
    for seed in range(10):
        res, r = run(seed, True)
        ad, acc = res["adequacy"], res["accuracy"]
        cable.append(ad["blocks"]["cable"]["verdict"])
        real.append(r)
        pred.append(acc["tcp_rms_mm"])
        cov.append((acc.get("covariance_only") or {}).get("tcp_rms_mm", acc["tcp_rms_mm"]))
        if not ad["explained"]:
            assert acc["widened"]["by_block"] in ad["not_explained"] and acc["tcp_rms_mm"] > cov[-1]
    assert cable[:6] == [NOT_EXPLAINED] * 6 and cable.count(NOT_EXPLAINED) >= 7
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert rms(real) / rms(cov) > 2.0  # the covariance alone hides the model error
    assert 0.7 <= rms(real) / rms(pred) <= 1.4


def test_report_says_in_words_when_a_block_is_not_explained() -> None:
    """The text, markdown (and so HTML) report name the block and say the prediction was widened."""
    res, _ = run(3, True)
    r = CalibrationResult.from_json(res)
    assert r.to_json() == res  # the typed reader keeps the new keys
    assert r.adequacy is not None and not r.adequacy.blocks["cable"].explained
    text = render_text(r)
    assert "the cable-length residuals are not explained by their noise model" in text
    assert "predicted accuracy was widened" in text and "Widened from" in text
    assert "a model error can hide in the other directions" in text  # no tracker: the readings' blind directions
    md = render_markdown(r)
    assert "| cable-length | held-out |" in md and "not explained |" in md
    html = render_html(r)  # the HTML report's body (app/report.py wraps it)
    assert "the cable-length residuals are not explained by their noise model" in html


def test_old_results_without_adequacy_still_read() -> None:
    res, _ = run(0, False)
    old = {k: v for k, v in res.items() if k != "adequacy"}
    r = CalibrationResult.from_json(old)
    assert r.adequacy is None and adequacy_text(r) is None and "Model check" not in render_text(r)


@pytest.mark.slow
def test_tracker_block_checked_against_its_stated_noise() -> None:
    """With tracker points the point block is checked too: explained on the correct rig; on the mis-modelled rig
    not explained (its RMS above the stated 0.05 mm, residuals at nearby poses agree), and the prediction — about 8×
    optimistic from the covariance alone — widened to within 0.7–1.4 of the realized error pooled over 3 seeds."""
    real, pred, cov = [], [], []
    for seed in range(3):
        ok, _ = run(seed, False, tracker=True)
        assert ok["adequacy"]["blocks"]["point"]["verdict"] == EXPLAINED and ok["adequacy"]["explained"]
        bad, r = run(seed, True, tracker=True)
        blk = bad["adequacy"]["blocks"]["point"]
        assert blk["label"] == "tracker" and blk["verdict"] == NOT_EXPLAINED
        assert blk["test"]["rms_mm"] > 1.1 * blk["test"]["expected_rms_mm"] and blk["test"]["chi2_p"] < LEVEL
        real.append(r)
        pred.append(bad["accuracy"]["tcp_rms_mm"])
        cov.append(bad["accuracy"]["covariance_only"]["tcp_rms_mm"])
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert rms(real) / rms(cov) > 4.0
    assert 0.7 <= rms(real) / rms(pred) <= 1.4
