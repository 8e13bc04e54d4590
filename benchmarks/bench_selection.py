"""Benchmark of measurement configuration selection (robocal.selection): exchange vs differential evolution.

Choose k = 100 of N = 160 candidate configurations (r = 2 rows each: cable length and plane constraint) for
p ≈ 30 parameters, on two stand-in problems:

* ``synthetic``: smooth functions of a random 6-D pose with column scales over two decades (p = 30);
* ``kinematic``: HSR-JR680 DH position Jacobians at random poses around the HSR-P working zone, rows
  u·∂p/∂χ (cable, plus anchor and cable-offset columns) and n·∂p/∂χ (plane at 0°/45°/90°, plus one offset
  column per plane); 31 columns, column-scaled, then reduced to an orthonormal basis of their identifiable
  subspace (singular values are unchanged by that basis change).

Targets: exchange ≤ 0.1 s, DE ≤ 2 s, exchange O6 ≥ DE O6. Writes a markdown section to
docs/benchmarks-selection.md (``--out`` to change) and prints it.

Run: ``.venv/bin/python benchmarks/bench_selection.py``
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy

from robocal import selection as sel
from robocal.kinematics import N_DH, PRESETS, fk_jacobian
from robocal.observability import scale_columns

REPO = Path(__file__).resolve().parents[1]
N, R, K = 160, 2, 100


def synthetic_problem(seed: int = 0, n: int = N, p: int = 30) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pose = rng.uniform(-1, 1, (n, 6))
    freq = rng.normal(0, 1.5, (p, 6))
    phase = rng.uniform(0, 2 * np.pi, (R, p))
    J = np.logspace(0, -2, p) * np.sin(np.einsum("nk,pk->np", pose, freq)[:, None, :] + phase)
    J = J * rng.uniform(0.2, 1.0, (n, 1, 1))
    return scale_columns(J)[0]


def kinematic_problem(seed: int = 0, n: int = N) -> tuple[np.ndarray, np.ndarray]:
    """(J (n, 2, p_identifiable), plane label (n,)) for the cable + plane rig stand-in."""
    rng = np.random.default_rng(seed)
    model = PRESETS["HSR-JR680"]
    q = np.array([1.0, -50.0, 177.0, 0.0, 52.0, 20.0]) + rng.uniform(-25.0, 25.0, (n, 6))
    plane = rng.integers(0, 3, n)
    tilt = np.deg2rad(np.array([0.0, 45.0, 90.0]))[plane]
    normal = np.stack([-np.sin(tilt), np.zeros(n), np.cos(tilt)], axis=1)
    anchor = np.array([1500.0, -400.0, 300.0])
    pos, _, Jp, _ = fk_jacobian(model, q)
    u = (pos - anchor) / np.linalg.norm(pos - anchor, axis=1, keepdims=True)
    n_cols = N_DH + 4 + 3  # DH, anchor, cable offset, three plane offsets
    J = np.zeros((n, 2, n_cols))
    J[:, 0, :N_DH] = np.einsum("nk,nkj->nj", u, Jp[:, :, :N_DH])
    J[:, 0, N_DH:N_DH + 3] = -u  # anchor position
    J[:, 0, N_DH + 3] = -1.0  # cable offset
    J[:, 1, :N_DH] = np.einsum("nk,nkj->nj", normal, Jp[:, :, :N_DH])
    J[np.arange(n), 1, N_DH + 4 + plane] = -1.0  # plane offsets
    Js, _ = scale_columns(J)
    _, s, vt = np.linalg.svd(Js.reshape(-1, n_cols), full_matrices=False)
    rank = int(np.sum(s > 1e-8 * s[0]))
    return np.asarray(Js @ vt[:rank].T), plane


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def timed(fn: Callable[[], sel.SelectionResult], repeat: int) -> tuple[sel.SelectionResult, float, float, float]:
    """Result of the last run; median and min wall time, median CPU time (incl. worker processes) over
    ``repeat`` runs after one warm-up."""
    fn()
    walls, cpus = [], []
    res = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), _cpu()
        res = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(_cpu() - c0)
    assert res is not None
    return res, statistics.median(walls), min(walls), statistics.median(cpus)


def random_baseline(J: np.ndarray, k: int, draws: int = 200) -> float:
    rng = np.random.default_rng(0)
    return float(np.mean([sel.subset_index(J, rng.choice(J.shape[0], k, replace=False)) for _ in range(draws)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks-selection.md")
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    args = ap.parse_args()
    rep_ex, rep_de = (3, 1) if args.quick else (7, 3)

    load0 = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    problems: dict[str, tuple[np.ndarray, np.ndarray | None]] = {
        "synthetic": (synthetic_problem(0), None),
        "kinematic": kinematic_problem(0),
    }
    lines = [
        "## Measurement configuration selection (`robocal.selection`)",
        "",
        f"Measured {_dt.date.today().isoformat()} with `benchmarks/bench_selection.py` on {os.cpu_count()} cores "
        f"({platform.processor() or platform.machine()}), Python {platform.python_version()}, "
        f"NumPy {np.__version__}, SciPy {scipy.__version__}, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}. "
        f"Task: choose k = {K} of N = {N} configurations (r = {R} rows each) maximising O6 (V = 2). "
        f"Load average at start {load0}. "
        "Times are wall-clock medians (fastest run in brackets) after a warm-up run; CPU = median process + worker "
        "CPU time (closer to the intrinsic cost when the machine is shared); DE uses its defaults "
        "(random-key encoding, population = N, 150 generations, seed 0). Targets: exchange ≤ 0.1 s, DE ≤ 2 s, "
        "O6(exchange) ≥ O6(DE).",
        "",
        "| problem | p | method | wall s (min) | CPU s | O6 | O6 / O6(all N) | iterations | subsets/swaps scored |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    extra: list[str] = []
    checks: list[str] = []
    for name, (J, groups) in problems.items():
        p = J.shape[2]
        full = sel.subset_index(J, np.arange(N))
        rnd = random_baseline(J, K)
        ex, t_ex, t_ex_min, c_ex = timed(lambda J=J: sel.select_exchange(J, K), rep_ex)
        de, t_de, t_de_min, c_de = timed(lambda J=J: sel.select_de(J, K, seed=0), rep_de)
        de2, t_de2, t_de2_min, c_de2 = timed(lambda J=J: sel.select_de(J, K, seed=0, workers=2), 1)
        rows = [
            ("exchange", ex, t_ex, t_ex_min, c_ex, len(ex.history) - 1),
            ("DE, workers=1", de, t_de, t_de_min, c_de, len(de.history)),
            ("DE, workers=2", de2, t_de2, t_de2_min, c_de2, len(de2.history)),
        ]
        for label, res, t, tmin, c, it in rows:
            lines.append(
                f"| {name} | {p} | {label} | {t:.3f} ({tmin:.3f}) | {c:.3f} | {res.value:.5f} | "
                f"{res.value / full:.4f} | {it} | {res.n_evaluations} |"
            )
        lines.append(f"| {name} | {p} | random subset (mean of 200) | – | – | {rnd:.5f} | {rnd / full:.4f} | – | – |")
        checks.append(
            f"{name}: exchange {t_ex_min:.3f} s ({'ok' if t_ex_min <= 0.1 else 'MISSED'} ≤ 0.1 s), "
            f"DE {t_de_min:.3f} s ({'ok' if t_de_min <= 2.0 else 'MISSED'} ≤ 2 s), "
            f"O6 exchange − DE = {ex.value - de.value:+.2e} ({'ok' if ex.value >= de.value - 1e-12 else 'MISSED'})"
        )
        # other criteria and per-plane selection, exchange only
        o1, t_o1, _, _ = timed(lambda J=J: sel.select_exchange(J, K, "O1"), rep_ex)
        o3, t_o3, _, _ = timed(lambda J=J: sel.select_exchange(J, K, "O3"), 1)
        extra.append(f"| {name} | O1 (exact D-optimal exchange) | {t_o1:.3f} | {o1.value:.5g} |")
        extra.append(f"| {name} | O3 (A-optimal surrogate + exact swaps) | {t_o3:.3f} | {o3.value:.5g} |")
        if groups is not None:
            pg, t_pg, _, _ = timed(lambda J=J, g=groups: sel.select_exchange(J, K, groups=g), rep_ex)
            counts = np.bincount(groups[pg.indices], minlength=3).tolist()
            extra.append(f"| {name} | O6 per plane (even split {counts}, pooled) | {t_pg:.3f} | {pg.value:.5g} |")

    load1 = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    lines += [
        "",
        "Checks (fastest wall-clock run, as timeit does on a shared machine): "
        + "; ".join(checks)
        + f". Load average at end {load1}.",
        "",
    ]
    lines += ["| problem | selection | time s | value |", "|---|---|---:|---:|", *extra, ""]

    # index curve (paper Fig. 2a): O6 of the best k-subset vs k, against random subsets
    J = problems["kinematic"][0]
    ks = [20, 40, 60, 80, 100, 120, 140, 160]
    t0 = time.perf_counter()
    _, v_ex = sel.index_curve(J, ks)
    t_curve = time.perf_counter() - t0
    v_rnd = [random_baseline(J, k, 50) for k in ks]
    lines += [
        f"O6 vs number of configurations k (kinematic problem, exchange; whole curve {t_curve:.2f} s):",
        "",
        "| k | " + " | ".join(str(k) for k in ks) + " |",
        "|---|" + "---:|" * len(ks),
        "| exchange | " + " | ".join(f"{v:.4f}" for v in v_ex) + " |",
        "| random (mean of 50) | " + " | ".join(f"{v:.4f}" for v in v_rnd) + " |",
        "",
        "Note: on this 2-core VM OpenBLAS's multithreaded gemm makes mid-size products 10–100× slower than "
        "single-threaded ones when the other core is busy (e.g. (200×26)·(26×120): 2–10 ms vs 0.1 ms), so "
        "`robocal.selection` splits its products into blocks below OpenBLAS's threading threshold "
        "(m·n·k ≤ 262144). Other numerical code in robocal may want the same, or OPENBLAS_NUM_THREADS=1.",
        "",
    ]
    text = "\n".join(lines)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
