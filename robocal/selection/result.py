"""What a selection returns: :class:`SelectionResult`, and the array aliases of the selection package."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of a configuration selection.

    ``indices`` (k,) sorted configuration indices into J's first axis; ``value`` the exact index of their
    stacked rows; ``index`` its name; ``method`` "de" or "exchange"; ``history`` the best value per DE
    generation, or per exchange iteration (entry 0 = after the greedy build); ``n_evaluations`` the number of
    subsets (or swaps) scored; ``time_s`` wall time. ``per_group`` (only with ``pooled=False``): label → the
    group's own result.
    """

    indices: IntArray
    value: float
    index: str
    method: str
    history: tuple[float, ...]
    n_evaluations: int
    time_s: float
    per_group: dict[Any, SelectionResult] = field(default_factory=dict)
