"""The calibration problem: named, packed parameters and weighted residual blocks with an analytic Jacobian.

One state object, :class:`CalibrationProblem`, built in layers (each a class in its own module, each adding one
concept to the one below it):

- :mod:`~robocal.problem.config`: :class:`ProblemConfig` (noise levels, priors, bounds, anchors, drift, tilts) and
  :class:`SetupState`;
- :mod:`~robocal.problem.layout`: the parameter layout (names, units, block starts, free mask, bounds, prior σ), the
  row layout of the blocks, and the charts from set-up parameters to geometry (plane normals, tracker base);
- :mod:`~robocal.problem.noisemodel`: joint gains, per-sample covariance, row σ and the conditional whitening;
- :mod:`~robocal.problem.blocks`: the residual blocks (cable, plane, tracker point, priors) and their Jacobian;
- :mod:`~robocal.problem.copies`: the ``with_*`` copies and ``sample_subset``;
- :mod:`~robocal.problem.core`: the constructor (with the set-up start) and the mapping of a solution onto other
  samples (``for_data``, ``transfer``, ``transfer_by_name``);
- :mod:`~robocal.problem.initial`: the closed-form anchor and plane fits; :mod:`~robocal.problem.fkcache`: the
  per-thread FK cache.
"""

from .config import SHARED, ProblemConfig, SetupState
from .core import CalibrationProblem
from .fkcache import _FK
from .initial import fit_anchor_linear, fit_plane_svd
from .layout import BoolArray, FloatArray

__all__ = ["SHARED", "BoolArray", "CalibrationProblem", "FloatArray", "ProblemConfig", "SetupState", "_FK",
           "fit_anchor_linear", "fit_plane_svd"]
