"""Paper reproduction benchmark (Section IV): methods M1–M9 on H1–H3 with repeated random splits.

Protocol (Section IV.A, our reading):

* D'_j: ``per_plane`` (200) random samples of plane j, drawn per repeat; H1 = D'1, H2 = D'1–2, H3 = D'1–3
  (H_k = the first k planes of the file, in file order). The draw and the split are
  :func:`robocal.calibrate.split_indices` with ``seed = repeat``, so D'1 is the same sample set in H1, H2 and
  H3 of one repeat.
* Train/test split per plane: ``train_fraction`` (0.8) for training. The paper writes "2:8"; training on 20 %
  and testing on 80 % contradicts M9 selecting 100 configurations per plane of the training set, so we read it
  as 8:2 (train:test).
* One model choice (:func:`robocal.calibrate.choose_model` on the training split: anchor grouping, drift,
  kinematic subset) per (dataset, repeat), shared by every method, so the methods differ only in the solver.
* M9 = MCS (``select_k`` configurations per plane of the training set) + AMPC.
* 'Before' = nominal kinematics with the sensor set-up fitted on the same training split; test-set figures.

All fits run in worker processes (``jobs``; spawn context with one BLAS/OpenMP thread each — the problems are
small, and threaded BLAS on a 2-core machine is many times slower). Each worker loads the data once.
Outputs (:func:`write_outputs`): results.json, meta.json, table3.md, table4.md, table5.md, fig2–fig5 as PNG
(matplotlib) and self-contained HTML (plotly, JavaScript inline).
"""

from __future__ import annotations

import inspect
import json
import math
import multiprocessing
import os
import platform
import sys
import time
import traceback
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from robocal.jsonutil import json_default as _json_default
from robocal.threads import forced_blas_threads

PAPER_METHODS: tuple[str, ...] = ("M1", "M2", "M3", "M4", "M5", "M6", "M7", "M8", "M9")
PAPER_DATASETS: tuple[str, ...] = ("H1", "H2", "H3")
METRICS: tuple[str, ...] = ("rmse_mm", "mean_mm", "max_mm")

# Table III of the paper: (RMSE, 'STD' = mean absolute error, MAX) in mm, means over 10 repeats.
PAPER_TABLE3: dict[str, dict[str, tuple[float, float, float]]] = {
    "Before": {"H1": (2.56, 2.45, 4.51), "H2": (2.56, 2.45, 4.51), "H3": (2.56, 2.45, 4.51)},
    "M1": {"H1": (0.982, 0.876, 1.756), "H2": (0.931, 0.822, 1.702), "H3": (0.922, 0.803, 1.686)},
    "M2": {"H1": (1.253, 1.165, 2.426), "H2": (1.196, 1.107, 2.375), "H3": (1.183, 1.066, 2.293)},
    "M3": {"H1": (0.655, 0.575, 1.126), "H2": (0.602, 0.520, 1.940), "H3": (0.589, 0.506, 1.037)},
    "M4": {"H1": (0.815, 0.723, 1.751), "H2": (0.753, 0.683, 1.700), "H3": (0.735, 0.662, 1.686)},
    "M5": {"H1": (1.080, 0.876, 1.860), "H2": (1.032, 0.820, 1.811), "H3": (1.025, 0.812, 1.796)},
    "M6": {"H1": (0.699, 0.598, 1.322), "H2": (0.645, 0.543, 1.279), "H3": (0.630, 0.526, 1.256)},
    "M7": {"H1": (1.112, 1.016, 2.102), "H2": (1.062, 0.966, 2.054), "H3": (1.053, 0.951, 2.033)},
    "M8": {"H1": (0.597, 0.492, 0.967), "H2": (0.568, 0.469, 0.913), "H3": (0.552, 0.452, 0.891)},
    "M9": {"H1": (0.550, 0.452, 0.886), "H2": (0.529, 0.425, 0.832), "H3": (0.503, 0.412, 0.816)},
}

# Table IV of the paper: (iterations, time per fit in s), means over 10 repeats.
PAPER_TABLE4: dict[str, dict[str, tuple[float, float]]] = {
    "H1": {"M1": (26.2, 75.8), "M2": (12.5, 22.3), "M3": (50.0, 108.5), "M4": (77.3, 125.9), "M5": (16.1, 30.2),
           "M6": (65.0, 122.9), "M7": (13.0, 19.6), "M8": (11.78, 22.75), "M9": (2.0, 43.62)},
    "H2": {"M1": (25.3, 130.39), "M2": (12.5, 42.25), "M3": (49.6, 195.81), "M4": (75.9, 220.76),
           "M5": (15.7, 59.65), "M6": (65.0, 230.56), "M7": (12.6, 39.05), "M8": (11.9, 42.65), "M9": (2.0, 54.69)},
    "H3": {"M1": (23.1, 202.3), "M2": (12.2, 65.4), "M3": (49.3, 289.5), "M4": (75.0, 331.6), "M5": (15.2, 82.77),
           "M6": (64.0, 330.65), "M7": (11.8, 63.9), "M8": (10.2, 65.5), "M9": (2.0, 63.3)},
}

# Table V of the paper: calibrated DH after M9 (alpha deg, a mm, d mm, theta deg) per joint.
PAPER_TABLE5: tuple[tuple[float, float, float, float], ...] = (
    (-90.1833, 249.2389, 653.8279, 0.6879),
    (-0.5866, 897.8359, -0.4901, -90.9871),
    (90.7071, -205.1962, -0.1805, 180.0269),
    (-90.0511, 0.2569, 1032.0231, 0.3768),
    (90.1526, -0.1388, 0.5856, 90.2798),
    (0.1601, -0.5536, 199.9666, 0.9611),
)

FIGURES: tuple[str, ...] = ("fig2", "fig3", "fig4", "fig5")


