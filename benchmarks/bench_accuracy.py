"""Accuracy engine on a realistic simulated rig, against a plain least-squares fit measured in the same run.

The rig (robocal.sim.make_rig): true DH errors 1 mm / 0.15°, one drawstring anchor shared by three planes at
0°/45°/90°, tool orientation varied ±20°, 300 samples per plane, cable noise 0.02 mm, dial noise 0.005 mm, robot
repeatability 0.002° per joint, a 0.1 mm cable drift along each recording, the J3 axis tilted 0.2–0.4° about
link 2's y relative to the parallel J2 (Hayati's β, REALISTIC["tilt_deg"]: a model error standard DH cannot fit); glitches (5–20 mm cable errors) at 0 %,
2 % and 5 %. For each of 10 seeds and each condition:

* ``robocal calibrate DATA.csv --out R.json`` with default flags, run as a command (start-up included), and the
  same with ``--exclude-outliers``;
* a plain fit written here the way a user would with SciPy: ``scipy.optimize.least_squares`` over all 24 DH
  parameters, the anchor, the cable offset and the planes (unit normal + offset), unit weights, default options;
  and the same plain fit plus the one tilt parameter the rig has.

A section of its own (:func:`tilt_section`) compares the rig without the tilt (against the plain DH fit) and with it
(against the plain fit with the tilt), in-process.

Score: the error of held-out TCP-to-TCP distances (60 poses planned in the same region, all pairs) of the
calibrated model against the true robot, as a ratio to the nominal model's error (lower is better). Predicted vs
realized: RESULT.json ``accuracy.tcp_rms_mm`` against the realized TCP position error at the held-out poses after
the best rigid fit (the base frame the rig cannot observe).

    .venv/bin/python benchmarks/bench_accuracy.py [--seeds 10] [--api]   # --api: in-process, no CLI timing
    .venv/bin/python benchmarks/bench_accuracy.py --adequacy-only [--gear-deg 0.06]   # the model check alone

Model adequacy (issue 21 item 5): the same rig, correct and mis-modelled (a joint-angle-dependent gear error on
joints 2 and 3 that no DH parameter holds): RESULT.json ``adequacy`` verdicts and the widened ``accuracy`` against
the realized TCP error. Longer than ~500 lines on purpose: one benchmark, one run — its sections share the rig, the
data and the scoring.
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy (an explicit setting in the environment wins)

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from robocal.calibrate import CalibrationOptions, calibrate  # noqa: E402
from robocal.data import Dataset  # noqa: E402
from robocal.kinematics import RobotModel, fk  # noqa: E402
from robocal.problem import ProblemConfig  # noqa: E402
from robocal.sim import REALISTIC, SimRig, make_rig, tcp_distance_error  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plain_fit import plain_least_squares  # noqa: E402  (the plain fit, also timed as its own process)

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-accuracy.md"
N_PER_PLANE = 300
TILT_DEG = 20.0
CONDITIONS = (("clean", 0.0), ("2% glitches", 0.02), ("5% glitches", 0.05))


ERR_MM, ERR_DEG = 1.0, 0.15  # the rig's true DH errors: N(0, 1 mm) lengths, N(0, 0.15°) angles


def rig_for(seed: int, glitch: float, tilt: float | tuple[float, float] | None = None) -> SimRig:
    """The benchmark's rig; ``tilt`` None: a real arm's Hayati tilts, REALISTIC["tilt_deg"] (0.2–0.4°) at the
    parallel pairs."""
    return make_rig(seed, dh_error_mm=ERR_MM, dh_error_deg=ERR_DEG, glitch_rate=glitch, sigma_q_deg=0.002, drift_mm=0.1,
                    tilt_deg=REALISTIC["tilt_deg"] if tilt is None else tilt)


def data_for(rig: SimRig, seed: int) -> tuple[Dataset, np.ndarray, np.ndarray]:
    """Recorded samples, their glitch mask and the held-out poses (same region, other draws)."""
    rng = np.random.default_rng(1000 + seed)
    q, lab = rig.plan_poses(N_PER_PLANE, rng, tilt_deg=TILT_DEG)
    order = np.concatenate([np.arange(N_PER_PLANE, dtype=float) for _ in rig.planes])
    L, D, glitch = rig.measure(q, lab, rng, order=order)
    ds = Dataset.from_arrays(q, L, D, lab, order=order, source="simulated rig")
    q_hold, _ = rig.plan_poses(20, np.random.default_rng(2000 + seed), tilt_deg=TILT_DEG)
    return ds, glitch, q_hold


def write_csv(ds: Dataset, path: Path) -> None:
    cols = [ds.q_deg[:, i] for i in range(6)] + [ds.L_mm, ds.D_mm]
    with path.open("w", encoding="utf-8") as f:
        f.write("q1,q2,q3,q4,q5,q6,L,D,plane,seq\n")
        for i in range(len(ds)):
            f.write(",".join(f"{c[i]:.9g}" for c in cols) + f",{ds.plane[i]},{int(ds.order[i])}\n")


# ------------------------------------------------------------------ the plain fit a user would write
def run_plain_process(csv: Path, robot: RobotModel, out: Path) -> tuple[float, float]:
    """Wall time (s) of the plain fit as a user runs it, its own process (start-up, imports, CSV read, fit), and
    the fit's time within it (s)."""
    t = time.perf_counter()
    p = subprocess.run([sys.executable, str(REPO / "benchmarks" / "plain_fit.py"), str(csv), "--robot", robot.name,
                        "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=600)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"plain_fit.py failed: {p.stderr.strip()}")
    return wall, float(json.loads(out.read_text(encoding="utf-8"))["fit_s"])


# ------------------------------------------------------------------ scoring
def distance_ratio(model: RobotModel, rig: SimRig, q_hold: np.ndarray) -> float:
    e = tcp_distance_error(model, rig.true, q_hold)
    e0 = tcp_distance_error(rig.nominal, rig.true, q_hold)
    return float(np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(e0**2)))


def rigid_tcp_error(model: RobotModel, truth: RobotModel, q: np.ndarray) -> float:
    """RMS TCP position error (mm) after the best rigid fit (Kabsch) of the model's TCPs onto the truth's."""
    a = fk(model, q)[:, :3, 3]
    b = fk(truth, q)[:, :3, 3]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    e = (a - ca) @ R.T + cb - b
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def predicted_band(res: dict, model: RobotModel, q: np.ndarray, draws: int = 4000,
                   pred: float | None = None) -> tuple[float, float, float, float, float]:
    """What the result's own covariance says about the realized error at poses ``q`` (rigid fit over ``q``
    removed, linearised): (predicted RMS, 5 % and 95 % quantiles of the realized RMS, effective degrees of freedom,
    the chance that realized / ``pred`` falls inside the target 0.6–1.6).

    RMS² = Σ λ_i χ²₁ with λ the eigenvalues of the gauge-free TCP error covariance: with few effective degrees of
    freedom, a realized error far from the predicted RMS is expected, and this band says how far.
    """
    from robocal.accuracy import rigid_basis, tcp_jacobian
    from robocal.kinematics import DH_NAMES

    cov = res.get("covariance") or {}
    names = cov.get("names") or []
    sel = [i for i, n in enumerate(names) if n in DH_NAMES]
    if not sel:
        return float("nan"), float("nan"), float("nan"), float("nan"), float("nan")
    C = np.asarray(cov["matrix"], dtype=float)[np.ix_(sel, sel)]
    p, A = tcp_jacobian(model, q, [DH_NAMES.index(names[i]) for i in sel])
    R = rigid_basis(p - p.mean(axis=0)).reshape(-1, 6)
    A2 = A.reshape(-1, len(sel))
    B = A2 - R @ np.linalg.lstsq(R, A2, rcond=None)[0]
    w, V = np.linalg.eigh(C)
    half = V * np.sqrt(np.maximum(w, 0.0))
    lam = np.linalg.eigvalsh(half.T @ (B.T @ B) @ half) / len(q)
    lam = np.maximum(lam, 0.0)
    chi = np.random.default_rng(0).chisquare(1.0, size=(draws, lam.size))
    rms = np.sqrt(chi @ lam)
    p_in = float(np.mean((rms >= 0.6 * pred) & (rms <= 1.6 * pred))) if pred else float("nan")
    return float(np.sqrt(lam.sum())), float(np.percentile(rms, 5)), float(np.percentile(rms, 95)), \
        float(lam.sum() ** 2 / max((lam**2).sum(), 1e-300)), p_in


def model_of(res: dict, nominal: RobotModel) -> RobotModel:
    """The exported model (RESULT.json ``dh``, tilts included)."""
    return RobotModel.from_dict({"name": nominal.name, "dh": res["dh"]})


def tilt_section(seeds: int) -> tuple[str, list[dict]]:
    """Issue 21's two rigs, clean of glitches (repeatability and drift on), in-process: the untilted rig against
    the plain DH fit, the tilted rig (0.2–0.4° at every parallel pair) against the plain fit with the tilt."""
    from robocal.calibrate import CalibrationOptions, calibrate

    out: list[dict] = []
    for label, tilt in (("untilted", 0.0), ("tilted 0.2–0.4°", None)):
        for seed in range(seeds):
            rig = rig_for(seed, 0.0, tilt)
            ds, _, q_hold = data_for(rig, seed)
            m_plain, _ = plain_least_squares(ds, rig.nominal)
            m_tilt, _ = plain_least_squares(ds, rig.nominal, tilt=True)
            res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions()), default=float))
            m = model_of(res, rig.nominal)
            row = {"rig": label, "seed": seed, "plain": distance_ratio(m_plain, rig, q_hold),
                   "plain_tilt": distance_ratio(m_tilt, rig, q_hold), "default": distance_ratio(m, rig, q_hold),
                   "beta_true": float(rig.true.beta_deg[1]), "beta": float(m.beta_deg[1]),
                   "beta_std": res["dh_table"][1].get("std_beta_deg"),
                   "pred": (res.get("accuracy") or {}).get("tcp_rms_mm"), "real": rigid_tcp_error(m, rig.true, q_hold)}
            out.append(row)
            print(f"{label} seed {seed}: plain {row['plain']:.4f} plain+tilt {row['plain_tilt']:.4f} default "
                  f"{row['default']:.4f} | beta2 {row['beta']:+.3f} (true {row['beta_true']:+.3f}) | pred "
                  f"{row['pred'] or float('nan'):.4f} real {row['real']:.4f}", flush=True)
    lines = [
        "### Axis tilts at the parallel joint pair (issue 21)",
        "",
        "The rig above has, like a real arm, its J3 axis tilted 0.2–0.4° about link 2's y relative to the parallel J2 "
        "(Hayati's β, `REALISTIC[\"tilt_deg\"]`; standard DH has no parameter for it). Here, in-process, no glitches "
        "(repeatability and drift on), the same seeds on the rig without the tilt and with it. Baselines in the same "
        "run: the plain least_squares DH fit above, and the same plain fit plus the one tilt parameter. Score: "
        "held-out TCP-distance error / nominal's (lower is better).",
        "",
        "| rig | plain DH (sum) | plain DH + tilt (sum) | robocal default (sum) | default / plain DH | "
        "default / plain + tilt | worst seed / its baseline | β2 recovered: mean |error| / mean 1σ |"
        " realized / predicted TCP RMS (pooled) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label in ("untilted", "tilted 0.2–0.4°"):
        rs = [r for r in out if r["rig"] == label]
        base = "plain" if label == "untilted" else "plain_tilt"
        worst = max(r["default"] / r[base] for r in rs)
        err = [abs(r["beta"] - r["beta_true"]) for r in rs]
        sd = [r["beta_std"] for r in rs if r["beta_std"]]
        pooled = float(np.sqrt(np.mean([r["real"] ** 2 for r in rs if r["pred"]]) /
                               np.mean([r["pred"] ** 2 for r in rs if r["pred"]])))
        s = {k: sum(r[k] for r in rs) for k in ("plain", "plain_tilt", "default")}
        lines.append(f"| {label} | {s['plain']:.3f} | {s['plain_tilt']:.3f} | {s['default']:.3f} | "
                     f"{s['default'] / s['plain']:.2f} | {s['default'] / s['plain_tilt']:.2f} | {worst:.2f} "
                     f"(vs {'plain DH' if base == 'plain' else 'plain + tilt'}) | "
                     f"{np.mean(err):.3f}° / {np.mean(sd) if sd else float('nan'):.3f}° | {pooled:.2f} |")
    lines += [
        "",
        "Targets (issue 21): untilted ≤ 0.8× the plain DH fit summed over the seeds, tilted ≤ 0.8× the plain fit with "
        "the tilt, no seed above 1.5× its baseline; predicted accuracy pooled realized / predicted within 0.7–1.4 on "
        "both rigs.",
        "",
        "Per seed (default vs its baseline): " + "; ".join(
            f"{r['rig']} {r['seed']}: {r['default']:.3f} vs {r['plain' if r['rig'] == 'untilted' else 'plain_tilt']:.3f}"
            for r in out),
        "",
    ]
    return "\n".join(lines), out


def run_calibrate(csv: Path, out: Path, extra: list[str], api: bool, ds: Dataset, robot: RobotModel) -> tuple[dict, float]:
    t = time.perf_counter()
    if api:
        from robocal.calibrate import CalibrationOptions, calibrate

        res = calibrate(ds, robot, CalibrationOptions(exclude_outliers="--exclude-outliers" in extra))
        return json.loads(json.dumps(res, default=float)), time.perf_counter() - t
    p = subprocess.run([sys.executable, "-m", "app.cli", "calibrate", str(csv), "--robot", robot.name, "--out", str(out),
                        "--quiet", *extra], capture_output=True, text=True, cwd=REPO, timeout=600)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"robocal calibrate failed: {p.stderr.strip()}")
    return json.loads(out.read_text(encoding="utf-8")), wall


