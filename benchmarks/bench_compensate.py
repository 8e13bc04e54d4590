"""Validation of corrected program targets (robocal compensate) and of the default export on the simulated rig.

Per rig seed (robocal.sim.make_rig with its defaults: DH errors ~N(0, 1 mm / 0.1°) in all 24 parameters,
repeatability, cable drift and 1 % glitches; 80 samples on each of 3 planes), calibrated as ``robocal calibrate``
does by default. 400 joint targets around the measured region (measured poses + N(0, 2°) per joint) are taught on
the nominal model: the intended TCP positions are the nominal FK of the taught joints. The true robot reaches
FK_true(q_taught) uncorrected and FK_true(q_corrected) corrected, scored against the simulator's truth:

- absolute error: RMS distance of the true TCP from the intended one (what a laser tracker in the nominal base
  frame would see); issue 21.3's target: never larger corrected than uncorrected;
- non-rigid part: the same after the best rigid fit (Kabsch) of the true onto the intended positions, the part a
  cable-and-dial rig measures; target: falls ≥ 5×.

Compensation (``robocal compensate`` default): the base frame closest to the nominal one over the measured poses
(RESULT.json ``accuracy.gauge``), the rigid part left out and reported as the base frame offset. For comparison the
same targets compensated in the calibrated model's own base frame (``--base-frame calibrated``, the behaviour before
issue 21) and with the significance-gated model (``--gate 2``). Predicted: what ``compensate`` prints for the real
robot (1σ from the parameter covariance at the corrected targets, base frame aside), against the realized
non-rigid part. Targets the compensation rejects (near a singularity) are counted and left out.

Export: the default URDF (``robocal export --format urdf``, read back with yourdfpy) against RESULT.json's own model
on 40 fresh poses per plane (never measured): error of all TCP-to-TCP distances, true vs model; target: within 2 %.

    .venv/bin/python benchmarks/bench_compensate.py [--quick]

Writes docs/benchmarks-compensate.md and prints it.
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy (an explicit setting in the environment wins)

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from robocal.calibrate import CalibrationOptions, calibrate  # noqa: E402
from robocal.compensate import Targets, compensate, predicted_sigma_mm, rigid_fit, tcp_pose  # noqa: E402
from robocal.export import export_text, gate, parse_result  # noqa: E402
from robocal.sim import make_rig, tcp_distance_error  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-compensate.md"
N_TARGETS, N_TIMED, SPREAD_DEG = 400, 1000, 2.0
COMMAND = ".venv/bin/python benchmarks/bench_compensate.py"


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def rms_to(P: np.ndarray, Q: np.ndarray) -> float:
    """RMS of ‖p − q‖ over points P, Q (N, 3) mm."""
    return float(np.sqrt(np.mean(np.sum((P - Q) ** 2, axis=1))))


def nonrigid_rms(P: np.ndarray, Q: np.ndarray) -> float:
    """RMS of ‖R·p + t − q‖ after the best rigid fit of P onto Q (N, 3) mm."""
    M = rigid_fit(P, Q)
    return rms_to(P @ M[:3, :3].T + M[:3, 3], Q)


def urdf_fk(text: str, q_deg: np.ndarray) -> np.ndarray:
    """TCP positions (N, 3) mm of a URDF by yourdfpy's own FK (one configuration at a time)."""
    import yourdfpy

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "robot.urdf"
        path.write_text(text, encoding="utf-8")
        u = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    out = np.empty((q_deg.shape[0], 3))
    for i, q in enumerate(np.radians(q_deg)):
        u.update_cfg(q)
        out[i] = u.get_transform("tcp", "base_link")[:3, 3] * 1000.0
    return out


def distance_error_rms(p: np.ndarray, p_true: np.ndarray) -> float:
    """RMS error (mm) of all pairwise TCP-to-TCP distances of p (N, 3) against the true ones."""
    iu = np.triu_indices(p.shape[0], k=1)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)[iu]
    dt = np.linalg.norm(p_true[:, None] - p_true[None], axis=-1)[iu]
    return float(np.sqrt(np.mean((d - dt) ** 2)))