# --------------------------------------------------------------------------------------------- options


@dataclass(frozen=True)
class MethodSpec:
    """One benchmarked method: ``id`` as reported (M1..M9 or a registry name), the registry ``solver`` name,
    and ``select_k`` (MCS configurations per plane, only for M9)."""

    id: str
    solver: str
    select_k: int | None = None


@dataclass(frozen=True)
class BenchmarkOptions:
    """Everything that decides a benchmark run (``robocal benchmark`` flags map onto these)."""

    data: str
    out: str = "benchmark-out"
    datasets: tuple[str, ...] = PAPER_DATASETS
    methods: tuple[str, ...] = PAPER_METHODS
    repeats: int = 10
    train_fraction: float = 0.8
    per_plane: int = 200
    select_k: int = 100
    jobs: int = 2
    drift: str = "auto"
    kinematics: str = "auto"
    anchor: str = "auto"
    robot: str = "HSR-JR680"
    exclude_outliers: bool = True
    figures: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if not (0.0 < self.train_fraction < 1.0):
            raise ValueError(f"--train-fraction must be between 0 and 1 (exclusive), got {self.train_fraction}")
        if self.repeats < 1:
            raise ValueError(f"--repeats must be at least 1, got {self.repeats}")
        if self.jobs < 1:
            raise ValueError(f"--jobs must be at least 1, got {self.jobs}")
        if self.per_plane < 10:
            raise ValueError(f"--per-plane must be at least 10, got {self.per_plane}")
        if self.select_k < 1:
            raise ValueError(f"--select-k must be at least 1, got {self.select_k}")
        if not self.datasets:
            raise ValueError("--datasets: give at least one of H1, H2, H3")
        for name in self.datasets:
            if _dataset_planes(name) is None:
                raise ValueError(f"--datasets: {name!r} is not a dataset name; use H1, H2, H3 (H<k> = first k planes)")
        if len(set(self.datasets)) != len(self.datasets):
            raise ValueError(f"--datasets: duplicate names in {','.join(self.datasets)}")
        if not self.methods:
            raise ValueError("--methods: give at least one method")
        # the calibration options validate drift / kinematics / anchor
        self.calibration_options(MethodSpec("M3", "lm"), 0)

    def calibration_options(self, spec: MethodSpec, repeat: int) -> Any:
        """The :class:`robocal.calibrate.CalibrationOptions` of one fit."""
        from robocal.calibrate import CalibrationOptions

        return CalibrationOptions(method=spec.solver, anchor=self.anchor, drift=self.drift, kinematics=self.kinematics,
                                  test_fraction=1.0 - self.train_fraction, seed=repeat, per_plane=self.per_plane,
                                  select_k=spec.select_k, solver_options=_solver_seed(spec.solver, repeat))


def _dataset_planes(name: str) -> int | None:
    """'H3' → 3 (first three planes); None if not of the form H<k>, k ≥ 1."""
    if len(name) >= 2 and name[0] in "Hh" and name[1:].isdigit() and int(name[1:]) >= 1:
        return int(name[1:])
    return None


def _solver_seed(solver: str, repeat: int) -> dict[str, Any]:
    """``{"seed": repeat}`` for solvers that take a seed (stochastic ones), else {}."""
    from robocal.solvers import get_solver

    try:
        params = inspect.signature(get_solver(solver)).parameters
    except (TypeError, ValueError):
        return {}
    return {"seed": repeat} if "seed" in params else {}


def resolve_methods(names: Sequence[str], select_k: int = 100) -> tuple[list[MethodSpec], list[str]]:
    """Method specs for ``names`` (M1..M9 or registry names) and notes on those skipped.

    A paper id whose solver is not registered (yet) is skipped with a note; a name that is neither a paper id nor
    a registered solver raises ValueError. M9 also needs :mod:`robocal.mcs`.
    """
    import importlib.util

    from robocal.solvers import PAPER_IDS, available

    reg = set(available())
    reverse = {v: k for k, v in PAPER_IDS.items()}
    specs: list[MethodSpec] = []
    skipped: list[str] = []
    seen: set[str] = set()
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        up = name.upper()
        if up in PAPER_IDS:
            mid, solver = up, PAPER_IDS[up]
        elif name.lower() in reverse:
            mid, solver = reverse[name.lower()], name.lower()
        elif name.lower() in reg:
            mid, solver = name.lower(), name.lower()
        else:
            raise ValueError(f"--methods: unknown method {name!r}; use M1..M9 or one of {', '.join(sorted(reg))}")
        if mid in seen:
            continue
        seen.add(mid)
        if mid == "M9":
            if "ampc" not in reg:
                skipped.append("M9 (mcs-ampc): solver 'ampc' is not registered; skipped")
                continue
            if importlib.util.find_spec("robocal.mcs") is None:
                skipped.append("M9 (mcs-ampc): robocal.mcs is missing; skipped")
                continue
            specs.append(MethodSpec("M9", "ampc", select_k))
            continue
        if solver not in reg:
            skipped.append(f"{mid} ({solver}): solver not registered; skipped")
            continue
        specs.append(MethodSpec(mid, solver))
    return specs, skipped


# --------------------------------------------------------------------------------------------- workers

_STATE: dict[str, Any] = {}


def _init_worker(data: str, exclude_outliers: bool, robot: str) -> None:
    """Worker initialiser: load the data set and robot once."""
    from robocal.io import load_dataset
    from robocal.kinematics import get_robot

    _STATE["full"] = load_dataset(data, exclude_outliers=exclude_outliers)
    _STATE["robot"] = get_robot(robot)
    _STATE["sets"] = {}


def _dataset(name: str) -> Any:
    sets: dict[str, Any] = _STATE["sets"]
    if name not in sets:
        full = _STATE["full"]
        k = _dataset_planes(name)
        assert k is not None
        sets[name] = full.plane_subset(full.planes[:k])
    return sets[name]