def exclusion_stats(res: dict, ds: Dataset, glitch: np.ndarray) -> tuple[float, float]:
    """(share of the glitch rows excluded, share of the clean rows excluded) over the training rows."""
    train_rows = {r["row"] for r in res["train_rows"]} | {i["row"] for i in res["data_issues"]
                                                          if i.get("kind") == "glitch" and i.get("part") == "train"}
    excluded = {i["row"] for i in res["data_issues"] if i.get("kind") == "glitch" and i.get("excluded")
                and i.get("part") == "train"}
    rows = ds.row
    g_rows = {int(r) for r in rows[glitch] if int(r) in train_rows}
    c_rows = {int(r) for r in rows[~glitch] if int(r) in train_rows}
    got_g = len(excluded & g_rows) / max(len(g_rows), 1)
    got_c = len(excluded & c_rows) / max(len(c_rows), 1)
    return got_g, got_c


def plan_loop(seed: int) -> dict:
    """Plan → capture → calibrate on the rig: a first measurement with small patches and the tool straight down,
    the next one planned by robocal.nextplan (tool tilted up to 20°), measured on the rig, calibrated."""
    from robocal.calibrate import CalibrationOptions, calibrate
    from robocal.nextplan import plan_measurement

    rig = make_rig(seed, dh_error_mm=1.0, dh_error_deg=0.15)
    rng = np.random.default_rng(5000 + seed)
    q, lab = rig.plan_poses(30, rng, patch_mm=60.0, tilt_deg=0.5)
    order = np.concatenate([np.arange(30.0)] * 3)
    L, D, _ = rig.measure(q, lab, rng, order=order)
    first = json.loads(json.dumps(calibrate(Dataset.from_arrays(q, L, D, lab, order=order), rig.nominal,
                                            CalibrationOptions()), default=float))
    plan = plan_measurement(rig.nominal, first, Dataset.from_arrays(q, L, D, lab, order=order), n_per_plane=60,
                            tilt_deg=20.0, seed=seed)
    order2 = np.concatenate([np.arange(60.0)] * 3)
    L2, D2, _ = rig.measure(plan.q_deg, plan.plane, rng, order=order2)
    ok = (D2 > rig.stroke_mm[0]) & (D2 < rig.stroke_mm[1])  # a reading off the stroke fails, as on a rig
    second = json.loads(json.dumps(calibrate(Dataset.from_arrays(plan.q_deg[ok], L2[ok], D2[ok], plan.plane[ok],
                                                                 order=order2[ok]), rig.nominal,
                                             CalibrationOptions(test_fraction=0.0)), default=float))
    real = rigid_tcp_error(model_of(second, rig.nominal), rig.true, plan.q_deg)
    return {"seed": seed, "first_kin": first["model_selection"]["kinematics"],
            "first_real": rigid_tcp_error(model_of(first, rig.nominal), rig.true, plan.q_deg),
            "planned": plan.accuracy["tcp_rms_mm"], "second_pred": (second.get("accuracy") or {}).get("tcp_rms_mm"),
            "real": real, "captured": float(ok.mean())}


