"""Foundation and 'below the floor' targets: HSR-P accuracy over 10 splits, plane 1 alone, LM speed, the
simulated rig's recovery, drift and glitch screening. Writes docs/benchmarks-foundation.md.

    .venv/bin/python benchmarks/bench_foundation.py [--quick]
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()

import argparse  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from robocal.calibrate import CalibrationOptions, calibrate, fit, split_indices  # noqa: E402
from robocal.io import load_dataset  # noqa: E402
from robocal.kinematics import PRESETS, RobotModel  # noqa: E402
from robocal.problem import ProblemConfig  # noqa: E402
from robocal.sim import make_rig, tcp_distance_error  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
HSRP = REPO.parent / "shared" / "data" / "HSR-P.xlsx"
OUT = REPO / "docs" / "benchmarks-foundation.md"
ROBOT = PRESETS["HSR-JR680"]
BOUND_LEN, BOUND_ANG = 5.0, 2.0


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def within_bounds(res: dict) -> bool:
    d = np.array([[r["delta_alpha_deg"], r["delta_a_mm"], r["delta_d_mm"], r["delta_theta_offset_deg"]] for r in res["dh_table"]])
    return bool(np.all(np.abs(d[:, [0, 3]]) <= BOUND_ANG + 1e-9) and np.all(np.abs(d[:, [1, 2]]) <= BOUND_LEN + 1e-9))


def hsrp_runs(ds, planes: list[str], seeds: range, **kw) -> list[dict]:
    sub = ds.plane_subset(planes)
    out = []
    for seed in seeds:
        res = calibrate(sub, ROBOT, CalibrationOptions(per_plane=200, seed=seed, **kw))
        out.append(res)
    return out


def table(rows: list[dict], label: str) -> list[str]:
    b = np.array([[r["metrics"]["before"][k] for k in ("rmse_mm", "mean_mm", "max_mm")] for r in rows])
    t = np.array([[r["metrics"]["test"][k] for k in ("rmse_mm", "mean_mm", "max_mm")] for r in rows])
    worse = int(np.sum(t[:, 0] > b[:, 0] + 1e-12))
    ok = all(within_bounds(r) for r in rows)
    kin = ", ".join(sorted({r["model_selection"]["kinematics"] for r in rows}))
    drift = ", ".join(str(d) for d in sorted({r["model_selection"]["drift_order"] for r in rows}))
    return [
        f"| {label} | {b[:, 0].mean():.3f} / {b[:, 1].mean():.3f} / {b[:, 2].mean():.2f} | "
        f"{t[:, 0].mean():.3f} / {t[:, 1].mean():.3f} / {t[:, 2].mean():.2f} | {worse} | {'yes' if ok else 'NO'} | "
        f"{kin} | {drift} | {statistics.median(r['time_s'] for r in rows):.2f} |"
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="3 seeds instead of 10")
    args = ap.parse_args()
    seeds = range(3) if args.quick else range(10)
    lines = ["## Foundation, drift and glitch targets (benchmarks/bench_foundation.py)", "",
             f"Machine: {os.cpu_count()} cores; one BLAS thread per process. Command: "
             "`.venv/bin/python benchmarks/bench_foundation.py`.", ""]
    if HSRP.exists():
        ds = load_dataset(HSRP, exclude_outliers=True)
        lines += [
            "### HSR-P (200 random samples per plane, 160 train / 40 test, seeds "
            f"{seeds.start}–{seeds.stop - 1}, means over seeds)", "",
            "'Before' is the nominal kinematics with the drawstring set-up (anchor, cable offset per anchor group) "
            "and planes fitted on the same training samples: the 'nominal model with per-plane anchors' of the issue. "
            "Our split protocol (`robocal.calibrate.split_indices`) draws different samples than the one that gave the "
            "issue's 0.322 mm, so compare a row's two columns, which share splits.", "",
            "| run | before RMSE / mean / MAX (mm) | test RMSE / mean / MAX (mm) | seeds worse than before | DH within ±5 mm / ±2° | kinematics chosen | drift order | median time per calibration (s) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        h3 = hsrp_runs(ds, ["HSR-P1", "HSR-P2", "HSR-P3"], seeds, drift="none")
        lines += table(h3, "H3, LM, `--drift none`")
        h3d = hsrp_runs(ds, ["HSR-P1", "HSR-P2", "HSR-P3"], seeds, drift="auto")
        lines += table(h3d, "H3, LM, `--drift auto` (the default)")
        h3k = hsrp_runs(ds, ["HSR-P1", "HSR-P2", "HSR-P3"], seeds, kinematics="identifiable", drift="none")
        lines += table(h3k, "H3, LM, kinematics forced on (no CV guard)")
        p1 = hsrp_runs(ds, ["HSR-P1"], seeds, drift="none")
        lines += table(p1, "plane 1 alone, LM, `--drift none`")
        p1d = hsrp_runs(ds, ["HSR-P1"], seeds)
        lines += table(p1d, "plane 1 alone, LM, `--drift auto`")
        p1k = hsrp_runs(ds, ["HSR-P1"], seeds, kinematics="identifiable", drift="none")
        lines += table(p1k, "plane 1 alone, kinematics forced on")
        # the LM solve itself on 480 samples
        sub = ds.plane_subset(["HSR-P1", "HSR-P2", "HSR-P3"])
        times, iters = [], []
        for seed in seeds:
            tr, _ = split_indices(sub, 0.2, seed, 200)
            train = sub.subset(tr)
            t0 = time.perf_counter()
            f = fit(train, ROBOT, ProblemConfig(anchor="per-plane"), "identifiable")
            times.append(time.perf_counter() - t0)
            iters.append(f.result.nit)
        lines += ["", f"One LM calibration of the 480 HSR-P training samples (set-up fit, identifiability, kinematic "
                  f"LM with variance-component reweighting; no CV): median {statistics.median(times):.3f} s wall, "
                  f"median {statistics.median(iters)} iterations (target ≤ 0.5 s). The full pipeline with the CV model "
                  f"choice: median {statistics.median(r['time_s'] for r in h3):.2f} s (`--drift none`), "
                  f"{statistics.median(r['time_s'] for r in h3d):.2f} s (`--drift auto`).", ""]
    else:
        lines += [f"HSR-P not found at {HSRP}: HSR-P rows skipped.", ""]
    # simulated rig
    lines += ["### Simulated rig (three planes 0°/45°/90°, tool tilts ±12°, 1 mm / 0.1° injected DH errors, "
              "σ_L 0.02 mm, σ_D 0.005 mm; 80 samples per plane, 20 % held out)", "",
              "| rig seed | TCP-to-TCP distance error RMS, nominal (mm) | calibrated (mm) | factor | kinematics chosen |",
              "|---|---|---|---|---|"]
    factors = []
    for seed in seeds:
        rig = make_rig(seed=100 + seed)
        data, _ = rig.dataset(80, seed=seed)
        res = calibrate(data, rig.nominal, CalibrationOptions(seed=seed, drift="none",
                                                              config=ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)))
        qh, _ = rig.plan_poses(40, np.random.default_rng(1000 + seed))
        b = rms(tcp_distance_error(rig.nominal, rig.true, qh))
        a = rms(tcp_distance_error(RobotModel.from_dict({"dh": res["dh"]}), rig.true, qh))
        factors.append(b / a)
        lines.append(f"| {100 + seed} | {b:.3f} | {a:.4f} | {b / a:.0f}× | {res['model_selection']['kinematics']} |")
    lines += ["", f"Median improvement {statistics.median(factors):.0f}× (target ≥ 7×), worst {min(factors):.0f}×.", ""]
    # drift and glitches
    lines += ["### Simulated drift and glitches", "", "| rig seed | true drift (mm) | recovered span (mm) | error | "
              "glitches flagged | clean samples flagged |", "|---|---|---|---|---|---|"]
    for seed in seeds:
        rig = make_rig(seed=200 + seed, drift_mm=0.5, glitch_rate=0.02)
        data, glitch = rig.dataset(100, seed=seed)
        res = calibrate(data, rig.nominal, CalibrationOptions(seed=seed, drift="auto", loss="soft_l1",
                                                              config=ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)))
        spans = res["drift"]["span_mm"] or {pl: 0.0 for pl in rig.drift_mm}
        err = max(abs(spans[pl] - abs(v)) / abs(v) for pl, v in rig.drift_mm.items())
        flagged = {i["row"] for i in res["data_issues"] if i["kind"] == "glitch"}
        g_rows = set(data.row[glitch].tolist())
        c_rows = set(data.row[~glitch].tolist())
        lines.append(f"| {200 + seed} | 0.5 | {', '.join(f'{v:.3f}' for v in spans.values())} | {100 * err:.0f} % | "
                     f"{len(flagged & g_rows)}/{len(g_rows)} | {len(flagged & c_rows)}/{len(c_rows)} |")
    lines.append("")
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
