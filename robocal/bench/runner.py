"""Run the benchmark: every model choice, fit and Fig. 2 selection in worker processes, progress reported.

All fits run in worker processes (``jobs``; spawn context with one BLAS/OpenMP thread each — the problems are
small, and threaded BLAS on a 2-core machine is many times slower). Each worker loads the data once. The tasks
are in :mod:`robocal.bench.tasks`; the longest are queued first. Nothing is written here (see
:func:`robocal.bench.outputs.write_outputs` and the figures of ``robocal_plots``).
"""

from __future__ import annotations

import multiprocessing
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..io import load_dataset
from ..kinematics import get_robot
from ..threads import forced_blas_threads
from . import tasks
from .protocol import SCORED_ON, BenchmarkOptions, MethodSpec, dataset_planes, options_dict, resolve_methods


class Progress(Protocol):
    """What the runner reports to (a ``tqdm`` bar fits): ``update`` per finished task, ``write`` for a line
    (a failed task), ``set_postfix_str`` for the task just done, ``close`` at the end."""

    def update(self, n: int = 1) -> Any: ...

    def write(self, s: str) -> Any: ...

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> Any: ...

    def close(self) -> Any: ...


class StderrLines:
    """The default :class:`Progress`: no bar; lines (failed tasks, notes) go to stderr."""

    def update(self, n: int = 1) -> None:
        return None

    def write(self, s: str) -> None:
        print(s, file=sys.stderr)

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        return None

    def close(self) -> None:
        return None


@dataclass
class BenchmarkRun:
    """What a run produced: records (results.json), meta (meta.json) and the figure details."""

    records: list[dict[str, Any]]
    meta: dict[str, Any]
    details: dict[str, Any] = field(default_factory=dict)


def _check_data(opts: BenchmarkOptions) -> tuple[str, ...]:
    """The planes of ``opts.data``; ValueError naming what is missing (file, planes, samples per plane)."""
    if not Path(opts.data).exists():
        raise ValueError(f"{opts.data}: file not found")
    get_robot(opts.robot)
    full = load_dataset(opts.data, exclude_outliers=opts.exclude_outliers)
    planes = full.planes
    for name in opts.datasets:
        k = dataset_planes(name) or 0
        if k > len(planes):
            raise ValueError(f"--datasets: {name} needs {k} planes, {opts.data} has {len(planes)} "
                             f"({', '.join(planes)})")
    for pl in planes[: max(dataset_planes(n) or 0 for n in opts.datasets)]:
        n_pl = int(np.sum(full.plane == pl))
        if n_pl < opts.per_plane:
            raise ValueError(f"plane {pl}: {opts.per_plane} samples per plane requested (--per-plane), "
                             f"only {n_pl} valid")
    return planes