def oracle_options(rig: SimRig) -> CalibrationOptions:
    """The pipeline told the truth of the rig: its noise levels (fixed, no variance components), its DH error spread
    as the prior, its drift order (linear), one shared anchor, every identifiable parameter, least squares (clean
    data). No estimator of these data knows more; its per-seed losses to the plain fit are the data's, not the
    estimator's."""
    cfg = ProblemConfig(sigma_L_mm=rig.sigma_L_mm, sigma_D_mm=rig.sigma_D_mm, sigma_q_deg=rig.sigma_q_deg,
                        prior_len_mm=ERR_MM, prior_ang_deg=ERR_DEG, auto_weights=False)
    return CalibrationOptions(anchor="shared", drift="poly:1", kinematics="identifiable", prior="fixed",
                              loss="linear", config=cfg)


def loss_rate(seeds: range) -> list[tuple[int, float, float, float]]:
    """(seed, plain, default, oracle) distance ratios on the clean condition, in-process: how often a plain fit beats
    the default on one seed by chance, over more seeds than the main table (the per-seed target's odds), and how
    often it beats the oracle (:func:`oracle_options`) on the same data."""
    from robocal.calibrate import CalibrationOptions, calibrate

    out = []
    for seed in seeds:
        rig = rig_for(seed, 0.0)
        ds, _, q_hold = data_for(rig, seed)
        m_plain, _ = plain_least_squares(ds, rig.nominal)
        res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions()), default=float))
        orc = json.loads(json.dumps(calibrate(ds, rig.nominal, oracle_options(rig)), default=float))
        out.append((seed, distance_ratio(m_plain, rig, q_hold), distance_ratio(model_of(res, rig.nominal), rig, q_hold),
                    distance_ratio(model_of(orc, rig.nominal), rig, q_hold)))
    return out


