"""Calibration in a background thread, so the page can draw the convergence live and offer a stop button.

The worker never calls streamlit: the solver callback appends each ``IterationRecord`` (as a dict) to a list
under a lock, and returns True once a stop is requested. Finished runs are written to the session store by the
worker itself, so a reload or a closed tab loses nothing. One worker per session at a time (process registry):
a second tab sees the running worker instead of starting another.
"""

from __future__ import annotations

import itertools
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field, replace
from typing import Any

import sessions as store
from robocal.calibrate import CalibrationOptions, ModelChoice, calibrate
from robocal.data import Dataset
from robocal.io import DataFormatError
from robocal.kinematics import RobotModel
from robocal.solvers.base import IterationRecord

from . import model_cache


@dataclass(frozen=True)
class RunSpec:
    """One solver run of a job: result name in the session and its options."""

    run: str
    options: CalibrationOptions


@dataclass
class Snapshot:
    """What the live plot reads (a copy, safe to use without the lock)."""

    state: str  # running | done | stopped | failed
    phase: str
    current: str
    records: dict[str, list[dict[str, Any]]]
    finished: list[str]
    error: str
    elapsed_s: float
    updates: int
    run_times: dict[str, float] = field(default_factory=dict)
    choice_s: float = 0.0  # waiting for the model choice (0 when it was prefetched)


class CalibrationWorker:
    """Runs ``specs`` one after the other on ``ds``; the model choice is made once and shared by all runs."""

    def __init__(self, session: store.Session, ds: Dataset, robot: RobotModel, specs: list[RunSpec]) -> None:
        if not specs:
            raise ValueError("no calibration method chosen")
        self.session = session
        self.ds = ds
        self.robot = robot
        self.specs = list(specs)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._records: dict[str, list[dict[str, Any]]] = {s.run: [] for s in specs}
        self._finished: list[str] = []
        self._run_times: dict[str, float] = {}
        self._state = "running"
        self._phase = "starting"
        self._current = ""
        self._error = ""
        self._updates = 0
        self._choice_s = 0.0
        self.t_start = time.perf_counter()
        self.job = next(_JOBS)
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
                            end - self.t_start, self._updates, dict(self._run_times), self._choice_s)

    # ------------------------------------------------------------------------------------------------- work
    def _set(self, **kw: Any) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self, f"_{k}", v)
            self._updates += 1

    def _callback(self, run: str) -> Any:
        def cb(rec: IterationRecord) -> bool:
            d = rec.to_dict()
            with self._lock:
                self._records[run].append(d)
                self._updates += 1
            return self._stop.is_set()

        return cb

    def _choice(self, opts: CalibrationOptions) -> ModelChoice:
        return model_cache.get(self.ds, self.robot, opts)

    def _main(self) -> None:
        try:
            first = self.specs[0].options
            slow = first.anchor == "auto" or first.kinematics == "auto" or first.drift == "auto"
            self._set(phase="choosing the model by cross-validation (anchors, kinematic subset)" if slow
                      else "setting up the model")
            t0 = time.perf_counter()
            choice = self._choice(first)
            with self._lock:
                self._choice_s = time.perf_counter() - t0
            for spec in self.specs:
                if self._stop.is_set():
                    break
                label = spec.options.method.upper()
                sel = f", MCS k={spec.options.select_k} per plane" if spec.options.select_k else ""
                self._set(current=spec.run, phase=f"solving with {label}{sel}")
                t0 = time.perf_counter()
                opts = replace(spec.options)
                res = calibrate(self.ds, self.robot, opts, callback=self._callback(spec.run), choice=choice)
                res["stopped_by_operator"] = bool(self._stop.is_set() and int(res.get("status", 0)) < 0)
                store.save_result(self.session, spec.run, res)
                with self._lock:
                    self._finished.append(spec.run)
                    self._run_times[spec.run] = time.perf_counter() - t0
                    self._updates += 1
            self._set(state="stopped" if self._stop.is_set() else "done", phase="finished")
        except (ValueError, DataFormatError, OSError, TimeoutError) as exc:
            self._set(state="failed", phase="failed", error=str(exc))
        except Exception as exc:  # noqa: BLE001 - reported in the page, full traceback on the console
            traceback.print_exc()
            self._set(state="failed", phase="failed", error=f"internal error: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self.t_end = time.perf_counter()


_JOBS = itertools.count(1)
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


def start_worker(session: store.Session, ds: Dataset, robot: RobotModel, specs: list[RunSpec]) -> CalibrationWorker:
    """Start a calibration job; ValueError when one is already running for this session (another tab)."""
    if sys.getswitchinterval() > UI_SWITCH_INTERVAL_S:
        sys.setswitchinterval(UI_SWITCH_INTERVAL_S)
    with _GUARD:
        old = _WORKERS.get(str(session.path))
        if old is not None and old.running:
            raise ValueError("a calibration is already running for this session (in this or another tab)")
        w = CalibrationWorker(session, ds, robot, specs)
        _WORKERS[str(session.path)] = w
    return w.start()


def forget_worker(session: store.Session) -> None:
    with _GUARD:
        w = _WORKERS.get(str(session.path))
        if w is not None and not w.running:
            _WORKERS.pop(str(session.path), None)