def _metrics_record(dataset: str, method: str, solver: str, repeat: int, res: dict[str, Any], key: str,
                    wall_s: float, cpu_s: float) -> dict[str, Any]:
    m = res["metrics"][key]
    return {
        "dataset": dataset, "method": method, "repeat": repeat,
        "rmse_mm": m["rmse_mm"], "mean_mm": m["mean_mm"], "max_mm": m["max_mm"],
        "iterations": int(res["iterations"]), "time_s": float(wall_s), "cpu_s": float(cpu_s),
        "solver": solver, "solve_time_s": float(res["solve_time_s"]),
        "train_rmse_mm": float(res["metrics"]["train"]["rmse_mm"]),
        "n_train": int(res["n_train"]), "n_test": int(res["n_test"]),
        "status": int(res["status"]),
        "anchor": res["model_selection"]["anchor"], "kinematics": res["model_selection"]["kinematics"],
        "drift_order": int(res["model_selection"]["drift_order"]),
    }


def _guard(fn: Any, *args: Any) -> dict[str, Any]:
    """Run a task; an exception becomes an ``error`` entry instead of killing the benchmark."""
    try:
        out: dict[str, Any] = fn(*args)
        return out
    except Exception as exc:  # noqa: BLE001 - reported per task in meta.json
        return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=6)}


def _task_choice(dataset: str, repeat: int, opts: BenchmarkOptions, detail: bool) -> dict[str, Any]:
    return _guard(_choice, dataset, repeat, opts, detail)


def _choice(dataset: str, repeat: int, opts: BenchmarkOptions, detail: bool) -> dict[str, Any]:
    """Model choice on the training split, and the 'Before' row (nominal kinematics, set-up fitted)."""
    from robocal.calibrate import calibrate, choose_model, split_indices

    ds, robot = _dataset(dataset), _STATE["robot"]
    co = opts.calibration_options(MethodSpec("M3", "lm"), repeat)
    t0, c0 = time.perf_counter(), time.process_time()
    train_idx, _ = split_indices(ds, co.test_fraction, co.seed, co.per_plane)
    choice = choose_model(ds.subset(train_idx), robot, co)
    t_choice, c_choice = time.perf_counter() - t0, time.process_time() - c0
    t1, c1 = time.perf_counter(), time.process_time()
    res = calibrate(ds, robot, co, choice=replace(choice, kinematics="nominal"))
    rec = _metrics_record(dataset, "Before", "nominal", repeat, res, "test", time.perf_counter() - t1,
                          time.process_time() - c1)
    out: dict[str, Any] = {"choice": choice, "choice_time_s": t_choice, "choice_cpu_s": c_choice, "record": rec}
    if detail:
        out["residuals_before_mm"] = res["residuals"]["before_mm"]
        out["test_planes"] = [str(p) for p in ds.subset(split_indices(ds, co.test_fraction, co.seed,
                                                                       co.per_plane)[1]).plane]
    return out


def _task_fit(dataset: str, repeat: int, spec: MethodSpec, choice: Any, opts: BenchmarkOptions,
              detail: bool) -> dict[str, Any]:
    return _guard(_fit, dataset, repeat, spec, choice, opts, detail)


def _fit(dataset: str, repeat: int, spec: MethodSpec, choice: Any, opts: BenchmarkOptions,
         detail: bool) -> dict[str, Any]:
    from robocal.calibrate import calibrate

    ds, robot = _dataset(dataset), _STATE["robot"]
    co = opts.calibration_options(spec, repeat)
    t0, c0 = time.perf_counter(), time.process_time()
    res = calibrate(ds, robot, co, choice=choice)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out: dict[str, Any] = {"record": _metrics_record(dataset, spec.id, spec.solver, repeat, res, "test", wall, cpu)}
    if detail:
        out["history"] = [{"nit": h["nit"], "cost": h["cost"], "cable_rms_mm": h["block_rms"].get("cable"),
                           "time_s": h["time_s"]} for h in res["history"]]
        out["residuals_after_mm"] = res["residuals"]["after_mm"]
        out["dh_table"] = res["dh_table"]
        if "observability" in res:
            out["observability"] = res["observability"]
    return out


def _task_fig2(plane: str, opts: BenchmarkOptions, ks: tuple[int, ...], de_maxiter: int) -> dict[str, Any]:
    return _guard(_fig2_plane, plane, opts, ks, de_maxiter)