def ml_vs_forstner(seeds: int) -> list[tuple[int, float, float, float]]:
    """(seed, plain, Förstner, ML) distance ratios on the clean condition (in-process)."""
    from robocal.calibrate import CalibrationOptions, calibrate

    out = []
    for seed in range(seeds):
        rig = rig_for(seed, 0.0)
        ds, _, q_hold = data_for(rig, seed)
        m_plain, _ = plain_least_squares(ds, rig.nominal)
        vals = [distance_ratio(m_plain, rig, q_hold)]
        for vce in ("forstner", "ml"):
            res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions(vce=vce)), default=float))
            vals.append(distance_ratio(model_of(res, rig.nominal), rig, q_hold))
        out.append((seed, vals[0], vals[1], vals[2]))
    return out


# ------------------------------------------------------------------ model adequacy (issue 21, item 5)
GEAR_DEG = 0.06  # the mis-modelled rig's joint-angle-dependent gear error amplitude (deg)


def gear_error(q: np.ndarray) -> np.ndarray:
    """The mis-modelled rig's non-DH effect (N, 6) deg: where joints 2 and 3 really stand minus what they report,
    0.06°·sin(4·q2) and 0.06°·sin(3·q3 + 20°) — smooth in the pose, and no DH parameter can hold it."""
    g = np.zeros_like(q)
    g[:, 1] = GEAR_DEG * np.sin(np.radians(4.0 * q[:, 1]))
    g[:, 2] = GEAR_DEG * np.sin(np.radians(3.0 * q[:, 2] + 20.0))
    return g