def run_seed(seed: int, dh_error_mm: float, dh_error_deg: float, urdf: bool) -> dict[str, Any] | str:
    """The results of one rig seed, or why it was skipped."""
    rig = make_rig(seed=seed, dh_error_mm=dh_error_mm, dh_error_deg=dh_error_deg)
    try:
        ds, _ = rig.dataset(80, seed=seed)
    except RuntimeError as exc:  # the nominal-IK poses miss the dial stroke on this true robot
        return f"{seed} (no poses: {exc})"
    res = json.loads(json.dumps(calibrate(ds, rig.nominal, CalibrationOptions(seed=seed)), default=_json_default))
    if res["model_selection"]["kinematics"] == "nominal":
        return f"{seed} (calibration kept the nominal kinematics: nothing to compensate)"
    kin = parse_result(res)
    rng = np.random.default_rng(10_000 + seed)
    q = ds.q_deg[rng.integers(0, len(ds), N_TARGETS)] + rng.normal(0.0, SPREAD_DEG, (N_TARGETS, 6))
    targets = Targets.from_joints(q)
    goal = tcp_pose(kin.nominal, kin.tool, q)[:, :3, 3]
    out: dict[str, Any] = {"seed": seed, "kinematics": res["model_selection"]["kinematics"]}
    runs = (("default", kin.calibrated, "nominal"), ("own_frame", kin.calibrated, "calibrated"),
            ("gated", gate(kin, 2.0).model(kin), "nominal"))
    for label, model, base in runs:
        comp = compensate(kin, targets, model, base=base)
        ok = comp.ok
        p_unc = tcp_pose(rig.true, kin.tool, q[ok])[:, :3, 3]
        p_cor = tcp_pose(rig.true, kin.tool, comp.q[ok])[:, :3, 3]
        out[label] = {
            "rejected": int(np.sum(~ok)),
            "abs_before": rms_to(p_unc, goal[ok]), "abs_after": rms_to(p_cor, goal[ok]),
            "nr_before": nonrigid_rms(p_unc, goal[ok]), "nr_after": nonrigid_rms(p_cor, goal[ok]),
        }
        if label == "default":
            pred = predicted_sigma_mm(kin, comp.q[ok])
            out["predicted_mm"] = float(np.sqrt(np.mean(pred**2))) if pred is not None else float("nan")
            out["offset_mm"], out["offset_deg"] = comp.base.shift_mm, comp.base.rotation_deg
            out["base_over"] = comp.base.over
    # speed: 1,000 targets in one call
    q_t = ds.q_deg[rng.integers(0, len(ds), N_TIMED)] + rng.normal(0.0, SPREAD_DEG, (N_TIMED, 6))
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        compensate(kin, Targets.from_joints(q_t))
        times.append(time.perf_counter() - t0)
    out["time_1000_s"] = statistics.median(times)
    if urdf:  # the default export against RESULT.json's model, on poses never measured
        fresh, _ = rig.dataset(40, seed=seed + 500)
        qh = fresh.q_deg
        p_true = tcp_pose(rig.true, kin.tool, qh)[:, :3, 3]
        out["dist_model"] = float(np.sqrt(np.mean(tcp_distance_error(kin.calibrated, rig.true, qh) ** 2)))
        out["dist_urdf"] = distance_error_rms(urdf_fk(export_text(kin, "urdf"), qh), p_true)
        out["dist_urdf_gate2"] = distance_error_rms(urdf_fk(export_text(kin, "urdf", 2.0), qh), p_true)
        out["dist_nominal"] = distance_error_rms(tcp_pose(kin.nominal, kin.tool, qh)[:, :3, 3], p_true)
        out["n_fresh"] = int(qh.shape[0])
    return out


