"""Calibration in a background thread, so the page can draw the convergence live and offer a stop button.

The worker never calls streamlit. It follows one job: the model choice (shared by the job's runs and with the
selection preview, :mod:`app.model_cache`; its ``progress(done, total, label)`` feeds a progress bar), then each
run's solver iterations: ``robocal.calibrate.calibrate``'s callback receives every iteration of every phase
(``rec.phase``: "setup" = set-up fit on the nominal kinematics, "weights" = noise model / robust weights, "solve" =
the chosen method) with one running ``rec.nit`` — one monotone series per run. The solver stops at its next
iteration once a stop is requested (its best point so far is kept).

Finished runs are written to the session store by the worker itself, so a reload or a closed tab loses nothing.
Each run gets a new name (``ampc``, ``ampc-2``, …: a re-run never replaces an earlier one) and keeps the
acceptance verdict with the threshold it was graded against (``acceptance``), so raising the threshold later does
not re-grade it. One worker per session at a time (process registry): a second tab sees the running worker.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from dataclasses import dataclass, field, replace
from typing import Any

import sessions as store
from robocal.calibrate import CalibrationOptions, calibrate
from robocal.data import Dataset
from robocal.io import DataFormatError
from robocal.kinematics import RobotModel
from robocal.metrics import cable_kept_rms
from robocal.solvers.base import IterationRecord

from . import model_cache
from .state import WizardState, acceptance_record

PHASE_LABELS = {
    "setup": "set-up fit (nominal kinematics)",
    "weights": "noise model and robust weights",
    "solve": "final solve",
}


@dataclass(frozen=True)
class RunSpec:
    """One run of a job: its base name (the saved name is made unique), options, and ``role``: "main" (the
    operator's method), "compare" (a comparison method) or "all samples" (the reference of an MCS run)."""

    run: str
    options: CalibrationOptions
    role: str = "main"


@dataclass
class Snapshot:
    """What the live view reads (a copy, safe to use without the lock)."""

    state: str  # running | done | stopped | failed
    phase: str  # what is being done, in words
    current: str  # the run being solved ("" during the model choice)
    records: dict[str, list[dict[str, Any]]]  # run → iterations: step, phase, cost, cable_rms_mm, t_s
    finished: list[str]  # saved run names, in order
    error: str
    elapsed_s: float
    choice: tuple[int, int, str] | None  # model choice progress (done, total, label); None before it starts
    choice_reused: bool  # the model choice came from the selection preview / an earlier run
    choice_s: float
    run_times: dict[str, float] = field(default_factory=dict)
    iterations: dict[str, int] = field(default_factory=dict)  # saved run → RESULT.json iterations
    roles: dict[str, str] = field(default_factory=dict)  # run (base or saved name) → role
    names: dict[str, str] = field(default_factory=dict)  # base name → saved name
    main_done_s: float | None = None  # click → the main run saved


def unique_run_name(session: store.Session, base: str, taken: set[str] | None = None) -> str:
    """``base`` if no run has that name yet, else ``base-2``, ``base-3``…"""
    existing = set(store.list_runs(session)) | (taken or set())
    if base not in existing:
        return base
    i = 2
    while f"{base}-{i}" in existing:
        i += 1
    return f"{base}-{i}"


def final_phase(records: list[dict[str, Any]]) -> str | None:
    """The phase whose iterations RESULT.json counts (``iterations``): the method's solve when there is one,
    else the last phase seen (with nominal kinematics the noise-model fit is the final fit)."""
    phases = [r.get("phase") for r in records]
    if "solve" in phases:
        return "solve"
    return phases[-1] if phases else None


def final_iterations(records: list[dict[str, Any]]) -> int:
    """Iterations of the final phase (what RESULT.json ``iterations`` reports once the run is saved)."""
    ph = final_phase(records)
    return sum(1 for r in records if r.get("phase") == ph) if ph else 0


class CalibrationWorker:
    """Runs ``specs`` one after the other on ``ds``; the model choice is made once and shared by all runs."""

    def __init__(self, session: store.Session, ds: Dataset, robot: RobotModel, specs: list[RunSpec],
                 threshold_mm: float, selection: dict[str, Any] | None = None) -> None:
        if not specs:
            raise ValueError("no calibration method chosen")
        self.session = session
        self.ds = ds
        self.robot = robot
        self.specs = list(specs)
        self.threshold_mm = float(threshold_mm)
        self.selection = selection  # the preview's selection (step 4), checked against the run's
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._records: dict[str, list[dict[str, Any]]] = {s.run: [] for s in specs}
        self._finished: list[str] = []
        self._run_times: dict[str, float] = {}
        self._iterations: dict[str, int] = {}
        self._names: dict[str, str] = {}
        self._roles: dict[str, str] = {s.run: s.role for s in specs}
        self._state = "running"
        self._phase = "starting"
        self._current = ""
        self._error = ""
        self._choice: tuple[int, int, str] | None = None
        self._choice_reused = False
        self._choice_s = 0.0
        self._main_done: float | None = None
        self.t_start = time.perf_counter()
        self.t_end: float | None = None
        self._thread = threading.Thread(target=self._main, name=f"robocal-calibrate-{session.id}", daemon=True)

    # ---------------------------------------------------------------------------------------------- control
    def start(self) -> CalibrationWorker:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the running solver to stop at its next iteration (its best point so far is kept)."""
        self._stop.set()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def snapshot(self) -> Snapshot:
        with self._lock:
            end = self.t_end if self.t_end is not None else time.perf_counter()
            return Snapshot(self._state, self._phase, self._current,
                            {k: list(v) for k, v in self._records.items()}, list(self._finished), self._error,
                            end - self.t_start, self._choice, self._choice_reused, self._choice_s,
                            dict(self._run_times), dict(self._iterations), dict(self._roles), dict(self._names),
                            None if self._main_done is None else self._main_done - self.t_start)

    # ------------------------------------------------------------------------------------------------- work
    def _set(self, **kw: Any) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self, f"_{k}", v)

    def _progress(self, done: int, total: int, label: str) -> None:
        self._set(choice=(int(done), int(total), str(label)))

    def _callback(self, run: str) -> Any:
        t0 = time.perf_counter()

        def cb(rec: IterationRecord) -> bool:
            d = {"step": int(rec.nit), "phase": str(rec.phase or "solve"), "cost": float(rec.cost),
                 "cable_rms_mm": cable_kept_rms(rec.block_rms),
                 "t_s": time.perf_counter() - t0}
            with self._lock:
                self._records[run].append(d)
            return self._stop.is_set()

        return cb

    def _main(self) -> None:
        try:
            first = self.specs[0].options
            self._set(phase="choosing the model by cross-validation (anchor, drift, kinematic subset)")
            t0 = time.perf_counter()
            choice, reused = model_cache.get(self.ds, self.robot, first, progress=self._progress)
            with self._lock:
                self._choice_s = time.perf_counter() - t0
                self._choice_reused = reused
                if reused or self._choice is None:
                    self._choice = (1, 1, f"{choice.kinematics} kinematics, anchor {choice.config.anchor}")
            taken: set[str] = set()
            main_name = ""
            for spec in self.specs:
                if self._stop.is_set():
                    break
                label = spec.options.method.upper()
                sel = f" on {spec.options.select_k} selected poses per plane" if spec.options.select_k else \
                    " on all samples" if spec.role == "all samples" else ""
                self._set(current=spec.run, phase=f"solving with {label}{sel}")
                t0 = time.perf_counter()
                name = unique_run_name(self.session, spec.run, taken)  # the name it is saved under, shown live
                taken.add(name)
                with self._lock:
                    self._names[spec.run] = name
                reuse = model_cache.selection_for(self.ds, self.robot, spec.options)

                def run(selection: Any, spec: RunSpec = spec) -> dict[str, Any]:
                    return calibrate(self.ds, self.robot, replace(spec.options), callback=self._callback(spec.run),
                                     choice=choice, selection=selection)

                try:
                    res = run(reuse)
                except ValueError as exc:
                    if reuse is None or not str(exc).startswith("cannot reuse the selection"):
                        raise
                    reuse = None  # the preview's selection does not fit this run (refused before any fit): select again
                    res = run(None)
                if spec.options.select_k:
                    res["selection_reused"] = reuse is not None
                res["stopped_by_operator"] = bool(self._stop.is_set() and int(res.get("status", 0)) < 0)
                res["acceptance"] = acceptance_record(res, self.threshold_mm)
                if spec.role == "all samples" and main_name:
                    res["reference_for"] = main_name
                if spec.options.select_k and self.selection is not None:
                    res["selection_check"] = selection_check(self.selection, res)
                store.save_result(self.session, name, res)
                if spec.role == "all samples" and main_name:
                    _link_reference(self.session, main_name, name)
                with self._lock:
                    self._finished.append(name)
                    self._roles[name] = spec.role
                    self._run_times[name] = time.perf_counter() - t0
                    self._iterations[name] = int(res.get("iterations", 0))
                    if spec.role == "main":
                        main_name = name
                        self._main_done = time.perf_counter()
            self._set(state="stopped" if self._stop.is_set() else "done", phase="finished", current="")
        except (ValueError, DataFormatError, OSError, TimeoutError) as exc:
            self._set(state="failed", phase="failed", error=str(exc))
        except Exception as exc:  # noqa: BLE001 - reported in the page, full traceback on the console
            traceback.print_exc()
            self._set(state="failed", phase="failed", error=f"internal error: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self.t_end = time.perf_counter()


def row_key(ref: dict[str, Any]) -> str:
    """A RESULT.json row reference as the wizard's sample key (``<sheet>!<row>`` or ``<row>``)."""
    return f"{ref['sheet']}!{int(ref['row'])}" if ref.get("sheet") else str(int(ref["row"]))


def selection_check(selection: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    """Whether the run was fitted on exactly the poses the preview (step 4) selected."""
    prev = {str(k) for k in selection.get("keys", [])}
    used = {row_key(r) for r in result.get("train_rows", [])}
    return {"same": prev == used, "preview": len(prev), "run": len(used)}


def _link_reference(session: store.Session, main: str, ref: str) -> None:
    """Record in the main (MCS) run which run is its all-samples reference."""
    try:
        res = store.load_result(session, main)
    except (OSError, ValueError):
        return
    res["all_samples_run"] = ref
    store.save_result(session, main, res)


_WORKERS: dict[str, CalibrationWorker] = {}
_GUARD = threading.Lock()


def get_worker(session: store.Session) -> CalibrationWorker | None:
    """The last worker of this session in this process (running or finished), if any."""
    with _GUARD:
        return _WORKERS.get(str(session.path))


# The solver thread is CPU bound; the UI threads release and re-take the GIL often. With the default 5 ms switch
# interval each re-take can wait a full interval behind the solver (convoy effect), which halved the live-plot
# refresh rate during population solvers; 1 ms keeps the UI responsive at a negligible cost to the solver.
UI_SWITCH_INTERVAL_S = 0.001


def start_worker(session: store.Session, ds: Dataset, robot: RobotModel, specs: list[RunSpec],
                 threshold_mm: float | None = None, selection: dict[str, Any] | None = None) -> CalibrationWorker:
    """Start a calibration job; ValueError when one is already running for this session (another tab).
    ``threshold_mm``: the acceptance threshold the runs are graded against (default: the session's, step 2)."""
    if threshold_mm is None:
        threshold_mm = WizardState.from_manifest(store.read_manifest(session)).threshold_mm
    if sys.getswitchinterval() > UI_SWITCH_INTERVAL_S:
        sys.setswitchinterval(UI_SWITCH_INTERVAL_S)
    with _GUARD:
        old = _WORKERS.get(str(session.path))
        if old is not None and old.running:
            raise ValueError("a calibration is already running for this session (in this or another tab)")
        w = CalibrationWorker(session, ds, robot, specs, threshold_mm, selection)
        _WORKERS[str(session.path)] = w
    return w.start()


def forget_worker(session: store.Session) -> None:
    with _GUARD:
        w = _WORKERS.get(str(session.path))
        if w is not None and not w.running:
            _WORKERS.pop(str(session.path), None)