def adequacy_run(seed: int, mis_modelled: bool | str, tracker: bool = False) -> dict:
    """One clean-condition run, in-process: the rig of the main table, with the gear error when ``mis_modelled``
    (the robot stands at the reported joint angles plus :func:`gear_error`), with laser-tracker points on every
    sample (σ 0.05 mm per coordinate, the calibration's stated value) when ``tracker``; realized = TCP error of the
    exported model at the held-out poses after the best rigid fit, against the truth (gear error included).
    ``mis_modelled="tilt"``: the rig with its joint-3 tilt (REALISTIC["tilt_deg"], which the model has a parameter
    for) instead of the gear error; otherwise the rig is untilted."""
    rig = rig_for(seed, 0.0, None if mis_modelled == "tilt" else 0.0)
    rng = np.random.default_rng(1000 + seed)
    q, lab = rig.plan_poses(N_PER_PLANE, rng, tilt_deg=TILT_DEG)
    order = np.concatenate([np.arange(N_PER_PLANE, dtype=float) for _ in rig.planes])
    err = gear_error if mis_modelled is True else (lambda v: np.zeros_like(v))

    def truth(v: np.ndarray) -> np.ndarray:
        return fk(rig.true, v + err(v))[:, :3, 3]

    L, D, _ = rig.measure(q + err(q), lab, rng, order=order)
    ds = Dataset.from_arrays(q, L, D, lab, order=order, source="simulated rig")
    if tracker:
        p = truth(q) + rng.normal(0.0, 0.05, (len(q), 3))
        ds = Dataset(ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, ds.order, ds.row, ds.sheet,
                     dict(ds.extra, x=p[:, 0], y=p[:, 1], z=p[:, 2]), ds.issues, ds.source)
    q_hold, _ = rig.plan_poses(20, np.random.default_rng(2000 + seed), tilt_deg=TILT_DEG)
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions()), default=float))
    a = fk(model_of(res, rig.nominal), q_hold)[:, :3, 3]
    b = truth(q_hold)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    R = Vt.T @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))]) @ U.T
    real = float(np.sqrt(np.mean(np.sum(((a - ca) @ R.T + cb - b) ** 2, axis=1))))
    acc, ad = res["accuracy"], res["adequacy"]
    return {"seed": seed, "real": real, "pred": acc["tcp_rms_mm"],
            "cov": (acc.get("covariance_only") or {}).get("tcp_rms_mm", acc["tcp_rms_mm"]),
            "verdicts": {b["label"]: b["verdict"] for b in ad["blocks"].values()},
            "p": {b["label"]: b["p_value"] for b in ad["blocks"].values()},
            "e": {b["label"]: b["model_error_mm"] for b in ad["blocks"].values()}}


