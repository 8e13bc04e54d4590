"""The one interface every solver shares, and its SciPy-style result.

A solver is a callable ``solve(problem, x0=None, *, callback=None, **options) -> SolverResult``
(:class:`robocal.solvers.loop.Solver`: the options become the solver's frozen dataclass, see
robocal.solvers.options; the body runs in the shared :class:`robocal.solvers.loop.IterationLoop`, which also
builds the result). ``problem`` is a :class:`robocal.problem.CalibrationProblem`; solvers work on its free,
scaled parameter vector and never see units. Non-convergence is a status, never an exception; invalid options
are a ValueError.

History: one :class:`IterationRecord` per iteration (iteration 0 = the start point), so a live plot, the
Rerun recorder and the benchmark all read the same thing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# status codes (SciPy-like): > 0 converged, 0 iteration/evaluation limit, < 0 failed or stopped
STATUS_CONVERGED_COST = 1
STATUS_CONVERGED_STEP = 2
STATUS_CONVERGED_GRAD = 3
STATUS_MAX_ITER = 0
STATUS_STOPPED = -1
STATUS_FAILED = -2


@dataclass(frozen=True)
class IterationRecord:
    """One solver iteration.

    ``cost`` = 0.5·Σ r² of the weighted residual (incl. prior); ``block_rms`` maps a residual block name
    (``cable``, ``plane``, ``point``) to its unweighted RMS in mm; ``step`` is the norm of the scaled step;
    ``extra`` holds solver-specific values (damping μ, ADMM multipliers, swarm best, ...); ``phase`` says which
step of the pipeline the solve belongs to.
    """

    nit: int
    cost: float
    block_rms: dict[str, float]
    step: float
    time_s: float
    extra: dict[str, float] = field(default_factory=dict)
    phase: str = ""  # pipeline phase ("setup", "weights", "solve"); set by robocal.estimate.Tracker

    def to_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase,
            "nit": self.nit,
            "cost": self.cost,
            "block_rms": dict(self.block_rms),
            "step": self.step,
            "time_s": self.time_s,
            "extra": dict(self.extra),
        }


# Return True from a callback to ask the solver to stop (status STATUS_STOPPED).
Callback = Callable[[IterationRecord], bool | None]


@dataclass(frozen=True)
class SolverResult:
    """SciPy-style result. ``x`` is the full parameter vector (natural units: deg, mm) of the problem."""

    x: FloatArray
    status: int
    message: str
    nit: int
    nfev: int
    cost: float
    history: tuple[IterationRecord, ...]
    time_s: float
    method: str
    success: bool = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "success", self.status > 0)


class StopWatch:
    """Tiny helper so all solvers time the same way."""

    def __init__(self) -> None:
        import time

        self._t = time.perf_counter
        self.t0 = self._t()

    def __call__(self) -> float:
        return float(self._t() - self.t0)
