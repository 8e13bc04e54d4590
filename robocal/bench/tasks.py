"""What one worker process does: the model choice of a (dataset, repeat), one fit, one plane of Fig. 2.

Every task returns a JSON-able dict (plus the :class:`robocal.modelchoice.ModelChoice` of a choice task, which is
passed on to the fits); an exception becomes ``{"error": ..., "traceback": ...}`` so one failed fit does not end
the benchmark. The worker loads the data and the robot once (:func:`init_worker`).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

from ..calibrate import calibrate, choose_model, split_indices
from ..data import Dataset
from ..io import load_dataset
from ..kinematics import RobotModel, get_robot
from ..mcs import configuration_jacobian
from ..predict import predict_arrays
from ..problem import ProblemConfig
from ..result import CalibrationResult, RecordError
from ..selection import index_curve, select_de, select_exchange
from .protocol import SCORED_ON, BenchmarkOptions, MethodSpec, dataset_planes

_STATE: dict[str, Any] = {}
_T = TypeVar("_T")


def init_worker(data: str, exclude_outliers: bool, robot: str) -> None:
    """Worker initialiser: load the data set and the robot once per process."""
    _STATE["full"] = load_dataset(data, exclude_outliers=exclude_outliers)
    _STATE["robot"] = get_robot(robot)
    _STATE["sets"] = {}


def _robot() -> RobotModel:
    robot: RobotModel = _STATE["robot"]
    return robot


def _dataset(name: str) -> Dataset:
    sets: dict[str, Dataset] = _STATE["sets"]
    if name not in sets:
        full: Dataset = _STATE["full"]
        k = dataset_planes(name)
        assert k is not None
        sets[name] = full.plane_subset(full.planes[:k])
    return sets[name]


def metrics_record(dataset: str, method: str, solver: str, repeat: int, res: CalibrationResult, wall_s: float,
                   cpu_s: float) -> dict[str, Any]:
    """One row of results.json: the scores on all held-out rows (``metrics.test_all``), the score without the
    flagged glitches, iterations, times and the shared model choice."""
    mt = res.metrics
    m = _present(getattr(mt, SCORED_ON), f"metrics.{SCORED_ON}")
    train = _present(mt.train, "metrics.train")
    glitches = _present(mt.glitches_left_out, "metrics.glitches_left_out")
    clean = mt.test.rmse_mm if mt.test is not None else None
    ms = res.model_selection
    return {
        "dataset": dataset, "method": method, "repeat": repeat,
        "rmse_mm": m.rmse_mm, "mean_mm": m.mean_mm, "max_mm": m.max_mm,
        "iterations": res.iterations, "time_s": float(wall_s), "cpu_s": float(cpu_s),
        "solver": solver, "solve_time_s": res.solve_time_s,
        "train_rmse_mm": float(_present(train.rmse_mm, "metrics.train.rmse_mm")),
        "n_train": res.n_train, "n_test": res.n_test,
        "rmse_without_glitches_mm": float("nan") if clean is None else clean,
        "n_test_glitches": glitches.test,
        "status": res.status,
        "anchor": ms.anchor, "kinematics": ms.kinematics,
        "drift_order": ms.drift_order,
    }


def _present(v: _T | None, path: str) -> _T:
    """``v``, which the benchmark needs; a RecordError naming ``path`` when the result has it null or absent."""
    if v is None:
        raise RecordError(f"calibration result: {path} is null or absent (the benchmark scores it)")
    return v


def held_out_residuals(res: dict[str, Any], test: Dataset, typed: CalibrationResult | None = None) -> dict[str, Any]:
    """Cable residual (predicted − measured L, mm) of every held-out row under the result ``res``, in split order,
    and which rows the calibration flagged as gross glitches (left out of ``metrics.test``). ``res`` must be the fit
    on the training samples alone (the benchmark's ``refit_all=False``): a model refit on every sample has seen them.
    ``typed``: ``res`` already read as a CalibrationResult (else it is read here)."""
    if typed is None:
        typed = CalibrationResult.from_json(res, "calibration result")
    if typed.final_fit is not None and typed.final_fit.fitted_on == "train+test":
        raise ValueError("held-out residuals need the fit on the training samples alone; this result was refit on "
                         "every sample (calibrate with refit_all=False, robocal calibrate --train-only)")
    L_pred, _ = predict_arrays(res, test, "calibration result")
    scored = {(r.sheet or "", r.row) for r in typed.test_rows}
    keys = [(str(s), int(r)) for s, r in zip(test.sheet, test.row, strict=True)]
    return {"residual_mm": (L_pred - test.L_mm).tolist(), "flagged": [k not in scored for k in keys]}


def guarded(fn: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """Run a task; an exception becomes an ``error`` entry instead of killing the benchmark."""
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001 - reported per task in meta.json
        return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=6)}


def task_choice(dataset: str, repeat: int, opts: BenchmarkOptions, detail: bool) -> dict[str, Any]:
    """The model choice on the training split and the 'Before' record (nominal kinematics, set-up fitted); with
    ``detail`` also the held-out residuals and labels of Fig. 5."""
    return guarded(_choice, dataset, repeat, opts, detail)


def _choice(dataset: str, repeat: int, opts: BenchmarkOptions, detail: bool) -> dict[str, Any]:
    ds, robot = _dataset(dataset), _robot()
    co = opts.calibration_options(MethodSpec("M3", "lm"), repeat)
    t0, c0 = time.perf_counter(), time.process_time()
    train_idx, test_idx = split_indices(ds, co.test_fraction, co.seed, co.per_plane)
    choice = choose_model(ds.subset(train_idx), robot, co)
    t_choice, c_choice = time.perf_counter() - t0, time.process_time() - c0
    t1, c1 = time.perf_counter(), time.process_time()
    res = calibrate(ds, robot, co, choice=replace(choice, kinematics="nominal"))
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    typed = CalibrationResult.from_json(res, "calibration result")
    rec = metrics_record(dataset, "Before", "nominal", repeat, typed, wall, cpu)
    out: dict[str, Any] = {"choice": choice, "choice_time_s": t_choice, "choice_cpu_s": c_choice, "record": rec}
    if detail:
        test = ds.subset(test_idx)
        out["before"] = held_out_residuals(res, test, typed)
        out["test_planes"] = [str(p) for p in test.plane]
        out["test_labels"] = [f"{s}!{r}" if s else str(r) for s, r in zip(test.sheet, test.row, strict=True)]
    return out


def task_fit(dataset: str, repeat: int, spec: MethodSpec, choice: Any, opts: BenchmarkOptions,
             detail: bool) -> dict[str, Any]:
    """One calibration of ``spec`` with the shared model choice; with ``detail`` also its training curve, the
    held-out residuals (Fig. 5) and the calibrated DH table (Table V)."""
    return guarded(_fit, dataset, repeat, spec, choice, opts, detail)


def _fit(dataset: str, repeat: int, spec: MethodSpec, choice: Any, opts: BenchmarkOptions,
         detail: bool) -> dict[str, Any]:
    ds, robot = _dataset(dataset), _robot()
    co = opts.calibration_options(spec, repeat)
    t0, c0 = time.perf_counter(), time.process_time()
    res = calibrate(ds, robot, co, choice=choice)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    typed = CalibrationResult.from_json(res, "calibration result")
    out: dict[str, Any] = {"record": metrics_record(dataset, spec.id, spec.solver, repeat, typed, wall, cpu)}
    if detail:
        _, test_idx = split_indices(ds, co.test_fraction, co.seed, co.per_plane)
        out["history"] = [{"nit": h.nit, "cost": h.cost, "cable_rms_mm": h.block_rms.get("cable"),
                           "time_s": h.time_s} for h in typed.history]
        out["after"] = held_out_residuals(res, ds.subset(test_idx), typed)
        out["dh_table"] = [row.to_json() for row in typed.dh_table]
        if typed.observability is not None:
            out["observability"] = typed.observability.to_json()
    return out


def task_fig2(plane: str, opts: BenchmarkOptions, ks: tuple[int, ...], de_maxiter: int) -> dict[str, Any]:
    """Fig. 2 on one plane: O6 against the number of configurations, and the DE convergence."""
    return guarded(_fig2_plane, plane, opts, ks, de_maxiter)


def _fig2_plane(plane: str, opts: BenchmarkOptions, ks: tuple[int, ...], de_maxiter: int) -> dict[str, Any]:
    """O6 vs number of configurations, and the DE convergence, on D'_j's training configurations (repeat 0).

    The Jacobian is :func:`robocal.mcs.configuration_jacobian` of the single-plane problem at its set-up-only
    solution (nominal kinematics, noise weights from that fit) for the identifiable parameters (DH and set-up),
    rows cable and plane, columns scaled to unit norm over the candidates.
    """
    full: Dataset = _STATE["full"]
    ds = full.plane_subset([plane])
    train_idx, _ = split_indices(ds, 1.0 - opts.train_fraction, 0, opts.per_plane)
    Js, _ = configuration_jacobian(ds.subset(train_idx), _robot(), ProblemConfig(anchor="shared"), "identifiable")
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