def _fig2_plane(plane: str, opts: BenchmarkOptions, ks: tuple[int, ...], de_maxiter: int) -> dict[str, Any]:
    """O6 vs number of configurations, and the DE convergence, on D'_j's training configurations (repeat 0).

    The Jacobian is :func:`robocal.mcs.configuration_jacobian` of the single-plane problem at its
    set-up-only solution (nominal kinematics) for the identifiable parameters (DH and set-up), rows cable and
    plane, columns scaled to unit norm over the candidates.
    """
    from robocal.calibrate import fit, split_indices
    from robocal.mcs import configuration_jacobian
    from robocal.observability import scale_columns
    from robocal.problem import ProblemConfig
    from robocal.selection import index_curve, select_de, select_exchange

    full, robot = _STATE["full"], _STATE["robot"]
    ds = full.plane_subset([plane])
    train_idx, _ = split_indices(ds, 1.0 - opts.train_fraction, 0, opts.per_plane)
    train = ds.subset(train_idx)
    cfg = ProblemConfig(anchor="shared")
    f = fit(train, robot, cfg, "nominal")
    # the set-up fit's weights (σ_L, σ_D after variance components), all DH parameters candidates again
    J, _ = configuration_jacobian(train, robot, replace(f.setup_problem.config, dh_free=None), "identifiable",
                                  f.setup_result.x)
    Js, _ = scale_columns(J)
    n, r, p = Js.shape
    k_min = -(-p // r)
    ks_ok = tuple(k for k in ks if k_min <= k <= n)
    t0 = time.perf_counter()
    kk, values = index_curve(Js, ks_ok, "O6", "exchange")
    k_sel = min(opts.select_k, n)
    de = select_de(Js, k_sel, "O6", seed=0, maxiter=de_maxiter)
    ex = select_exchange(Js, k_sel, "O6")
    return {"plane": plane, "n_candidates": int(n), "n_params": int(p), "ks": [int(k) for k in kk],
            "o6": [float(v) for v in values], "k": int(k_sel), "de_history": [float(v) for v in de.history],
            "de_value": float(de.value), "exchange_value": float(ex.value), "time_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------------------------- driver


@dataclass
class BenchmarkRun:
    """What a run produced: records (results.json), meta (meta.json) and the figure details."""

    records: list[dict[str, Any]]
    meta: dict[str, Any]
    details: dict[str, Any] = field(default_factory=dict)


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="robocal benchmark", unit="task", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, leave=True)


def run_benchmark(opts: BenchmarkOptions, *, fig2_ks: Sequence[int] | None = None,
                  de_maxiter: int = 150) -> BenchmarkRun:
    """Run the benchmark (no files written; see :func:`write_outputs`). Raises ValueError on bad input."""
    from robocal.io import load_dataset
    from robocal.kinematics import get_robot

    t_start = time.perf_counter()
    specs, skipped = resolve_methods(opts.methods, opts.select_k)
    if not specs:
        raise ValueError("--methods: none of the requested methods is available (" + "; ".join(skipped) + ")")
    if not Path(opts.data).exists():
        raise ValueError(f"{opts.data}: file not found")
    get_robot(opts.robot)
    full = load_dataset(opts.data, exclude_outliers=opts.exclude_outliers)
    planes = full.planes
    for name in opts.datasets:
        k = _dataset_planes(name)
        assert k is not None
        if k > len(planes):
            raise ValueError(f"--datasets: {name} needs {k} planes, {opts.data} has {len(planes)} "
                             f"({', '.join(planes)})")
    for pl in planes[: max(_dataset_planes(n) or 0 for n in opts.datasets)]:
        n_pl = int(np.sum(full.plane == pl))
        if n_pl < opts.per_plane:
            raise ValueError(f"plane {pl}: {opts.per_plane} samples per plane requested (--per-plane), "
                             f"only {n_pl} valid")
    for note in skipped:
        print(f"robocal benchmark: {note}", file=sys.stderr)
    datasets = sorted(opts.datasets, key=lambda n: (_dataset_planes(n) or 0, n))
    fig_dataset = datasets[-1]
    fig_repeat = 0
    want_fig2 = opts.figures
    ks = tuple(fig2_ks) if fig2_ks is not None else tuple(sorted({*range(20, opts.per_plane + 1, 10), opts.select_k}))
    n_fig2_planes = _dataset_planes(fig_dataset) or 0
    n_units = len(datasets) * opts.repeats
    total = n_units * (1 + len(specs)) + (n_fig2_planes if want_fig2 else 0)

    records: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    choices: dict[str, Any] = {}
    details: dict[str, Any] = {"dataset": fig_dataset, "repeat": fig_repeat, "fits": {}, "fig2": []}
    cpu0, load0 = os.times(), os.getloadavg()
    ctx = multiprocessing.get_context("spawn")
    with forced_blas_threads(1), ProcessPoolExecutor(max_workers=opts.jobs, mp_context=ctx, initializer=_init_worker,
                                                   initargs=(opts.data, opts.exclude_outliers, opts.robot)) as ex, \
            _progress(total, opts.progress) as bar:
        pending: dict[Future[dict[str, Any]], tuple[Any, ...]] = {}
        # longest first: the largest data set's model choices, the Fig. 2 selections, then the rest
        for name in reversed(datasets):
            for r in range(opts.repeats):
                detail = name == fig_dataset and r == fig_repeat
                pending[ex.submit(_task_choice, name, r, opts, detail)] = ("choice", name, r)
            if want_fig2 and name == fig_dataset:
                for pl in planes[:n_fig2_planes]:
                    pending[ex.submit(_task_fig2, pl, opts, ks, de_maxiter)] = ("fig2", pl)
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    key = pending.pop(fut)
                    out = fut.result()
                    bar.update(1)
                    if "error" in out:
                        errors.append({"task": list(key), "error": out["error"], "traceback": out.get("traceback", "")})
                        bar.write(f"robocal benchmark: {' '.join(map(str, key))} failed: {out['error']}")
                        if key[0] == "choice":
                            bar.update(len(specs))  # its fits will not run
                        continue
                    if key[0] == "fig2":
                        details["fig2"].append(out)
                        continue
                    if key[0] == "choice":
                        _, name, r = key
                        choice = out["choice"]
                        choices[f"{name}/{r}"] = {"anchor": choice.config.anchor, "kinematics": choice.kinematics,
                                                  "drift_order": choice.config.drift_order,
                                                  "time_s": out["choice_time_s"], "cpu_s": out["choice_cpu_s"]}
                        records.append(out["record"])
                        detail = name == fig_dataset and r == fig_repeat
                        if detail:
                            details["residuals_before_mm"] = out["residuals_before_mm"]
                            details["test_planes"] = out["test_planes"]
                        for spec in specs:
                            pending[ex.submit(_task_fit, name, r, spec, choice, opts, detail)] = ("fit", name, r, spec.id)
                        bar.set_postfix_str(f"{name} r{r} choice", refresh=False)
                        continue
                    _, name, r, mid = key
                    records.append(out["record"])
                    if "history" in out:
                        details["fits"][mid] = {k: v for k, v in out.items() if k != "record"}
                    bar.set_postfix_str(f"{name} r{r} {mid}", refresh=False)
        except BaseException:  # Ctrl-C or a broken pool: do not start the queued fits
            ex.shutdown(wait=False, cancel_futures=True)
            raise
    wall = time.perf_counter() - t_start
    cpu1 = os.times()
    order = {m: i for i, m in enumerate(["Before", *(s.id for s in specs)])}
    dorder = {d: i for i, d in enumerate(datasets)}
    records.sort(key=lambda rec: (dorder[rec["dataset"]], order[rec["method"]], rec["repeat"]))
    details["fig2"].sort(key=lambda d: planes.index(d["plane"]))
    meta = {
        "command": "robocal benchmark " + " ".join(_argv_of(opts)),
        "options": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(opts).items()},
        "protocol": {
            "per_plane": opts.per_plane, "train_fraction": opts.train_fraction, "seeds": list(range(opts.repeats)),
            "datasets": {d: list(planes[: _dataset_planes(d) or 0]) for d in datasets},
            "m9_select_k_per_plane": opts.select_k,
            "model_choice": "one robocal.calibrate.choose_model per (dataset, repeat) on its training split, "
                            "shared by all methods",
            "metrics": "cable-length residual on the test split (mm): RMSE, mean |r| (the paper's 'STD'), MAX",
            "time_s": "wall time of one robocal.calibrate.calibrate call with the shared model choice (set-up fit, "
                      "identifiability, solver, metrics; for M9 also the selection); model choice not included",
        },
        "methods": [asdict(s) for s in specs],
        "skipped": skipped,
        "errors": errors,
        "model_choices": choices,
        "wall_time_s": wall,
        "cpu_time_s": (cpu1.children_user + cpu1.children_system + cpu1.user + cpu1.system)
        - (cpu0.children_user + cpu0.children_system + cpu0.user + cpu0.system),
        "jobs": opts.jobs,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_average_start": list(load0), "load_average_end": list(os.getloadavg())},
        "n_fits": sum(1 for rec in records if rec["method"] != "Before"),
        "figure_dataset": fig_dataset, "figure_repeat": fig_repeat,
    }
    return BenchmarkRun(records, meta, details)