def run_benchmark(opts: BenchmarkOptions, *, progress: Callable[[int], Progress] | None = None,
                  fig2_ks: Sequence[int] | None = None, de_maxiter: int = 150) -> BenchmarkRun:
    """Run the benchmark (no files written). ``progress(total)`` makes the progress reporter (default
    :class:`StderrLines`). Raises ValueError on bad input (options, file, planes, samples per plane)."""
    t_start = time.perf_counter()
    specs = resolve_methods(opts.methods, opts.select_k)
    planes = _check_data(opts)
    datasets = opts.sorted_datasets()
    fig_dataset, fig_repeat = datasets[-1], 0
    ks = tuple(fig2_ks) if fig2_ks is not None else tuple(sorted({*range(20, opts.per_plane + 1, 10), opts.select_k}))
    fig2_planes = planes[: dataset_planes(fig_dataset) or 0] if opts.figures else ()
    total = len(datasets) * opts.repeats * (1 + len(specs)) + len(fig2_planes)

    records: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    choices: dict[str, Any] = {}
    details: dict[str, Any] = {"dataset": fig_dataset, "repeat": fig_repeat, "fits": {}, "fig2": []}
    cpu0, load0 = os.times(), os.getloadavg()
    ctx = multiprocessing.get_context("spawn")
    bar = progress(total) if progress is not None else StderrLines()
    try:
        with forced_blas_threads(1), ProcessPoolExecutor(
                max_workers=opts.jobs, mp_context=ctx, initializer=tasks.init_worker,
                initargs=(opts.data, opts.exclude_outliers, opts.robot)) as ex:
            pending: dict[Future[dict[str, Any]], tuple[Any, ...]] = {}
            # longest first: the largest data set's model choices, the Fig. 2 selections, then the rest
            for name in reversed(datasets):
                for r in range(opts.repeats):
                    detail = name == fig_dataset and r == fig_repeat
                    pending[ex.submit(tasks.task_choice, name, r, opts, detail)] = ("choice", name, r)
                if name == fig_dataset:
                    for pl in fig2_planes:
                        pending[ex.submit(tasks.task_fig2, pl, opts, ks, de_maxiter)] = ("fig2", pl)
            try:
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        key = pending.pop(fut)
                        out = fut.result()
                        bar.update(1)
                        if "error" in out:
                            errors.append({"task": list(key), "error": out["error"],
                                           "traceback": out.get("traceback", "")})
                            bar.write(f"robocal benchmark: {' '.join(map(str, key))} failed: {out['error']}")
                            if key[0] == "choice":
                                bar.update(len(specs))  # its fits will not run
                            continue
                        if key[0] == "fig2":
                            details["fig2"].append(out)
                        elif key[0] == "choice":
                            _, name, r = key
                            detail = name == fig_dataset and r == fig_repeat
                            choices[f"{name}/{r}"] = _choice_summary(out)
                            records.append(out["record"])
                            if detail:
                                details.update({k: out[k] for k in ("before", "test_planes", "test_labels")})
                            for spec in specs:
                                fut_fit = ex.submit(tasks.task_fit, name, r, spec, out["choice"], opts, detail)
                                pending[fut_fit] = ("fit", name, r, spec.id)
                            bar.set_postfix_str(f"{name} r{r} choice", refresh=False)
                        else:
                            _, name, r, mid = key
                            records.append(out["record"])
                            if "history" in out:
                                details["fits"][mid] = {k: v for k, v in out.items() if k != "record"}
                            bar.set_postfix_str(f"{name} r{r} {mid}", refresh=False)
            except BaseException:  # Ctrl-C or a broken pool: do not start the queued fits
                ex.shutdown(wait=False, cancel_futures=True)
                raise
    finally:
        bar.close()
    order = {m: i for i, m in enumerate(["Before", *(s.id for s in specs)])}
    dorder = {d: i for i, d in enumerate(datasets)}
    records.sort(key=lambda rec: (dorder[rec["dataset"]], order[rec["method"]], rec["repeat"]))
    details["fig2"].sort(key=lambda d: planes.index(d["plane"]))
    meta = _meta(opts, specs, planes, datasets, records, errors, choices, time.perf_counter() - t_start, cpu0, load0)
    meta.update(figure_dataset=fig_dataset, figure_repeat=fig_repeat)
    return BenchmarkRun(records, meta, details)


def _choice_summary(out: dict[str, Any]) -> dict[str, Any]:
    choice = out["choice"]
    return {"anchor": choice.config.anchor, "kinematics": choice.kinematics, "drift_order": choice.config.drift_order,
            "time_s": out["choice_time_s"], "cpu_s": out["choice_cpu_s"]}


def _meta(opts: BenchmarkOptions, specs: list[MethodSpec], planes: tuple[str, ...], datasets: list[str],
          records: list[dict[str, Any]], errors: list[dict[str, Any]], choices: dict[str, Any], wall: float,
          cpu0: os.times_result, load0: tuple[float, float, float]) -> dict[str, Any]:
    cpu1 = os.times()

    def cpu(t: os.times_result) -> float:
        return t.children_user + t.children_system + t.user + t.system

    return {
        "command": "robocal benchmark " + " ".join(opts.argv()),
        "options": options_dict(opts),
        "protocol": {
            "per_plane": opts.per_plane, "train_fraction": opts.train_fraction, "seeds": list(range(opts.repeats)),
            "datasets": {d: list(planes[: dataset_planes(d) or 0]) for d in datasets},
            "m9_select_k_per_plane": opts.select_k,
            "model_choice": "one robocal.calibrate.choose_model per (dataset, repeat) on its training split, "
                            "shared by all methods",
            "metrics": "cable-length residual on every held-out row (mm; the calibration result's "
                       f"metrics.{SCORED_ON}, flagged glitches included): RMSE, mean |r| (the paper's 'STD'), MAX; "
                       "rmse_without_glitches_mm: metrics.test, the flagged glitches left out",
            "scored_on": SCORED_ON,
            "time_s": "wall time of one robocal.calibrate.calibrate call with the shared model choice (set-up fit, "
                      "identifiability, solver, metrics; for M9 also the selection); model choice not included",
        },
        "methods": [asdict(s) for s in specs],
        "skipped": [],  # kept for meta.json readers: every M1..M9 is registered now, nothing is skipped
        "errors": errors,
        "model_choices": choices,
        "wall_time_s": wall,
        "cpu_time_s": cpu(cpu1) - cpu(cpu0),
        "jobs": opts.jobs,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_average_start": list(load0), "load_average_end": list(os.getloadavg())},
        "n_fits": sum(1 for rec in records if rec["method"] != "Before"),
    }
