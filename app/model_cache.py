"""The model choice (anchors, drift, kinematic subset by cross-validation) made once per data set and settings and
shared by the selection preview (step 4) and the calibration runs (step 5) of this app process.

``robocal.calibrate.choose_model`` is deterministic for a given training split and options. Computing it once
matters for two reasons: the selection preview and the calibration must use the same model (the same rows are
selected), and a calibration started after the preview does not wait for it again. It is computed in the
caller's thread, with the caller's ``progress(done, total, label)`` (a progress bar); a second caller asking for
the same choice meanwhile waits for the first one instead of computing it twice.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace
from typing import Any

import numpy as np

from robocal.calibrate import CalibrationOptions, ModelChoice, choose_model, training_positions
from robocal.data import Dataset
from robocal.kinematics import RobotModel
from robocal.mcs import Selection

Progress = Callable[[int, int, str], None]

_FUTURES: OrderedDict[str, Future[ModelChoice]] = OrderedDict()
_LOCK = threading.Lock()
_SIZE = 8
_SELECTIONS: OrderedDict[str, Selection] = OrderedDict()
_NEWEST_PREFETCH: dict[str, str] = {}  # owner (a wizard session) → the key of its latest prefetch
_WAITED: set[str] = set()  # keys of background computations a caller of get() waits for


class Superseded(Exception):  # noqa: N818 - what happened, not an error to report
    """A background prefetch stopped because a newer one was asked for and nobody waits for it."""


def key(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> str:
    """Identity of a model choice: the samples, the nominal robot and the options choose_model depends on."""
    h = hashlib.sha1(usedforsecurity=False)
    for a in (ds.q_deg, ds.L_mm, ds.D_mm, ds.order, ds.row):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update("\0".join(map(str, ds.plane.tolist())).encode())
    h.update("\0".join(map(str, ds.sheet.tolist())).encode())
    h.update(robot.params.tobytes())
    relevant = replace(opts, method="lm", select_k=None, index="O6", selector="exchange", solver_options={},
                       exclude_outliers=False)
    h.update(repr(relevant).encode())
    return h.hexdigest()


def training_split(ds: Dataset, opts: CalibrationOptions) -> Dataset:
    """The training samples calibrate() fits on (planes screened as it screens them, then its split)."""
    return ds.subset(training_positions(ds, opts))


def _selection_key(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> str:
    return f"{key(ds, robot, opts)}|{opts.select_k}|{opts.index}|{opts.selector}"


def remember_selection(ds: Dataset, robot: RobotModel, opts: CalibrationOptions, selection: Selection) -> None:
    """Keep the preview's selection (made on ``training_split(ds, opts)`` with the cached model choice) so that the
    calibration with the same settings reuses it instead of selecting again."""
    k = _selection_key(ds, robot, opts)
    with _LOCK:
        _SELECTIONS[k] = selection
        _keep_newest(_SELECTIONS, k)


def selection_for(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> Selection | None:
    """The selection remembered for these samples and settings, if any (calibrate() checks it again)."""
    if opts.select_k is None:
        return None
    with _LOCK:
        return _SELECTIONS.get(_selection_key(ds, robot, opts))


def get(ds: Dataset, robot: RobotModel, opts: CalibrationOptions, progress: Progress | None = None,
        timeout: float | None = None) -> tuple[ModelChoice, bool]:
    """(the model choice, whether it was already known). Computes it here, with ``progress``, unless it is known
    or another thread is computing it (then waits for that one). Raises what choose_model raised (a failed
    computation is not kept)."""
    while True:
        k, fut, mine = _claim(ds, robot, opts, wait=True)
        if mine:
            return _compute(k, fut, ds, robot, opts, progress), False
        try:
            return fut.result(timeout), True
        except Superseded:  # it stopped before it saw this caller wait: compute it here
            continue


def prefetch(ds: Dataset, robot: RobotModel, opts: CalibrationOptions, owner: str = "") -> bool:
    """Start computing the choice in a background thread, unless it is known or being computed (False). A caller
    of :func:`get` meanwhile waits for it; a failure is not kept (the next :func:`get` computes it again).

    Only the newest prefetch of an ``owner`` (a wizard session) keeps running: an older one of the same owner that
    no caller waits for stops at its next candidate (:class:`Superseded`), so that editing the data (each
    exclusion is a new data set) does not pile up computations on the cores."""
    k, fut, mine = _claim(ds, robot, opts)
    with _LOCK:
        _NEWEST_PREFETCH[owner] = k
        while len(_NEWEST_PREFETCH) > 4 * _SIZE:  # owners of sessions long gone
            del _NEWEST_PREFETCH[next(iter(_NEWEST_PREFETCH))]
    if not mine:
        return False

    def superseded(done: int, total: int, label: str) -> None:
        with _LOCK:
            stop = _NEWEST_PREFETCH.get(owner) != k and k not in _WAITED
        if stop:
            raise Superseded(k)

    def work() -> None:
        with contextlib.suppress(Exception):  # kept in the future for a waiting caller; the next get() retries
            _compute(k, fut, ds, robot, opts, superseded)

    threading.Thread(target=work, name="robocal-model-choice", daemon=True).start()
    return True


def _claim(ds: Dataset, robot: RobotModel, opts: CalibrationOptions,
           wait: bool = False) -> tuple[str, Future[ModelChoice], bool]:
    """(key, its future, whether the caller must compute it): registered under the lock, so that two callers never
    both compute one choice. ``wait``: the caller will wait for a computation in flight (it must not stop)."""
    k = key(ds, robot, opts)
    with _LOCK:
        fut = _FUTURES.get(k)
        mine = fut is None or (fut.done() and fut.exception() is not None)
        if mine:
            fut = Future()
            fut.set_running_or_notify_cancel()
            _FUTURES[k] = fut
        elif wait and not fut.done():
            _WAITED.add(k)
        _keep_newest(_FUTURES, k)
    assert fut is not None
    return k, fut, mine


def _keep_newest(cache: OrderedDict[str, Any], k: str) -> None:
    """Mark ``k`` as the newest entry and drop the oldest beyond _SIZE (call under _LOCK)."""
    cache.move_to_end(k)
    while len(cache) > _SIZE:
        cache.popitem(last=False)


def _compute(k: str, fut: Future[ModelChoice], ds: Dataset, robot: RobotModel, opts: CalibrationOptions,
             progress: Progress | None) -> ModelChoice:
    try:
        choice = choose_model(training_split(ds, opts), robot, opts, progress)
    except BaseException as exc:
        with _LOCK:
            if _FUTURES.get(k) is fut:
                del _FUTURES[k]
            _WAITED.discard(k)
        fut.set_exception(exc)
        raise
    with _LOCK:
        _WAITED.discard(k)
    fut.set_result(choice)
    return choice


def clear() -> None:
    """Forget every cached choice (tests)."""
    with _LOCK:
        _FUTURES.clear()
        _SELECTIONS.clear()
        _WAITED.clear()
        _NEWEST_PREFETCH.clear()
