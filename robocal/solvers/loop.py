"""The iteration loop every solver runs in, and the one place a :class:`SolverResult` is built.

A solver's body is

    loop.push(x, cost)                       # iteration 0: the start point
    for _ in loop.iterations():              # 1..max_iter, ends early once the run is stopped
        ...one iteration...
        loop.push(x_new, cost_new, step, **extra)
        if converged:
            loop.stop(STATUS_CONVERGED_COST, "why")

``push`` records the iterate (history, timing, block RMS) and calls the callback; a callback returning True stops
the run (status -1, "stopped by callback"). The first ``stop`` wins, so a callback stop is not overwritten by a
convergence test of the same iteration. Without a stop the status is 0, "reached max_iter=N". The result is the
last pushed iterate.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..problem import CalibrationProblem
from .base import STATUS_MAX_ITER, STATUS_STOPPED, Callback, IterationRecord, SolverResult, StopWatch
from .common import ScaledView
from .options import SolverOptions

FloatArray = NDArray[np.float64]


class IterationLoop:
    """History, callback, stop requests and timing of one solver run."""

    def __init__(self, problem: CalibrationProblem, method: str, max_iter: int, callback: Callback | None,
                 block_rms: bool = True) -> None:
        self.problem = problem
        self.block_rms = block_rms
        self.method = method
        self.max_iter = int(max_iter)
        self.callback = callback
        self.watch = StopWatch()
        self.history: list[IterationRecord] = []
        self.status = STATUS_MAX_ITER
        self.message = f"reached max_iter={self.max_iter}"
        self.done = False
        self._x: FloatArray | None = None

    def iterations(self) -> Iterator[int]:
        """1..max_iter; stops as soon as the run is stopped (callback or :meth:`stop`)."""
        for k in range(1, self.max_iter + 1):
            if self.done:
                return
            yield k

    def push(self, x: FloatArray, cost: float, step: float = 0.0, **extra: float) -> bool:
        """Record the iterate ``x`` (full parameter vector) as the next history entry and call the callback;
        True when the run is stopped."""
        rec = IterationRecord(nit=len(self.history), cost=float(cost), block_rms=self.problem.block_rms(x) if self.block_rms else {},
                              step=float(step), time_s=self.watch(), extra={k: float(v) for k, v in extra.items()})
        self.history.append(rec)
        self._x = np.array(x, dtype=float)
        if self.callback is not None and self.callback(rec):
            self.stop(STATUS_STOPPED, "stopped by callback")
        return self.done

    def stop(self, status: int, message: str) -> None:
        """End the run with ``status``/``message`` (ignored when it has already been stopped)."""
        if not self.done:
            self.status, self.message, self.done = status, message, True

    def result(self, nfev: int) -> SolverResult:
        """The run's result: the last pushed iterate, ``nit = len(history) − 1``."""
        if self._x is None:
            raise RuntimeError(f"{self.method}: no iterate was recorded")
        return SolverResult(x=self._x, status=self.status, message=self.message, nit=len(self.history) - 1,
                            nfev=int(nfev), cost=self.history[-1].cost, history=tuple(self.history),
                            time_s=self.watch(), method=self.method)


O = TypeVar("O", bound=SolverOptions)


def start_point(problem: CalibrationProblem, x0: FloatArray | None) -> FloatArray:
    """The start (n_params,): ``x0`` (default ``problem.x0``) with the free parameters projected onto the box."""
    x = np.array(problem.x0 if x0 is None else x0, dtype=float)
    if x.shape != (problem.n_params,):
        raise ValueError(f"x0 must have shape ({problem.n_params},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x0 must be finite")
    free = problem.free
    x[free] = np.clip(x[free], problem.lower[free], problem.upper[free])
    return x


@dataclass(frozen=True)
class Solver(Generic[O]):
    """A solver of the registry: ``solve(problem, x0=None, *, callback=None, **options) -> SolverResult``.

    Parses ``options`` into the solver's frozen ``options`` dataclass (unknown key or invalid value:
    ValueError '<name>: ...'), builds the scaled view of the free parameters at the start point and the
    :class:`IterationLoop`, runs ``body`` and returns the loop's result. ``inspect.signature`` lists the options
    with their defaults.
    """

    name: str
    options: type[O]
    body: Callable[[ScaledView, O, IterationLoop], None]
    # the problem as this solver needs it (AMPC: each row weighted by its own σ); the result's x is valid for both
    prepare: Callable[[CalibrationProblem], CalibrationProblem] | None = None

    def __call__(self, problem: CalibrationProblem, x0: FloatArray | None = None, *,
                 callback: Callback | None = None, **options: Any) -> SolverResult:
        opts = self.options.parse(self.name, options)
        if self.prepare is not None:
            problem = self.prepare(problem)
        try:
            x_start = start_point(problem, x0)
        except ValueError as exc:
            raise ValueError(f"{self.name}: {exc}") from None
        view = ScaledView(problem, x_start, loss=opts.loss, f_scale=opts.f_scale)
        loop = IterationLoop(problem, self.name, opts.max_iter, callback, block_rms=opts.block_rms)
        self.body(view, opts, loop)
        return loop.result(view.nfev)

    @property
    def __signature__(self) -> inspect.Signature:
        P = inspect.Parameter
        params = [P("problem", P.POSITIONAL_OR_KEYWORD), P("x0", P.POSITIONAL_OR_KEYWORD, default=None),
                  P("callback", P.KEYWORD_ONLY, default=None)]
        defaults = self.options()
        params += [P(name, P.KEYWORD_ONLY, default=getattr(defaults, name)) for name in self.options.names()]
        return inspect.Signature(params)
