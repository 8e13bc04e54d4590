"""The model choice (anchors, drift, kinematic subset by cross-validation) computed once per data set and settings,
in the background, and shared by the selection preview and every calibration run.

``robocal.calibrate.choose_model`` is deterministic for a given training split and options, and it is the slow
part of a run with automatic choices. The calibrate page asks for it as soon as it is drawn (``prefetch``), so by
the time the operator clicks "Run" it is usually ready; a run started earlier waits for the same computation. The
capture and selection pages prefetch too, once there are enough samples.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from robocal.calibrate import CalibrationOptions, ModelChoice, choose_model, split_indices
from robocal.data import Dataset
from robocal.kinematics import RobotModel

_EXEC = ThreadPoolExecutor(max_workers=1, thread_name_prefix="robocal-model-choice")
_FUTURES: OrderedDict[str, Future[ModelChoice]] = OrderedDict()
_LOCK = threading.Lock()
_SIZE = 8


def key(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> str:
    """Identity of a model choice: the samples, the nominal robot and the options choose_model depends on."""
    h = hashlib.sha1(usedforsecurity=False)
    for a in (ds.q_deg, ds.L_mm, ds.D_mm, ds.order, ds.row):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update("\0".join(map(str, ds.plane.tolist())).encode())
    h.update(robot.params.tobytes())
    relevant = replace(opts, method="lm", select_k=None, index="O6", selector="exchange", solver_options={})
    h.update(repr(relevant).encode())
    return h.hexdigest()


def _compute(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> ModelChoice:
    train_idx, _ = split_indices(ds, opts.test_fraction, opts.seed, opts.per_plane)
    return choose_model(ds.subset(train_idx), robot, opts)


def future(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> Future[ModelChoice]:
    """The (running or finished) computation of this model choice; a failed one is retried."""
    k = key(ds, robot, opts)
    with _LOCK:
        fut = _FUTURES.get(k)
        if fut is None or (fut.done() and fut.exception() is not None):
            fut = _EXEC.submit(_compute, ds, robot, opts)
            _FUTURES[k] = fut
        _FUTURES.move_to_end(k)
        while len(_FUTURES) > _SIZE:
            _FUTURES.popitem(last=False)
        return fut


def prefetch(ds: Dataset, robot: RobotModel, opts: CalibrationOptions) -> None:
    """Start computing the model choice in the background (no-op when known or running); queued prefetches for
    other settings (the operator changed them since) are dropped. Never raises."""
    try:
        k = key(ds, robot, opts)
        with _LOCK:
            for other in [o for o, f in _FUTURES.items() if o != k and not f.running() and not f.done()]:
                if _FUTURES[other].cancel():
                    del _FUTURES[other]
        future(ds, robot, opts)
    except (ValueError, RuntimeError):
        pass


def get(ds: Dataset, robot: RobotModel, opts: CalibrationOptions, timeout: float | None = None) -> ModelChoice:
    """The model choice (waits for it); raises what choose_model raised."""
    return future(ds, robot, opts).result(timeout)