def adequacy_section(seeds: int, tracker: bool = False) -> str:
    """Predicted vs realized accuracy with the model check, untilted (correct DH model) and mis-modelled rigs (and
    the same with tracker points when ``tracker``)."""
    cases: list[tuple[str, bool | str, bool]] = [("untilted", False, False), ("mis-modelled", True, False),
                                                 ("tilted", "tilt", False)]
    if tracker:
        cases += [("untilted + tracker", False, True), ("mis-modelled + tracker", True, True),
                  ("tilted + tracker", "tilt", True)]
    runs = {name: [adequacy_run(s, mis, trk) for s in range(seeds)] for name, mis, trk in cases}

    def pooled(rs: list[dict], key: str) -> float:
        return float(np.sqrt(np.mean([r["real"] ** 2 for r in rs])) / np.sqrt(np.mean([r[key] ** 2 for r in rs])))

    lines = [
        "### Model adequacy: every residual block against its noise model, and the widened prediction",
        "",
        f"Clean condition, in-process, default flags, seeds 0–{seeds - 1}. Untilted: the rig above without its "
        f"tilt (a correct DH model). Mis-modelled: the untilted rig whose joints 2 and 3 stand at the reported angle "
        f"plus a gear error {GEAR_DEG}°·sin(4·q2) and {GEAR_DEG}°·sin(3·q3 + 20°) (no parameter holds it). Tilted: "
        "the rig above, its joint-3 axis tilted 0.2–0.4° about link 2's y against the parallel joint 2 (Hayati's β, "
        "which the model has a parameter for). '+ tracker': laser-tracker points on every sample too "
        "(σ 0.05 mm). RESULT.json "
        "`adequacy` checks each block (χ² of the training and held-out rows, correlation of residuals at nearby "
        "poses; level 0.01, Bonferroni over the checks); where a block is not explained `accuracy` is widened "
        "(robocal.adequacy). Realized = TCP error at the 60 held-out poses after the best rigid fit, against the "
        "truth; pooled = RMS(realized) / RMS(predicted) over the seeds (target 0.7–1.4).",
        "",
        "| rig | blocks not explained (cable, dial, tracker) | pooled realized / predicted, covariance alone | "
        "pooled realized / predicted, widened | per seed realized / widened |",
        "|---|---|---|---|---|",
    ]
    for name, rs in runs.items():
        counts = [f"{sum(r['verdicts'][b] != 'explained' for r in rs)} of {len(rs)}" if b in rs[0]["verdicts"]
                  else "—" for b in ("cable", "dial", "tracker")]
        lines.append(f"| {name} | {', '.join(counts)} | {pooled(rs, 'cov'):.2f} | "
                     f"{pooled(rs, 'pred'):.2f} | " + ", ".join(f"{r['real'] / r['pred']:.2f}" for r in rs) + " |")
    null = [p for name, rs in runs.items() if name.startswith("untilted") for r in rs for p in r["p"].values()
            if p is not None]
    if null:
        lines += ["", f"Correct rigs (untilted): of {len(null)} block verdicts, p below 0.01 / 0.05 / 0.10: "
                  + " / ".join(f"{sum(p < a for p in null)}" for a in (0.01, 0.05, 0.10))
                  + " (a calibrated test flags about 1 % / 5 % / 10 %; Bonferroni over the three checks makes it "
                  "conservative)."]
    lines += ["", f"`.venv/bin/python benchmarks/bench_accuracy.py --adequacy-only --seeds {seeds} --gear-deg {GEAR_DEG}"
              + (" --tracker`" if tracker else "`"), ""]
    for name, rs in runs.items():
        for r in rs:
            print(f"adequacy {name} seed {r['seed']}: realized {r['real']:.4f} predicted {r['pred']:.4f} (covariance "
                  f"{r['cov']:.4f}) {r['verdicts']} p {r['p']} e {r['e']}", flush=True)
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--api", action="store_true", help="call robocal.calibrate in-process (no CLI start-up timing)")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--loss-seeds", type=int, default=30, help="seeds of the in-process default-vs-plain loss rate")
    ap.add_argument("--adequacy-only", action="store_true", help="only the model-adequacy section (printed)")
    ap.add_argument("--gear-deg", type=float, default=0.06, help="the mis-modelled rig's gear error amplitude (deg)")
    ap.add_argument("--tracker", action="store_true", help="the model-adequacy section with tracker points too")
    args = ap.parse_args()
    global GEAR_DEG
    GEAR_DEG = args.gear_deg
    if args.adequacy_only:
        print(adequacy_section(args.seeds, args.tracker))
        return 0
    rows: dict[str, list[dict]] = {name: [] for name, _ in CONDITIONS}
    tmp = Path(tempfile.mkdtemp(prefix="robocal-bench-acc-"))
    for seed in range(args.seeds):
        for name, rate in CONDITIONS:
            rig = rig_for(seed, rate)
            ds, glitch, q_hold = data_for(rig, seed)
            csv = tmp / f"s{seed}-{rate}.csv"
            write_csv(ds, csv)
            m_plain, t_plain = plain_least_squares(ds, rig.nominal)
            m_tilt, _ = plain_least_squares(ds, rig.nominal, tilt=True)
            t_plain_cmd, t_plain_cmd_fit = ((float("nan"), float("nan")) if args.api
                                            else run_plain_process(csv, rig.nominal, tmp / "plain.json"))
            res, t_cli = run_calibrate(csv, tmp / "R.json", [], args.api, ds, rig.nominal)
            res_x, t_x = run_calibrate(csv, tmp / "RX.json", ["--exclude-outliers"], args.api, ds, rig.nominal)
            m, mx = model_of(res, rig.nominal), model_of(res_x, rig.nominal)
            g_ex, c_ex = exclusion_stats(res_x, ds, glitch)
            # the exclusion's reference: the clean recording of the same seed without the glitch rows (what a
            # perfect exclusion leaves), in-process
            minus = float("nan")
            if glitch.any():
                clean_ds, _, _ = data_for(rig_for(seed, 0.0), seed)
                ref = json.loads(json.dumps(calibrate(clean_ds.subset(~glitch), rig.nominal, CalibrationOptions()),
                                            default=float))
                minus = distance_ratio(model_of(ref, rig.nominal), rig, q_hold)
            acc = res.get("accuracy") or {}
            band = predicted_band(res, m, q_hold, pred=acc.get("tcp_rms_mm"))
            row = {
                "seed": seed, "plain": distance_ratio(m_plain, rig, q_hold), "default": distance_ratio(m, rig, q_hold),
                "plain_tilt": distance_ratio(m_tilt, rig, q_hold),
                "exclude": distance_ratio(mx, rig, q_hold), "clean_minus": minus,
                "t_plain": t_plain, "t_plain_cmd": t_plain_cmd, "t_plain_cmd_fit": t_plain_cmd_fit, "t_cli": t_cli,
                "t_x": t_x,
                "t_choice": res["model_selection_time_s"], "t_calibrate": res["time_s"],
                "pred": acc.get("tcp_rms_mm"), "real": rigid_tcp_error(m, rig.true, q_hold),
                "pred_hold": band[0], "band_lo": band[1], "band_hi": band[2], "dof": band[3], "p_in": band[4],
                "glitch_excluded": g_ex, "clean_excluded": c_ex, "n_glitch": int(glitch.sum()),
                "kinematics": res["model_selection"]["kinematics"],
                "noise": (res["noise"] or {}).get("sigma_q_deg", [None])[0],
            }
            rows[name].append(row)
            print(f"seed {seed} {name:12s} plain {row['plain']:.3f} default {row['default']:.3f} exclude "
                  f"{row['exclude']:.3f} | pred {row['pred'] or float('nan'):.4f} real {row['real']:.4f} | excluded "
                  f"{g_ex:.0%} glitch {c_ex:.2%} clean | t plain {t_plain:.2f} (process {t_plain_cmd:.2f}, its fit "
                  f"{t_plain_cmd_fit:.2f}) cli {t_cli:.2f} (calibrate "
                  f"{row['t_calibrate']:.2f}, choice {row['t_choice']:.2f}) {row['kinematics']}", flush=True)
    md = report(rows, args)
    tilt_md, _ = tilt_section(args.seeds)
    md += "\n" + tilt_md
    loops = [plan_loop(seed) for seed in range(args.seeds)]
    for lp in loops:
        print(f"plan loop seed {lp['seed']}: first {lp['first_kin']} {lp['first_real']:.4f} mm, planned "
              f"{lp['planned']:.4f}, realized {lp['real']:.4f} ({lp['captured']:.0%} captured)", flush=True)
    pr = [lp["real"] / lp["planned"] for lp in loops]
    md += "\n" + "\n".join([
        "",
        "### The next measurement planned (robocal.nextplan): plan → capture → calibrate",
        "",
        "A first measurement with 60 mm patches and the tool straight down (30 poses per plane), then 60 poses per "
        "plane planned from its result with the tool tilted up to 20°, measured on the rig (a pose whose dial "
        "reading leaves the stroke fails), calibrated. Realized = TCP error of the second calibration at the planned "
        "poses after the best rigid fit; planned = the accuracy predicted before measuring.",
        "",
        "| seed | first: kinematics, realized (mm) | planned (mm) | realized after the plan (mm) | realized / planned |"
        " captured |",
        "|---|---|---|---|---|---|",
        *[f"| {lp['seed']} | {lp['first_kin']}, {lp['first_real']:.4f} | {lp['planned']:.4f} | {lp['real']:.4f} | "
          f"{lp['real'] / lp['planned']:.2f} | {lp['captured']:.0%} |" for lp in loops],
        "",
        f"Realized / planned: median {statistics.median(pr):.2f}, range {min(pr):.2f}–{max(pr):.2f} (target 0.6–1.6).",
        "",
    ])
    lr = loss_rate(range(args.loss_seeds))
    worse = [v for v in lr if v[2] > v[1]]
    p_loss = len(worse) / len(lr)
    md += "\n" + "\n".join([
        "### How often a plain fit wins one seed by chance",
        "",
        f"Clean condition, in-process, seeds 0–{len(lr) - 1}: the default is worse than the plain least_squares fit "
        f"on {len(worse)} of {len(lr)} seeds ({', '.join(f'{s}: {d:.3f} vs {p:.3f}' for s, p, d, _ in worse) or 'none'});"
        f" mean ratio default / plain {np.mean([v[2] for v in lr]) / np.mean([v[1] for v in lr]):.2f}, median of the "
        f"per-seed ratios {statistics.median([v[2] / v[1] for v in lr]):.2f}. At that rate, 10 seeds with no loss "
        f"happen with probability {(1 - p_loss) ** 10:.2f}.",
        "",
        "The oracle is the same pipeline told the rig's truth: its noise levels, its DH error spread as the prior, "
        "its drift order, one anchor, least squares. It is worse than the plain fit on "
        f"{sum(v[3] > v[1] for v in lr)} of {len(lr)} seeds; mean ratio oracle / plain "
        f"{np.mean([v[3] for v in lr]) / np.mean([v[1] for v in lr]):.2f}; default / oracle: mean "
        f"{np.mean([v[2] for v in lr]) / np.mean([v[3] for v in lr]):.2f}, median per seed "
        f"{statistics.median([v[2] / v[3] for v in lr]):.2f}. Seeds where even the oracle loses are losses of the "
        "data (the plain fit's error happens to fall small there), which no estimator of these samples avoids.",
        "",
    ])
    vc = ml_vs_forstner(min(args.seeds, 10))
    md += "\n" + "\n".join([
        "### Variance components: Förstner (REML-like, the default) vs maximum likelihood",
        "",
        "Clean condition, in-process, default flags otherwise; distance-error ratio (lower is better).",
        "",
        "| estimator | mean ratio | mean / plain | worst seed / plain |",
        "|---|---|---|---|",
        *[f"| {name} | {np.mean([v[i] for v in vc]):.3f} | {np.mean([v[i] for v in vc]) / np.mean([v[1] for v in vc]):.2f} | "
          f"{max(v[i] / v[1] for v in vc):.2f} |" for name, i in (("Förstner", 2), ("ML", 3))],
        "",
    ])
    md += "\n" + adequacy_section(min(args.seeds, 10), tracker=True) + "\n"
    print(md)
    if not args.no_write:
        OUT.write_text(md, encoding="utf-8")
    return 0