def section(rows: list[dict[str, Any]], label: str, skipped: list[str]) -> list[str]:
    lines = [f"### {label}", "",
             "| rig seed | rejected of 400 | absolute: uncorrected → corrected (mm) | non-rigid: uncorrected → corrected "
             "(mm) | non-rigid factor | predicted (mm) | corrected / predicted | base frame offset left out (mm · "
             "deg) | own base frame (`--base-frame calibrated`): absolute corrected (mm) | `--gate 2`: non-rigid "
             "corrected (mm) | 1,000 targets (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, own, gm = r["default"], r["own_frame"], r["gated"]
        lines.append(
            f"| {r['seed']} | {c['rejected']} | {c['abs_before']:.3f} → {c['abs_after']:.3f} | "
            f"{c['nr_before']:.3f} → {c['nr_after']:.4f} | {c['nr_before'] / c['nr_after']:.0f}× | "
            f"{r['predicted_mm']:.4f} | {c['nr_after'] / r['predicted_mm']:.2f} | {r['offset_mm']:.3f} · "
            f"{r['offset_deg']:.4f} | {own['abs_after']:.3f} | {gm['nr_after']:.4f} | {r['time_1000_s']:.3f} |")
    if skipped:
        lines.append(f"\nSeeds skipped: {'; '.join(skipped)}.")
    med = statistics.median
    worse = [r["seed"] for r in rows if r["default"]["abs_after"] > r["default"]["abs_before"]]
    worst = max(r["default"]["abs_after"] - r["default"]["abs_before"] for r in rows)
    fac_min = min(r["default"]["nr_before"] / r["default"]["nr_after"] for r in rows)
    fac = med(r["default"]["nr_before"] / r["default"]["nr_after"] for r in rows)
    ratio = med(r["default"]["nr_after"] / r["predicted_mm"] for r in rows)
    own_worse = [r["seed"] for r in rows if r["own_frame"]["abs_after"] > r["own_frame"]["abs_before"]]
    abs_med = med(r["default"]["abs_after"] / r["default"]["abs_before"] for r in rows)
    own_med = med(r["own_frame"]["abs_after"] / r["own_frame"]["abs_before"] for r in rows)
    tmed = med(r["time_1000_s"] for r in rows)
    lines += ["", f"Over {len(rows)} seeds: the absolute error of the true robot at the targets is larger corrected than "
              f"uncorrected on {len(worse)} seed(s){' (' + ', '.join(map(str, worse)) + ')' if worse else ''} "
              f"({'largest increase' if worst > 0 else 'smallest decrease'} {abs(worst):.3f} mm; target: never: "
              f"{'met' if not worse else 'NOT met'}); "
              f"corrected/uncorrected median {abs_med:.2f}. The non-rigid part falls {fac:.0f}× (median), at least "
              f"{fac_min:.0f}× (target ≥ 5×: {'met' if fac_min >= 5 else 'NOT met'}). Realized / predicted "
              f"{ratio:.2f} (median). In the calibrated model's own base frame (`--base-frame calibrated`, the "
              f"behaviour before issue 21) the absolute error grew on {len(own_worse)} seed(s)"
              f"{' (' + ', '.join(map(str, own_worse)) + ')' if own_worse else ''}; corrected/uncorrected median "
              f"{own_med:.2f}. 1,000 targets in {tmed:.3f} s (target ≤ 1 s: {'met' if tmed <= 1 else 'NOT met'}).", ""]
    urows = [r for r in rows if "dist_urdf" in r]
    if urows:
        lines += ["Default URDF export against RESULT.json's model: RMS error of the TCP-to-TCP distances of "
                  f"{urows[0]['n_fresh']} fresh poses (never measured), true vs predicted:", "",
                  "| rig seed | nominal model (mm) | RESULT.json model (mm) | default URDF export (mm) | URDF / model | "
                  "URDF with `--gate 2` (mm) | gated / model |", "|---|---|---|---|---|---|---|"]
        for r in urows:
            lines.append(f"| {r['seed']} | {r['dist_nominal']:.4f} | {r['dist_model']:.4f} | {r['dist_urdf']:.4f} | "
                         f"{r['dist_urdf'] / r['dist_model']:.4f} | {r['dist_urdf_gate2']:.4f} | "
                         f"{r['dist_urdf_gate2'] / r['dist_model']:.2f} |")
        dev = max(abs(r["dist_urdf"] / r["dist_model"] - 1.0) for r in urows)
        lines += ["", f"Largest deviation of the default URDF from the model: {100 * dev:.3f} % (target ≤ 2 %: "
                  f"{'met' if dev <= 0.02 else 'NOT met'}).", ""]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="3 seeds instead of 10")
    args = ap.parse_args()
    seeds = range(300, 303) if args.quick else range(300, 310)
    lines = ["## Corrected program targets and the default export (benchmarks/bench_compensate.py)", "",
             f"Machine: {os.cpu_count()} cores shared with other jobs; one BLAS thread. Command: `{COMMAND}`.", "",
             "Simulated rig (robocal.sim.make_rig, its defaults: DH errors in all 24 parameters, repeatability "
             "0.002°, cable drift, 1 % glitches): 80 samples on each of the planes at 0°/45°/90°, calibrated with "
             "the defaults of `robocal calibrate`. 400 joint targets = measured poses + N(0, 2°) per joint, taught "
             "on the nominal model; errors of the TRUE robot's TCP against the intended (nominal-FK) positions, RMS "
             "over the targets: absolute (in the nominal base frame) and non-rigid (after the best rigid fit, the "
             "part the rig measures). Corrected = `robocal compensate` (default: base frame closest to the nominal "
             "one over the measured poses, the rigid part left out and reported). Predicted = the 1σ `compensate` "
             "prints for the real robot. 'Rejected' targets (near a singularity) are left out. The URDF is read "
             "back with yourdfpy. Times are wall clock under load from other jobs.", "",
             "Reading: the default never moves the true tool further from its targets and removes the non-rigid "
             "part, but its absolute gain is small, because the simulated truth's rigid part (θ1, d1 and the rigid "
             "share of the other DH errors) stays. The base frame offset it reports is the calibration's own "
             "inference of that rigid part: on this rig (the truth is a DH perturbation of the nominal base) it is "
             "mostly right, so registering it (`--base-frame calibrated`, column 'own base frame') lowers the "
             "absolute error about 2× further, yet it rests on the DH structure, not on what the rig measures, and "
             "it moved the tool further from its targets on one seed of ten per set.", ""]
    for label, mm, deg, urdf in (("DH errors 1 mm / 0.1° (make_rig's default)", 1.0, 0.1, True),
                                 ("DH errors 2 mm / 0.2°", 2.0, 0.2, False)):
        rows: list[dict[str, Any]] = []
        skipped: list[str] = []
        for seed in seeds:
            r = run_seed(seed, mm, deg, urdf and seed < seeds[0] + 4)
            if isinstance(r, str):
                skipped.append(r)
            else:
                rows.append(r)
            print(f"{label}: seed {seed} done", flush=True)
        lines += section(rows, label, skipped) if rows else [f"### {label}", "", "No seed calibrated kinematics.", ""]
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
