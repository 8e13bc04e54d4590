"""What a problem is configured with: :class:`ProblemConfig` (noise levels, priors, bounds, anchor grouping, drift
order, tilts) and the readable set-up part of a solution, :class:`SetupState`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

SHARED = "shared"  # the anchor group name when every plane shares one anchor


@dataclass(frozen=True)
class ProblemConfig:
    """Modelling choices (documented defaults).

    σ_L, σ_D: stated sensor noise (mm), the floor of the estimated variance components; σ_q: repeatability per
    joint (deg). Priors toward nominal: σ 2 mm on lengths, 0.5° on
    angles (a manufacturing tolerance: weak against good data, decisive where the data say nothing). Plausibility bounds |Δa|, |Δd| ≤ 5 mm, |Δα|, |Δθ| ≤ 2° are hard box bounds for every solver.
    """

    anchor: str = "per-plane"  # "shared" | "per-plane"
    sigma_L_mm: float = 0.02
    sigma_D_mm: float = 0.005
    prior_len_mm: float = 2.0
    prior_ang_deg: float = 0.5
    bound_len_mm: float = 5.0
    bound_ang_deg: float = 2.0
    use_plane: bool = True
    drift_order: int = 0
    sigma_drift_mm: float = 1.0
    sigma_P_mm: float = 0.05  # 3D point (laser tracker) noise per coordinate
    sigma_q_deg: float | tuple[float, ...] = 0.001  # robot repeatability per joint (deg), one value or six
    # None: the 24 DH parameters and the tilts β of the parallel joint pairs (identifiability decides later); 24
    # values: those DH parameters, every β fixed (standard DH); 30 values: KIN_NAMES order
    dh_free: tuple[bool, ...] | None = None
    auto_weights: bool = True  # variance components (σ_L, σ_D, σ_q scale) estimated on the final fit
    tilts: bool = True  # Hayati's β at the parallel joint pairs (False: the paper's standard DH, 24 parameters)
    # prior σ of a tilt (deg): its own, not the DH angles' (the empirical-Bayes spread of the DH deviations says
    # nothing about how far a real pair is from parallel, and shrank a true 0.2° tilt by a quarter)
    prior_tilt_deg: float = 0.5

    def __post_init__(self) -> None:
        if self.anchor not in ("shared", "per-plane"):
            raise ValueError(f"anchor must be 'shared' or 'per-plane', got {self.anchor!r}")
        for name in ("sigma_L_mm", "sigma_D_mm", "prior_len_mm", "prior_ang_deg", "bound_len_mm", "bound_ang_deg",
                     "prior_tilt_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        sq = self.sigma_q_deg
        vals = (float(sq),) * 6 if isinstance(sq, (int, float)) else tuple(float(v) for v in sq)
        if len(vals) != 6 or not all(np.isfinite(v) and v >= 0 for v in vals):
            raise ValueError(f"sigma_q_deg must be one value or six values >= 0 (deg), got {sq!r}")
        object.__setattr__(self, "sigma_q_deg", vals)
        if self.drift_order < 0 or self.drift_order > 8:
            raise ValueError(f"drift_order must be between 0 and 8, got {self.drift_order}")


@dataclass(frozen=True)
class SetupState:
    """The sensor set-up part of a solution, readable by humans."""

    anchors: tuple[dict[str, Any], ...]
    planes: tuple[dict[str, Any], ...]
    drift: dict[str, list[float]] = field(default_factory=dict)
    base: dict[str, Any] | None = None  # tracker-frame base transform when 3D points were measured