def _argv_of(opts: BenchmarkOptions) -> list[str]:
    d = BenchmarkOptions.__dataclass_fields__
    argv = ["--data", opts.data]
    pairs = (("datasets", "--datasets"), ("methods", "--methods"), ("repeats", "--repeats"), ("out", "--out"),
             ("train_fraction", "--train-fraction"), ("jobs", "--jobs"), ("drift", "--drift"),
             ("kinematics", "--kinematics"), ("anchor", "--anchor"), ("per_plane", "--per-plane"),
             ("select_k", "--select-k"), ("robot", "--robot"))
    for attr, flag in pairs:
        v = getattr(opts, attr)
        default = d[attr].default
        if attr in ("out", "jobs") or v != default:
            argv += [flag, ",".join(v) if isinstance(v, tuple) else str(v)]
    if not opts.exclude_outliers:
        argv.append("--keep-outliers")
    return argv


# --------------------------------------------------------------------------------------------- summaries


def summarise(records: Sequence[dict[str, Any]]) -> dict[tuple[str, str], dict[str, tuple[float, float]]]:
    """(dataset, method) → {field: (mean, std)} over repeats for the metrics, iterations and time_s.

    std is the sample standard deviation (ddof=1), 0 for a single repeat.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for rec in records:
        groups.setdefault((rec["dataset"], rec["method"]), []).append(rec)
    out: dict[tuple[str, str], dict[str, tuple[float, float]]] = {}
    for key, recs in groups.items():
        stats: dict[str, tuple[float, float]] = {}
        for f in (*METRICS, "iterations", "time_s", "cpu_s", "solve_time_s", "train_rmse_mm"):
            v = np.array([float(r[f]) for r in recs], dtype=float)
            stats[f] = (float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else 0.0)
        out[key] = stats
    return out


def _pm(mean: float, std: float, fmt: str = ".3f") -> str:
    return f"{mean:{fmt}} ± {std:{fmt}}"


def _methods_in(records: Sequence[dict[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for r in records:
        seen.setdefault(r["method"], None)
    return [m for m in seen if m != "Before"]


def _datasets_in(records: Sequence[dict[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for r in records:
        seen.setdefault(r["dataset"], None)
    return list(seen)


def table3_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Table III layout: rows Before, M1..M9; per dataset RMSE / Mean / MAX (mm) as mean ± std over repeats."""
    s = summarise(records)
    dsets = _datasets_in(records)
    head = ["Algorithm"] + [f"{d} {c}" for d in dsets for c in ("RMSE/mm", "Mean/mm", "MAX/mm")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in ["Before", *_methods_in(records)]:
        cells = [m]
        for d in dsets:
            st = s.get((d, m))
            cells += [_pm(*st[f]) if st else "–" for f in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    n_rep = max((r["repeat"] for r in records), default=0) + 1
    lines += ["", f"Test-set cable-length residual, mean ± std over {n_rep} repeats. 'Mean' is the mean absolute "
              "error (the paper's 'STD' column, by its formula). 'Before': nominal kinematics with the sensor "
              "set-up fitted on the same training split."]
    return "\n".join(lines) + "\n"


def table4_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Table IV layout: per dataset the iterations and time per fit (s) of each method, mean ± std; then our
    time per fit next to the paper's with the ratio."""
    s = summarise(records)
    dsets = _datasets_in(records)
    methods = _methods_in(records)
    head = ["Dataset", "Item", *methods]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for d in dsets:
        it = [_pm(*s[(d, m)]["iterations"], ".1f") if (d, m) in s else "–" for m in methods]
        tm = [_pm(*s[(d, m)]["time_s"], ".3g") if (d, m) in s else "–" for m in methods]
        lines.append("| " + " | ".join([d, "Iteration", *it]) + " |")
        lines.append("| " + " | ".join(["", "Time/s", *tm]) + " |")
    lines += ["", "Time/s: wall time of one calibration (set-up fit, identifiability, solver, metrics; M9 also the "
              "configuration selection) with the shared model choice, in one worker process.", "",
              "### Time per fit against the paper's Table IV", "",
              "| Dataset | Method | ours/s | paper/s | paper ÷ ours |", "|---|---|---|---|---|"]
    for d in dsets:
        for m in methods:
            if (d, m) not in s:
                continue
            ours = s[(d, m)]["time_s"][0]
            paper = PAPER_TABLE4.get(d, {}).get(m)
            ratio = f"{paper[1] / ours:.0f}×" if paper and ours > 0 else "–"
            lines.append(f"| {d} | {m} | {ours:.3g} | {paper[1] if paper else '–'} | {ratio} |")
    return "\n".join(lines) + "\n"


def table5_markdown(dh_table: Sequence[dict[str, Any]] | None, method: str, dataset: str, repeat: int) -> str:
    """Table V layout: calibrated DH per joint with deltas against nominal."""
    title = f"Calibrated DH parameters after {method} on {dataset} (repeat {repeat}), deltas against nominal."
    if not dh_table:
        return f"{title}\n\nNot available: {method} was not run or failed.\n"
    head = ["Joint", "α/°", "Δα/°", "a/mm", "Δa/mm", "d/mm", "Δd/mm", "θ offset/°", "Δθ/°"]
    lines = [title, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in dh_table:
        cells = [str(row["joint"])]
        for key, unit in (("alpha", "deg"), ("a", "mm"), ("d", "mm"), ("theta_offset", "deg")):
            cells += [f"{row[f'{key}_{unit}']:.4f}", f"{row[f'delta_{key}_{unit}']:+.4f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "θ offset: added to the joint reading (the nominal offsets are 0; Table I's θ column is the home "
              "pose). A delta of exactly 0 means the parameter was kept at nominal (not identifiable, or the model "
              "choice kept the nominal kinematics)."]
    return "\n".join(lines) + "\n"


def table3_vs_paper_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Per dataset: our test RMSE / Mean / MAX (mean ± std) next to the paper's Table III means."""
    s = summarise(records)
    lines: list[str] = []
    for d in _datasets_in(records):
        lines += [f"**{d}**", "", "| Algorithm | RMSE/mm ours | paper | Mean/mm ours | paper 'STD' | MAX/mm ours | paper |",
                  "|---|---|---|---|---|---|---|"]
        for m in ["Before", *_methods_in(records)]:
            st = s.get((d, m))
            if st is None:
                continue
            paper = PAPER_TABLE3.get(m, {}).get(d)
            cells = [m]
            for j, f in enumerate(METRICS):
                cells += [_pm(*st[f]), f"{paper[j]:.3f}" if paper else "–"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def parse_markdown_table(text: str) -> list[list[str]]:
    """The first markdown table of ``text`` as rows of cells (header first, separator dropped)."""
    rows: list[list[str]] = []
    started = False
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|") and s.endswith("|"):
            started = True
            cells = [c.strip() for c in s[1:-1].split("|")]
            if all(set(c) <= set("-: ") and c for c in cells):
                continue
            rows.append(cells)
        elif started:
            break
    return rows


def best_methods(records: Sequence[dict[str, Any]], tol_mm: float = 5e-4) -> dict[str, tuple[list[str], float, float]]:
    """dataset → (methods whose mean test RMSE is within ``tol_mm`` of the lowest, that lowest mean, its std);
    Before excluded. Several methods are listed when they tie (e.g. all of them keep the nominal kinematics)."""
    s = summarise(records)
    out: dict[str, tuple[list[str], float, float]] = {}
    for d in _datasets_in(records):
        cand = [(s[(d, m)]["rmse_mm"][0], m) for m in _methods_in(records) if (d, m) in s]
        if cand:
            v, m = min(cand)
            tied = [mm for vv, mm in cand if vv <= v + tol_mm]
            out[d] = (tied, v, s[(d, m)]["rmse_mm"][1])
    return out


# --------------------------------------------------------------------------------------------- outputs


def write_outputs(run: BenchmarkRun, out_dir: str | Path) -> dict[str, Path]:
    """Write results.json, meta.json, table3–5.md and the figures into ``out_dir``; returns name → path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    def put(name: str, text: str) -> None:
        p = out / name
        p.write_text(text, encoding="utf-8")
        paths[name] = p

    put("results.json", json.dumps(run.records, indent=1, default=_json_default, allow_nan=True) + "\n")
    t5_method = next((m for m in ("M9", "M8") if m in run.details.get("fits", {})), None)
    if t5_method is None and run.details.get("fits"):
        t5_method = next(iter(run.details["fits"]))
    fits = run.details.get("fits", {})
    put("table3.md", table3_markdown(run.records))
    put("table4.md", table4_markdown(run.records))
    put("table5.md", table5_markdown(fits.get(t5_method, {}).get("dh_table") if t5_method else None,
                                     t5_method or "M9", run.details.get("dataset", "H3"),
                                     run.details.get("repeat", 0)))
    meta = dict(run.meta)
    meta["table5_method"] = t5_method
    meta["summary"] = {f"{d}/{m}": v for (d, m), v in summarise(run.records).items()}
    meta["best"] = best_methods(run.records)
    if run.details.get("fig2"):
        meta["fig2"] = [{k: v for k, v in d.items()} for d in run.details["fig2"]]
    if run.meta.get("options", {}).get("figures", True):
        figs = make_figures(run)
        for name, (mpl_fig, plotly_fig) in figs.items():
            png, html = out / f"{name}.png", out / f"{name}.html"
            mpl_fig.savefig(png, dpi=110)
            plotly_fig.write_html(html, include_plotlyjs=True, full_html=True)
            paths[png.name], paths[html.name] = png, html
    put("meta.json", json.dumps(meta, indent=1, default=_json_default) + "\n")
    return paths


# --------------------------------------------------------------------------------------------- figures

# one colour per method (grey is reserved for 'Before')
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
            "#000000")


def _colour(i: int) -> str:
    return _COLOURS[i % len(_COLOURS)]


def make_figures(run: BenchmarkRun) -> dict[str, tuple[Any, Any]]:
    """name → (matplotlib Figure, plotly Figure) for Figs. 2–5 (Fig. 2 only if its data were computed)."""
    figs: dict[str, tuple[Any, Any]] = {}
    if run.details.get("fig2"):
        figs["fig2"] = _fig2(run.details["fig2"])
    figs["fig3"] = _fig3(run)
    figs["fig4"] = _fig4(run)
    figs["fig5"] = _fig5(run)
    return figs


def _mpl(nrows: int, ncols: int, w: float, h: float) -> tuple[Any, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _fig2(data: list[dict[str, Any]]) -> tuple[Any, Any]:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    titles = ("(a) O6 of the best k configurations (exchange)", "(b) DE convergence, k = "
              f"{data[0]['k']} per plane")
    fig, axes = _mpl(1, 2, 11, 4)
    pf = make_subplots(rows=1, cols=2, subplot_titles=titles)
    for i, d in enumerate(data):
        c = _colour(i)
        label = f"D'{i + 1} ({d['plane']})"
        axes[0, 0].plot(d["ks"], d["o6"], "o-", color=c, ms=3, label=label)
        axes[0, 1].plot(np.arange(1, len(d["de_history"]) + 1), d["de_history"], color=c, label=f"{label} DE")
        axes[0, 1].axhline(d["exchange_value"], color=c, ls=":", lw=1)
        pf.add_trace(go.Scatter(x=d["ks"], y=d["o6"], mode="lines+markers", name=label, line={"color": c},
                                legendgroup=label), 1, 1)
        pf.add_trace(go.Scatter(x=list(range(1, len(d["de_history"]) + 1)), y=d["de_history"], mode="lines",
                                name=f"{label} DE", line={"color": c}, legendgroup=label), 1, 2)
        pf.add_trace(go.Scatter(x=[1, len(d["de_history"])], y=[d["exchange_value"]] * 2, mode="lines",
                                name=f"{label} exchange", line={"color": c, "dash": "dot"}, legendgroup=label), 1, 2)
    for ax, t in zip(axes[0], titles, strict=True):
        ax.set_title(t, fontsize=10)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.set_ylabel("O6")
    axes[0, 0].set_xlabel("number of configurations k")
    axes[0, 1].set_xlabel("DE generation (dotted: exchange optimum)")
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].legend(fontsize=7)
    fig.suptitle("Fig. 2 — measurement configuration selection on the training configurations of D'1–3 (repeat 0)",
                 fontsize=10)
    pf.update_yaxes(type="log", title_text="O6")
    pf.update_xaxes(title_text="number of configurations k", row=1, col=1)
    pf.update_xaxes(title_text="DE generation", row=1, col=2)
    pf.update_layout(title="Fig. 2 — measurement configuration selection (D'1–3, repeat 0)", height=450)
    return fig, pf


def _fig3(run: BenchmarkRun) -> tuple[Any, Any]:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    d = run.details.get("dataset") or _datasets_in(run.records)[-1]
    s = summarise(run.records)
    methods = ["Before", *_methods_in(run.records)]
    methods = [m for m in methods if (d, m) in s]
    titles = ("(a) RMSE", "(b) Mean |error| (paper: 'STD')", "(c) Maximum error")
    fig, axes = _mpl(1, 3, 13, 4)
    pf = make_subplots(rows=1, cols=3, subplot_titles=titles)
    colours = ["#999999" if m == "Before" else _colour(i - 1) for i, m in enumerate(methods)]
    for j, f in enumerate(METRICS):
        mean = [s[(d, m)][f][0] for m in methods]
        std = [s[(d, m)][f][1] for m in methods]
        ax = axes[0, j]
        ax.bar(methods, mean, yerr=std, color=colours, capsize=3)
        ax.set_title(titles[j], fontsize=10)
        ax.set_ylabel("mm")
        ax.grid(axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=45, labelsize=8)
        pf.add_trace(go.Bar(x=methods, y=mean, error_y={"type": "data", "array": std}, marker_color=colours,
                            name=f.replace("_mm", ""), showlegend=False), 1, j + 1)
    n_rep = len({r["repeat"] for r in run.records})
    title = f"Fig. 3 — test-set calibration accuracy on {d} (mean ± std over {n_rep} repeats)"
    fig.suptitle(title, fontsize=10)
    pf.update_yaxes(title_text="mm")
    pf.update_layout(title=title, height=450)
    return fig, pf


def _fig4(run: BenchmarkRun) -> tuple[Any, Any]:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    d = run.details.get("dataset") or _datasets_in(run.records)[-1]
    fits = run.details.get("fits", {})
    s = summarise(run.records)
    methods = [m for m in _methods_in(run.records) if (d, m) in s]
    titles = ("(a) training curves: cable RMS on the training data", "(b) time per fit")
    fig, axes = _mpl(1, 2, 12, 4.2)
    pf = make_subplots(rows=1, cols=2, subplot_titles=titles)
    for i, m in enumerate(methods):
        c = _colour(i)
        hist = fits.get(m, {}).get("history", [])
        it = [h["nit"] for h in hist if h.get("cable_rms_mm") is not None]
        rms = [h["cable_rms_mm"] for h in hist if h.get("cable_rms_mm") is not None]
        if it:
            axes[0, 0].plot(it, rms, "o-", ms=2.5, color=c, label=m)
            pf.add_trace(go.Scatter(x=it, y=rms, mode="lines+markers", name=m, line={"color": c}), 1, 1)
    axes[0, 0].set_xlabel("iteration")
    axes[0, 0].set_ylabel("cable RMS / mm")
    axes[0, 0].set_title(titles[0] + f" ({d}, repeat {run.details.get('repeat', 0)})", fontsize=10)
    axes[0, 0].grid(alpha=0.3)
    if methods:
        axes[0, 0].legend(fontsize=8)
    mean = [s[(d, m)]["time_s"][0] for m in methods]
    std = [s[(d, m)]["time_s"][1] for m in methods]
    colours = [_colour(i) for i in range(len(methods))]
    axes[0, 1].bar(methods, mean, yerr=std, color=colours, capsize=3)
    axes[0, 1].set_ylabel("s")
    axes[0, 1].set_title(titles[1] + f" ({d}, mean ± std over repeats)", fontsize=10)
    axes[0, 1].grid(axis="y", alpha=0.3)
    axes[0, 1].tick_params(axis="x", labelrotation=45, labelsize=8)
    pf.add_trace(go.Bar(x=methods, y=mean, error_y={"type": "data", "array": std}, marker_color=colours,
                        showlegend=False, name="time per fit"), 1, 2)
    title = f"Fig. 4 — training curves and time per fit on {d}"
    fig.suptitle(title, fontsize=10)
    pf.update_xaxes(title_text="iteration", row=1, col=1)
    pf.update_yaxes(title_text="cable RMS / mm", row=1, col=1)
    pf.update_yaxes(title_text="s", row=1, col=2)
    pf.update_layout(title=title, height=450)
    return fig, pf


def _fig5(run: BenchmarkRun) -> tuple[Any, Any]:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    d = run.details.get("dataset") or _datasets_in(run.records)[-1]
    fits = run.details.get("fits", {})
    methods = [m for m in _methods_in(run.records) if m in fits]
    before = np.abs(np.asarray(run.details.get("residuals_before_mm", []), dtype=float))
    n = max(len(methods), 1)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    fig, axes = _mpl(nrows, ncols, 4.2 * ncols, 2.8 * nrows)
    pf = make_subplots(rows=nrows, cols=ncols, subplot_titles=methods or ["(no fits)"], shared_yaxes=True)
    x = np.arange(1, before.size + 1)
    for i, m in enumerate(methods):
        ax = axes[i // ncols, i % ncols]
        after = np.abs(np.asarray(fits[m]["residuals_after_mm"], dtype=float))
        c = _colour(i)
        ax.plot(x, before, ".-", color="#999999", lw=0.6, ms=2, label="before")
        ax.plot(x, after, ".-", color=c, lw=0.8, ms=2, label="after")
        ax.axhline(float(before.mean()) if before.size else 0.0, color="#999999", ls=":", lw=1)
        ax.axhline(float(after.mean()), color=c, ls=":", lw=1)
        ax.set_title(f"{m}: mean {after.mean():.3f} mm (before {before.mean() if before.size else float('nan'):.3f})",
                     fontsize=9)
        ax.grid(alpha=0.3)
        row, col = i // ncols + 1, i % ncols + 1
        pf.add_trace(go.Scatter(x=x, y=before, mode="lines", name="before", line={"color": "#999999", "width": 1},
                                legendgroup="before", showlegend=i == 0), row, col)
        pf.add_trace(go.Scatter(x=x, y=after, mode="lines", name=m, line={"color": c, "width": 1.2}), row, col)
        for v, colour in ((float(before.mean()) if before.size else 0.0, "#999999"), (float(after.mean()), c)):
            pf.add_trace(go.Scatter(x=[x[0] if x.size else 0, x[-1] if x.size else 1], y=[v, v], mode="lines",
                                    line={"color": colour, "dash": "dot", "width": 1}, showlegend=False,
                                    hoverinfo="skip"), row, col)
    for j in range(len(methods), nrows * ncols):
        axes[j // ncols, j % ncols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("test sample")
    for ax in axes[:, 0]:
        ax.set_ylabel("|cable error| / mm")
    if methods:
        axes[0, 0].legend(fontsize=7)
    title = (f"Fig. 5 — per-sample test error before and after calibration on {d} (repeat "
             f"{run.details.get('repeat', 0)}); dotted: means")
    fig.suptitle(title, fontsize=10)
    pf.update_layout(title=title, height=300 * nrows + 100)
    return fig, pf


# --------------------------------------------------------------------------------------------- report


def console_summary(run: BenchmarkRun, paths: dict[str, Path] | None = None) -> str:
    """What ``robocal benchmark`` prints: wall time, Table III, best method per dataset, outputs."""
    m = run.meta
    lines = [f"robocal benchmark: {m['n_fits']} fits ({len(m['methods'])} methods × "
             f"{len(m['protocol']['datasets'])} datasets × {len(m['protocol']['seeds'])} repeats) in "
             f"{m['wall_time_s']:.1f} s wall on {m['jobs']} worker(s)", "", table3_markdown(run.records)]
    for d, (meths, v, sd) in best_methods(run.records).items():
        before = summarise(run.records).get((d, "Before"), {}).get("rmse_mm", (float("nan"), 0.0))
        lines.append(f"{d}: best {', '.join(meths)} RMSE {v:.3f} ± {sd:.3f} mm (Before {before[0]:.3f} mm)")
    for note in m.get("skipped", []):
        lines.append(f"skipped: {note}")
    if m.get("errors"):
        lines.append(f"{len(m['errors'])} task(s) failed; see errors in meta.json")
    if paths:
        lines.append("wrote " + ", ".join(sorted(paths)) + f" to {next(iter(paths.values())).parent}")
    return "\n".join(lines)
