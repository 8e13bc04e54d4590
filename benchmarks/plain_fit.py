"""The plain fit a user would write with SciPy: the reference of benchmarks/bench_accuracy.py, and its process.

``scipy.optimize.least_squares`` over all 24 DH parameters, the anchor, the cable offset and the planes (unit
normal + offset), unit weights, default options (``tilt=True``: plus the one Hayati tilt parameter per nominally
parallel joint pair, the plain fit a user who knows the tilt would write). Run as a script it is what a user's fitting script does, and
bench_accuracy times it as a process next to ``robocal calibrate`` (start-up, imports of numpy, SciPy and the
kinematics, the CSV read with the csv module, the fit, the DH table written):

    .venv/bin/python benchmarks/plain_fit.py DATA.csv [--robot HSR-JR680] [--out DH.json]
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy, as robocal calibrate does (an explicit setting in the environment wins)

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from robocal.data import Dataset  # noqa: E402
from robocal.kinematics import N_DH, RobotModel, fk, get_robot  # noqa: E402


def plain_least_squares(ds: Dataset, robot: RobotModel, tilt: bool = False) -> tuple[RobotModel, float]:
    """All 24 DH + anchor + cable offset + planes (normal, offset), unit weights, scipy defaults; ``tilt``: plus the
    Hayati tilt β of each nominally parallel joint pair (the one parameter a tilted rig needs)."""
    planes = list(ds.planes)
    j = np.array([planes.index(p) for p in ds.plane])
    T0 = fk(robot, ds.q_deg)
    p0, z0 = T0[:, :3, 3], T0[:, :3, 2]
    links = list(robot.parallel_links()) if tilt else []
    nk = N_DH + len(links)
    # start: anchor and offset from a linear fit of the nominal TCPs, planes through the contact points
    A = np.column_stack([2 * p0, 2 * ds.L_mm, np.ones(len(ds))])
    sol = np.linalg.lstsq(A, np.sum(p0**2, axis=1) - ds.L_mm**2, rcond=None)[0]
    x0 = [*robot.params, *([0.0] * len(links)), *sol[:3], sol[3]]
    for k in range(len(planes)):
        c = p0[j == k] - ds.D_mm[j == k, None] * z0[j == k]
        n = np.linalg.svd(c - c.mean(axis=0))[2][-1]
        x0 += [*n, float(n @ c.mean(axis=0))]

    def model(x: np.ndarray) -> RobotModel:
        kin = np.r_[x[:N_DH], robot.beta_deg]
        kin[[N_DH + i for i in links]] = x[N_DH:nk]
        return robot.with_params(kin)

    def residual(x: np.ndarray) -> np.ndarray:
        T = fk(model(x), ds.q_deg)
        p, z = T[:, :3, 3], T[:, :3, 2]
        r_cable = np.linalg.norm(p - x[nk:nk + 3], axis=1) - x[nk + 3] - ds.L_mm
        pl = x[nk + 4:].reshape(-1, 4)
        n = pl[j, :3] / np.linalg.norm(pl[j, :3], axis=1, keepdims=True)
        r_plane = np.einsum("ij,ij->i", n, p - ds.D_mm[:, None] * z) - pl[j, 3]
        return np.concatenate([r_cable, r_plane])

    t = time.perf_counter()
    res = least_squares(residual, np.asarray(x0, dtype=float))
    return model(res.x), time.perf_counter() - t


def read_csv(path: str) -> Dataset:
    """q1..q6, L, D, plane (and seq) of a well-formed CSV, as a user's script reads it."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    num = np.array([[float(r[k]) for k in ("q1", "q2", "q3", "q4", "q5", "q6", "L", "D")] for r in rows])
    order = np.array([float(r["seq"]) for r in rows]) if rows and "seq" in rows[0] else None
    return Dataset.from_arrays(num[:, :6], num[:, 6], num[:, 7], np.array([r["plane"] for r in rows]), order=order)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--robot", default="HSR-JR680")
    ap.add_argument("--out")
    args = ap.parse_args()
    model, t_fit = plain_least_squares(read_csv(args.data), get_robot(args.robot))
    text = json.dumps({**model.to_dict(), "fit_s": t_fit}, indent=1)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
    else:
        sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