def report(rows: dict[str, list[dict]], args: argparse.Namespace) -> str:
    med = statistics.median
    clean = {r["seed"]: r for r in rows["clean"]}
    lines = [
        "## Accuracy engine (benchmarks/bench_accuracy.py)",
        "",
        f"Simulated rig, {args.seeds} seeds, {N_PER_PLANE} samples per plane, repeatability 0.002°/joint, 0.1 mm drift, "
        "the J3 axis tilted 0.2–0.4° (Hayati's β; `REALISTIC[\"tilt_deg\"]`); "
        "score = held-out TCP-distance error vs truth, as a ratio to the nominal model (lower is better). "
        f"{'In-process (--api).' if args.api else 'robocal calibrate run as a command, default flags.'} "
        "The scored model is the exported one: the chosen model refit on every sample after the held-out check "
        "(RESULT.json `final_fit`), as the plain fit uses every sample. "
        "`.venv/bin/python benchmarks/bench_accuracy.py`",
        "",
        "| condition | plain least_squares (mean) | plain + tilt (mean) | robocal default (mean) | "
        "default / plain: mean, worst seed | default / plain + tilt: mean, worst seed | "
        "seeds worse than plain | --exclude-outliers (mean) | default / clean, worst | exclude / clean, worst | "
        "glitch rows excluded (min) | clean rows excluded (max) | exclude / (clean minus the glitch rows), worst |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, _ in CONDITIONS:
        rs = rows[name]
        ratio = [r["default"] / r["plain"] for r in rs]
        dc = [r["default"] / clean[r["seed"]]["default"] for r in rs]
        xc = [r["exclude"] / clean[r["seed"]]["default"] for r in rs]
        ge = [r["glitch_excluded"] for r in rs if r["n_glitch"]]
        ce = [r["clean_excluded"] for r in rs]
        xm = [r["exclude"] / r["clean_minus"] for r in rs if r["clean_minus"] == r["clean_minus"]]
        rt = [r["default"] / r["plain_tilt"] for r in rs]
        lines.append(
            f"| {name} | {np.mean([r['plain'] for r in rs]):.3f} | {np.mean([r['plain_tilt'] for r in rs]):.3f} | "
            f"{np.mean([r['default'] for r in rs]):.3f} | "
            f"{np.mean([r['default'] for r in rs]) / np.mean([r['plain'] for r in rs]):.2f}, {max(ratio):.2f} | "
            f"{np.mean([r['default'] for r in rs]) / np.mean([r['plain_tilt'] for r in rs]):.2f}, {max(rt):.2f} | "
            f"{sum(x > 1 for x in ratio)} of {len(rs)} | {np.mean([r['exclude'] for r in rs]):.3f} | "
            f"{np.mean(dc):.2f}, {max(dc):.2f} | {np.mean(xc):.2f}, {max(xc):.2f} | "
            f"{min(ge) if ge else float('nan'):.0%} | {max(ce):.2%} | "
            + (f"{np.mean(xm):.2f}, {max(xm):.2f} |" if xm else "— |"))
    allr = [r for rs in rows.values() for r in rs]
    pr = [r["real"] / r["pred"] for r in allr if r["pred"]]
    lines += [
        "",
        "The last column compares --exclude-outliers with the clean recording of the same seed minus exactly the "
        "glitch rows (what a perfect exclusion leaves): where exclude / clean exceeds 1.1 but this ratio is near 1, "
        "the gap is the information those rows carried, not a flaw of the exclusion.",
        "",
        f"Predicted vs realized TCP error (realized / predicted, after the best rigid fit): median {med(pr):.2f}, "
        f"range {min(pr):.2f}–{max(pr):.2f} over {len(pr)} runs (target 0.6–1.6 on every seed).",
        "",
        "How far a realized error may fall from its prediction follows from the covariance itself: the squared RMS "
        "error is a sum of χ²₁ terms weighted by the eigenvalues of the gauge-free TCP error covariance at the "
        "held-out poses, so few effective degrees of freedom mean a wide band. "
        f"Effective degrees of freedom: median {med([r['dof'] for r in allr if r['pred']]):.1f}; the covariance's "
        "own 90 % band for realized / predicted (held-out poses): median "
        f"{med([r['band_lo'] / r['pred_hold'] for r in allr if r['pred']]):.2f}–"
        f"{med([r['band_hi'] / r['pred_hold'] for r in allr if r['pred']]):.2f}; realized inside its run's band: "
        f"{sum(r['band_lo'] <= r['real'] <= r['band_hi'] for r in allr if r['pred'])} of "
        f"{sum(1 for r in allr if r['pred'])} runs (90 % expected if the prediction is calibrated); "
        f"realized / predicted at the held-out poses: median "
        f"{med([r['real'] / r['pred_hold'] for r in allr if r['pred']]):.2f}. "
        "The chance that realized / predicted lands inside 0.6–1.6, from each run's own covariance: median "
        f"{med([r['p_in'] for r in allr if r['pred']]):.2f}; expected runs inside: "
        f"{sum(r['p_in'] for r in allr if r['pred']):.1f} of {sum(1 for r in allr if r['pred'])} "
        f"(realized: {sum(0.6 <= r['real'] / r['pred'] <= 1.6 for r in allr if r['pred'])}); chance that all "
        f"{len(rows['clean'])} clean seeds land inside: {float(np.prod([r['p_in'] for r in rows['clean'] if r['pred']])):.2f}.",
        "",
        "| wall time, median (s) | plain least_squares | plain fit (process) | of which its fit | "
        "robocal calibrate (command) | of which calibrate() | of which model choice | --exclude-outliers (command) |",
        "|---|---|---|---|---|---|---|---|",
        f"| {len(allr)} runs | {med([r['t_plain'] for r in allr]):.2f} | {med([r['t_plain_cmd'] for r in allr]):.2f} | "
        f"{med([r['t_plain_cmd_fit'] for r in allr]):.2f} | "
        f"{med([r['t_cli'] for r in allr]):.2f} | "
        f"{med([r['t_calibrate'] for r in allr]):.2f} | {med([r['t_choice'] for r in allr]):.2f} | "
        f"{med([r['t_x'] for r in allr]):.2f} |",
        "",
        f"Per run, the command / the plain fit's process on the same CSV (both started as a user starts them: "
        f"`robocal calibrate DATA.csv --out R.json`, and `benchmarks/plain_fit.py DATA.csv`, whose start-up, imports "
        f"of numpy, SciPy and the kinematics, CSV read and fit are timed): median "
        f"{med([r['t_cli'] / r['t_plain_cmd'] for r in allr]):.2f}× (target ≤ 0.5×). "
        f"calibrate() / plain fit on the same data (calibrate() as timed inside the command, its first call "
        f"in a fresh process, lazy imports included; the plain fit in this process, warm): median "
        f"{med([r['t_calibrate'] / r['t_plain'] for r in allr]):.2f}×; the command / plain fit in this process: median "
        f"{med([r['t_cli'] / r['t_plain'] for r in allr]):.2f}× (the command adds Python's start-up, imports and I/O: "
        f"median {med([r['t_cli'] - r['t_calibrate'] for r in allr]):.2f} s).",
        "",
        "Per seed (clean): " + ", ".join(f"{r['seed']}: {r['default']:.3f} vs {r['plain']:.3f}" for r in rows["clean"]),
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
