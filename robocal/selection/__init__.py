"""Measurement configuration selection (MCS, paper Sec. III.A): pick k of N candidate configurations.

Input is a per-configuration Jacobian stack ``J`` (N, r, p): N candidate configurations, r residual rows per
configuration (e.g. 2: cable length and plane constraint), p identifiable parameters, already column-scaled by
the caller (:func:`robocal.observability.scale_columns`). A subset S is scored by an observability index
(:mod:`robocal.observability`, "O1".."O6") of the stacked rows ``J[S].reshape(-1, p)`` with N = k
configurations; equivalently from the information matrix M(S) = Σ_{i∈S} J_iᵀJ_i, whose eigenvalues are σ_i².

Two optimisers: :func:`select_de`, the paper's differential evolution over a random-key encoding, and
:func:`select_exchange`, a greedy build followed by Fedorov exchange scored by rank-r Woodbury updates (each
module's docstring describes its method).

Groups ("per plane" selection): ``groups`` (N,) labels and ``k_per_group`` {label: k_g} choose k_g
configurations within each group (labels missing from ``k_per_group`` get 0; the k_g must sum to k). Without
``k_per_group``, k is split as evenly as the group sizes allow (earlier labels — in order of first appearance —
get the remainder). With ``pooled=True`` (default) the groups are optimised jointly: the index is that of the
pooled rows of all groups (exchange swaps stay within a group). With ``pooled=False`` each group is selected
independently on its own rows (each needs k_g·r ≥ p); the result's ``value`` is then the pooled index of the
union and ``per_group`` holds the per-group results (``history`` is empty).

The reported ``value`` is always the exact index (SVD of the stacked rows); internal scores use M
(:func:`robocal.selection.core._scores_from_info`).

Where things are:

* :mod:`.result` — :class:`SelectionResult` (what every selection returns).
* :mod:`.core` — the shared core: validation, the group plan, the prepared problem (candidate rows and their
  information matrices), index evaluation from M, :func:`subset_index`, :func:`predicted_parameter_std`.
* :mod:`.algebra` — the matrix algebra both optimisers use: blocked products below OpenBLAS's threading
  threshold, small batched r×r inverses, the rank-r gains of adding a configuration, the greedy build's
  regularised inverse.
* :mod:`.swaps` — the rank-2r gains of all (chosen, candidate) swaps at once.
* :mod:`.exchange` — greedy build + Fedorov exchange: :func:`select_exchange`.
* :mod:`.de` — differential evolution over random keys: :func:`select_de`.
* :mod:`.curves` — index vs k: :func:`index_curve` (best subset per k), :func:`greedy_curve` (one greedy build).
"""

from __future__ import annotations

from .algebra import FRESH_AFTER as FRESH_AFTER
from .algebra import _blas_single_threaded as _blas_single_threaded
from .algebra import _gemm as _gemm
from .core import _prepare as _prepare
from .core import predicted_parameter_std, subset_index
from .curves import greedy_curve, index_curve
from .de import select_de
from .exchange import SHORTLIST_MIN as SHORTLIST_MIN
from .exchange import SHORTLIST_PER_CHOSEN as SHORTLIST_PER_CHOSEN
from .exchange import _greedy as _greedy
from .exchange import _top as _top
from .exchange import select_exchange
from .result import FloatArray as FloatArray
from .result import IntArray as IntArray
from .result import SelectionResult
from .swaps import _swap_gains as _swap_gains

__all__ = [
    "SelectionResult",
    "greedy_curve",
    "index_curve",
    "predicted_parameter_std",
    "select_de",
    "select_exchange",
    "subset_index",
]
