"""Per-solver regression snapshot: final cost, iterations, evaluations, recovered-parameter error and solver time
on the test problems of tests/test_solvers.py and tests/test_ampc.py (plus a glitchy rig with soft_l1 and one
HSR-P split). Used to check a solver refactor changes no result: run before and after, then compare.

    .venv/bin/python docs/dev/solver_baseline.py OUT.json [--compare BEFORE.json] [--no-hsrp]

Timings are the minimum of ``--repeat`` solver calls (default 3) from the pipeline's start point; on a loaded
machine only large differences mean anything.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from robocal.calibrate import fit, split_indices  # noqa: E402
from robocal.kinematics import PRESETS  # noqa: E402
from robocal.problem import ProblemConfig  # noqa: E402
from robocal.sim import make_rig, tcp_distance_error  # noqa: E402
from robocal.solvers import available, get_solver  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def _rms(v: Any) -> float:
    return float(np.sqrt(np.mean(np.asarray(v) ** 2)))


def _seed(method: str) -> dict[str, Any]:
    return {"seed": 0} if "seed" in inspect.signature(get_solver(method)).parameters else {}


def _run(rig: Any, data: Any, cfg: ProblemConfig, method: str, q_check: Any, repeat: int, loss: str = "linear",
         **opts: Any) -> dict[str, Any]:
    f = fit(data, rig.nominal, cfg, "identifiable", method, loss=loss, solver_options={**_seed(method), **opts})
    res = f.result
    solver = get_solver(method)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        again = solver(f.problem, f.setup_result.x, loss=loss, f_scale=3.0, **_seed(method), **opts)
        times.append(time.perf_counter() - t0)
        assert again.cost == res.cost, (method, again.cost, res.cost)
    return {"cost": res.cost, "nit": res.nit, "nfev": res.nfev, "status": res.status,
            "tcp_err_mm": _rms(tcp_distance_error(f.problem.robot_of(res.x), rig.true, q_check)),
            "time_s": min(times)}


def snapshot(repeat: int, hsrp: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    cfg = ProblemConfig(anchor="shared", sigma_L_mm=0.02, sigma_D_mm=0.005, auto_weights=False)
    rig = make_rig(seed=3)
    data = rig.dataset(60, seed=1)[0]
    q_check = rig.plan_poses(30, np.random.default_rng(99))[0]
    for m in available():
        out[f"sim60/{m}"] = _run(rig, data, cfg, m, q_check, repeat)
        print(f"sim60/{m}", out[f"sim60/{m}"], flush=True)
    # the glitchy rig with the robust loss, every solver (linear for reference)
    g = make_rig(5, glitch_rate=0.03)
    gd = g.dataset(60, seed=15)[0]
    gcfg = ProblemConfig(anchor="shared", sigma_L_mm=g.sigma_L_mm, sigma_D_mm=g.sigma_D_mm, auto_weights=False)
    gq = g.plan_poses(30, np.random.default_rng(105))[0]
    for m in available():
        for loss in ("linear", "soft_l1"):
            key = f"glitch60-{loss}/{m}"
            out[key] = _run(g, gd, gcfg, m, gq, 1, loss=loss)
            print(key, out[key], flush=True)
    # tests/test_ampc.py cases: 160 per plane, shared and per-plane anchors
    for seed, per_plane in ((3, False), (4, True)):
        r = make_rig(seed, per_plane_anchors=per_plane)
        d = r.dataset(160, seed=seed + 10)[0]
        c = ProblemConfig(anchor="per-plane" if per_plane else "shared", sigma_L_mm=r.sigma_L_mm,
                          sigma_D_mm=r.sigma_D_mm, auto_weights=False)
        q = r.plan_poses(40, np.random.default_rng(100 + seed))[0]
        for m in ("lm", "ampc"):
            key = f"sim160-{seed}-{'pp' if per_plane else 'sh'}/{m}"
            out[key] = _run(r, d, c, m, q, repeat)
            print(key, out[key], flush=True)
        if seed == 3:
            for kw in ({"sweep": "gauss-seidel", "max_iter": 20}, {"adapt": False}, {"rho": 10.0}):
                key = f"sim160-3-sh/ampc-{'-'.join(f'{k}={v}' for k, v in kw.items())}"
                out[key] = _run(r, d, c, "ampc", q, 1, **kw)
                print(key, out[key], flush=True)
    if hsrp and (REPO.parent / "shared" / "data" / "HSR-P.xlsx").exists():
        from robocal.io import load_dataset

        ds = load_dataset(REPO.parent / "shared" / "data" / "HSR-P.xlsx", exclude_outliers=True)
        train, test = split_indices(ds, 0.2, 0, per_plane=200)
        for m in ("lm", "ampc"):
            t0 = time.perf_counter()
            f = fit(ds.subset(train), PRESETS["HSR-JR680"], ProblemConfig(), "identifiable", m, loss="soft_l1",
                    solver_options={"loss": "soft_l1"})
            out[f"hsrp0-soft_l1/{m}"] = {"cost": f.result.cost, "nit": f.result.nit, "nfev": f.result.nfev,
                                         "status": f.result.status,
                                         "test_rms_mm": _rms(f.problem.predict(f.result.x, ds.subset(test))[0]),
                                         "time_s": time.perf_counter() - t0}
            print(f"hsrp0-soft_l1/{m}", out[f"hsrp0-soft_l1/{m}"], flush=True)
    return out


def compare(before: dict[str, Any], after: dict[str, Any]) -> None:
    print(f"{'case':44s} {'cost before':>14s} {'after':>14s} {'rel':>9s} {'err b':>8s} {'err a':>8s} "
          f"{'nit':>7s} {'t b':>7s} {'t a':>7s}")
    for k in sorted(set(before) | set(after)):
        b, a = before.get(k), after.get(k)
        if b is None or a is None:
            print(f"{k:44s} only {'after' if b is None else 'before'}")
            continue
        err = "tcp_err_mm" if "tcp_err_mm" in b else "test_rms_mm"
        rel = (a["cost"] - b["cost"]) / max(abs(b["cost"]), 1e-300)
        print(f"{k:44s} {b['cost']:14.6g} {a['cost']:14.6g} {rel:9.1e} {b[err]:8.4f} {a[err]:8.4f} "
              f"{b['nit']:>3d}/{a['nit']:<3d} {b['time_s']:7.3f} {a['time_s']:7.3f}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--compare")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-hsrp", action="store_true")
    a = ap.parse_args()
    snap = snapshot(a.repeat, not a.no_hsrp)
    Path(a.out).write_text(json.dumps(snap, indent=1))
    if a.compare:
        compare(json.loads(Path(a.compare).read_text()), snap)
    return 0


if __name__ == "__main__":
    sys.exit(main())
