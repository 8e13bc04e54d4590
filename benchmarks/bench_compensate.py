"""Validation of corrected program targets (robocal compensate) on the simulated rig, and their speed.

Per rig seed: simulate a recording (robocal.sim.make_rig, 80 samples on each of 3 planes), calibrate it, then
take 400 joint targets around the measured region (measured poses + N(0, 2°) per joint), as taught on the
nominal model. The intended TCP positions are the nominal FK of the taught joints; the true robot reaches
FK_true(q_taught) uncorrected and FK_true(q_corrected) corrected. Both errors are taken after the best rigid fit
(Kabsch) onto the intended positions: the rig cannot observe the base frame, so a rigid offset of the whole
workspace is not an error of the compensation. Targets the compensation rejects (near a singularity) are
counted and left out of the errors.

Predicted accuracy: ``accuracy.tcp_rms_mm`` of RESULT.json when present. Until calibrate writes it (and
``covariance``), the benchmark recomputes the parameter covariance of the fit the way
``robocal.identifiability.posterior_std`` does (pinv(JᵀJ)·s², refit of the same training split with the same
model choice, checked to reproduce the calibrated DH) and propagates it to the TCP positions of the corrected
targets with the rigid-motion modes projected out (what Kabsch removes): a stand-in, said so in the output.
The prediction from the ``dh_table`` std alone (no correlations) is shown for comparison. The covariance is also
put into the RESULT dict, so the significance-gated model (``--gate 2``, conditioned on the covariance) is
validated too.

Targets: error ≥ 5× smaller corrected than uncorrected; corrected error ≤ 1.5× the predicted accuracy; 1,000
targets compensated in ≤ 1 s. Writes docs/benchmarks-compensate.md and prints it.

    .venv/bin/python benchmarks/bench_compensate.py [--quick]
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy (an explicit setting in the environment wins)

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from robocal.calibrate import CalibrationOptions, calibrate, fit, split_indices  # noqa: E402
from robocal.compensate import Targets, compensate, tcp_pose  # noqa: E402
from robocal.export import gate, parse_result  # noqa: E402
from robocal.kinematics import DH_NAMES, fk_jacobian  # noqa: E402
from robocal.problem import ProblemConfig  # noqa: E402
from robocal.sim import make_rig  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-compensate.md"
N_TARGETS, N_TIMED, SPREAD_DEG = 400, 1000, 2.0
CONFIG = ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def kabsch_rms(P: np.ndarray, Q: np.ndarray) -> float:
    """RMS of ‖R·p + t − q‖ after the best rigid fit of the points P (N,3) onto Q (N,3)."""
    pc, qc = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - pc).T @ (Q - qc))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    r = (P - pc) @ R.T + qc - Q
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def covariance_of(res: dict[str, Any], ds: Any, robot: Any, opts: CalibrationOptions) -> dict[str, Any]:
    """The parameter covariance calibrate will report (free parameters, natural units), from a refit."""
    tr, _ = split_indices(ds, opts.test_fraction, opts.seed, opts.per_plane)
    ms = res["model_selection"]
    cfg = replace(opts.config, anchor=ms["anchor"], drift_order=ms["drift_order"])
    f = fit(ds.subset(tr), robot, cfg, ms["kinematics"], opts.method, loss=opts.loss, f_scale=opts.f_scale)
    cal = np.array([[j[k] for k in ("alpha_deg", "a_mm", "d_mm", "theta_offset_deg")] for j in res["dh"]]).T.ravel()
    if np.max(np.abs(f.problem.robot_of(f.result.x).params - cal)) > 1e-6:
        raise RuntimeError("the refit does not reproduce the calibrated DH")
    prob, x = f.problem, f.result.x
    r, J = prob.residual_and_jacobian(x)
    idx = np.flatnonzero(prob.free)
    s2 = float(np.sum(r[: prob.data_rows] ** 2) / max(prob.data_rows - idx.size, 1))
    cov = np.linalg.pinv(J[:, idx].T @ J[:, idx]) * s2
    return {"names": [prob.names[i] for i in idx], "matrix": cov.tolist()}


def predicted_rms(model: Any, q: np.ndarray, names: tuple[str, ...], C: np.ndarray) -> float:
    """TCP position rms (mm) from a DH covariance C (k,k) over poses q, with the 6 rigid-motion modes removed."""
    p, _, Jp, _ = fk_jacobian(model, q)
    A = Jp[:, :, [DH_NAMES.index(n) for n in names]].reshape(-1, len(names))  # (3N, k)
    c = p - p.mean(0)
    G = np.zeros((p.shape[0], 3, 6))
    G[:, :, 3:] = np.eye(3)
    G[:, 0, 1], G[:, 0, 2] = c[:, 2], -c[:, 1]  # ω × c
    G[:, 1, 0], G[:, 1, 2] = -c[:, 2], c[:, 0]
    G[:, 2, 0], G[:, 2, 1] = c[:, 1], -c[:, 0]
    Q, _ = np.linalg.qr(G.reshape(-1, 6))
    Ap = A - Q @ (Q.T @ A)
    return float(np.sqrt(np.sum((Ap @ C) * Ap) / p.shape[0]))


def z_axis_error_deg(T_true: np.ndarray, T_int: np.ndarray) -> float:
    """RMS angle (deg) between the true and intended tool z axes after the best rotation of the true ones."""
    a, b = T_true[:, :3, 2], T_int[:, :3, 2]
    U, _, Vt = np.linalg.svd(a.T @ b)
    R = Vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    cosang = np.clip(np.einsum("ij,ij->i", a @ R.T, b), -1.0, 1.0)
    return float(np.sqrt(np.mean(np.degrees(np.arccos(cosang)) ** 2)))


def run_seed(seed: int, dh_error_mm: float, dh_error_deg: float) -> dict[str, Any] | str:
    """The results of one rig seed, or why it was skipped."""
    rig = make_rig(seed=seed, dh_error_mm=dh_error_mm, dh_error_deg=dh_error_deg)
    try:
        ds, _ = rig.dataset(80, seed=seed)
    except RuntimeError as exc:  # the nominal-IK poses miss the dial stroke on this true robot
        return f"{seed} (no poses: {exc})"
    opts = CalibrationOptions(seed=seed, drift="none", config=CONFIG)
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, opts), default=_json_default))
    if res["model_selection"]["kinematics"] == "nominal":
        return f"{seed} (calibration kept the nominal kinematics: nothing to compensate)"
    stand_in = "accuracy" not in res
    if "covariance" not in res:
        res["covariance"] = covariance_of(res, ds, rig.nominal, opts)
    kin = parse_result(res)
    rng = np.random.default_rng(10_000 + seed)
    q = ds.q_deg[rng.integers(0, len(ds), N_TARGETS)] + rng.normal(0.0, SPREAD_DEG, (N_TARGETS, 6))
    targets = Targets.from_joints(q)
    out: dict[str, Any] = {"seed": seed, "kinematics": res["model_selection"]["kinematics"]}
    T_int = tcp_pose(kin.nominal, kin.tool, q)
    naive = parse_result({k: v for k, v in res.items() if k != "covariance"})  # std columns only: plain reset
    models = (("calibrated", kin.calibrated), ("gated", gate(kin, 2.0).model(kin)),
              ("naive", gate(naive, 2.0).model(naive)))
    for label, model in models:
        comp = compensate(kin, targets, model)
        ok = comp.ok
        T_unc = tcp_pose(rig.true, kin.tool, q[ok])
        T_cor = tcp_pose(rig.true, kin.tool, comp.q[ok])
        out[label] = {
            "rejected": int(np.sum(~ok)),
            "uncorrected_mm": kabsch_rms(T_unc[:, :3, 3], T_int[ok, :3, 3]),
            "corrected_mm": kabsch_rms(T_cor[:, :3, 3], T_int[ok, :3, 3]),
            "uncorrected_z_deg": z_axis_error_deg(T_unc, T_int[ok]),
            "corrected_z_deg": z_axis_error_deg(T_cor, T_int[ok]),
            "q_ok": comp.q[ok],
        }
    g = gate(kin, 2.0)
    out["at_nominal"] = list(g.at_nominal)
    q_ok = out["calibrated"]["q_ok"]
    assert kin.cov is not None and kin.cov_names is not None
    if not stand_in:
        out["predicted_mm"] = float(res["accuracy"]["tcp_rms_mm"])
        out["predicted_source"] = "accuracy.tcp_rms_mm"
    else:
        out["predicted_mm"] = predicted_rms(kin.calibrated, q_ok, kin.cov_names, kin.cov)
        out["predicted_source"] = "stand-in: covariance recomputed by the benchmark"
    est = [n for n in DH_NAMES if np.isfinite(kin.std[DH_NAMES.index(n)])]
    out["predicted_diag_mm"] = predicted_rms(kin.calibrated, q_ok, tuple(est),
                                             np.diag([kin.std[DH_NAMES.index(n)] ** 2 for n in est]))
    # speed: 1,000 targets in one call
    q_t = ds.q_deg[rng.integers(0, len(ds), N_TIMED)] + rng.normal(0.0, SPREAD_DEG, (N_TIMED, 6))
    t_targets = Targets.from_joints(q_t)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        compensate(kin, t_targets)
        times.append(time.perf_counter() - t0)
    out["time_1000_s"] = statistics.median(times)
    return out


def section(rows: list[dict[str, Any]], label: str, skipped: list[str]) -> list[str]:
    lines = [f"### {label}", "",
             "| rig seed | kinematics | rejected of 400 | uncorrected (mm) | corrected (mm) | factor | predicted (mm) | "
             "corrected / predicted | predicted from std only (mm) | gated model: corrected (mm) | gated, plain reset: "
             "corrected (mm) | tool z error uncorrected → corrected (deg) | 1,000 targets (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, gm, nv = r["calibrated"], r["gated"], r["naive"]
        lines.append(
            f"| {r['seed']} | {r['kinematics']} | {c['rejected']} | {c['uncorrected_mm']:.3f} | "
            f"{c['corrected_mm']:.4f} | {c['uncorrected_mm'] / c['corrected_mm']:.0f}× | {r['predicted_mm']:.4f} | "
            f"{c['corrected_mm'] / r['predicted_mm']:.2f} | {r['predicted_diag_mm']:.3f} | {gm['corrected_mm']:.4f} | {nv['corrected_mm']:.4f} | "
            f"{c['uncorrected_z_deg']:.4f} → {c['corrected_z_deg']:.4f} | {r['time_1000_s']:.3f} |")
    if skipped:
        lines.append(f"\nSeeds skipped: {'; '.join(skipped)}.")
    med = statistics.median
    fac = med(r["calibrated"]["uncorrected_mm"] / r["calibrated"]["corrected_mm"] for r in rows)
    ratio = med(r["calibrated"]["corrected_mm"] / r["predicted_mm"] for r in rows)
    gfac = med(r["gated"]["uncorrected_mm"] / r["gated"]["corrected_mm"] for r in rows)
    nfac = med(r["naive"]["uncorrected_mm"] / r["naive"]["corrected_mm"] for r in rows)
    tmed = med(r["time_1000_s"] for r in rows)
    src = {r["predicted_source"] for r in rows}
    lines += ["", f"Medians over {len(rows)} seeds: error falls {fac:.0f}× with the corrected targets (target ≥ 5×: "
              f"{'met' if fac >= 5 else 'NOT met'}); corrected / predicted = {ratio:.2f} (target ≤ 1.5: "
              f"{'met' if ratio <= 1.5 else 'NOT met'}; predicted = {', '.join(sorted(src))}); gated model "
              f"{gfac:.0f}× (plain reset without the covariance: {nfac:.0f}×); 1,000 targets in {tmed:.3f} s (target ≤ 1 s: {'met' if tmed <= 1 else 'NOT met'}).", ""]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="3 seeds instead of 7")
    args = ap.parse_args()
    seeds = range(300, 303) if args.quick else range(300, 307)
    lines = ["## Corrected program targets (benchmarks/bench_compensate.py)", "",
             f"Machine: {os.cpu_count()} cores shared with other jobs; one BLAS thread. Command: "
             "`.venv/bin/python benchmarks/bench_compensate.py`.", "",
             "Simulated rig (robocal.sim.make_rig): 80 samples on each of the planes at 0°/45°/90°, σ_L 0.02 mm, "
             "σ_D 0.005 mm, calibrated with `--drift none`. 400 joint targets = measured poses + N(0, 2°) per joint, "
             "taught on the nominal model. Errors are RMS TCP position errors of the true robot against the intended "
             "(nominal-FK) positions after the best rigid fit (Kabsch; the rig cannot observe the base frame); "
             "'rejected' targets (near a singularity: the measured region crosses q5 = 0 and the arm is nearly "
             "stretched) are left out. Tool z error: RMS angle of the tool axis after the best rotation. Predicted: "
             "`accuracy.tcp_rms_mm` of RESULT.json when present, else the parameter covariance (recomputed here "
             "as calibrate will report it) propagated to the corrected targets with the rigid-motion modes "
             "removed; 'from std only' ignores the correlations. Gated model: `compensate --gate 2` (changes within "
             "2σ at nominal, the rest conditioned on the covariance); 'plain reset': the same gate from the dh_table std "
             "alone, without a covariance to condition on. Times are wall clock under load from other jobs.", ""]
    for label, mm, deg in (("Injected DH errors 1 mm / 0.1° (the foundation benchmark's rig)", 1.0, 0.1),
                           ("Injected DH errors 2 mm / 0.2° (lengths as large as the calibration's 2 mm prior)", 2.0, 0.2)):
        rows: list[dict[str, Any]] = []
        skipped: list[str] = []
        for seed in seeds:
            r = run_seed(seed, mm, deg)
            if isinstance(r, str):
                skipped.append(r)
            else:
                rows.append(r)
        lines += section(rows, label, skipped) if rows else [f"### {label}", "", "No seed calibrated kinematics.", ""]
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
