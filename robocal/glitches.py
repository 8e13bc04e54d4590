"""Gross glitches of a fit: standardised cable residuals, the ``--exclude-outliers`` loop and the data-issue rows.

A glitch is a sample whose standardised cable residual lies beyond ``glitch_sigma`` robust σ of the samples the fit
kept (:func:`robocal.metrics.within_robust`); with ``exclude_outliers`` its cable reading is left out and the fit
redone, until no new one is flagged or the cap is reached.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .estimate import Fit
from .metrics import robust_deviation
from .problem import CalibrationProblem

FloatArray = NDArray[np.float64]


def cable_z(prob: CalibrationProblem, x: FloatArray, data: Dataset) -> FloatArray:
    """Standardised cable residuals of ``data`` under the fitted model (own samples or others)."""
    other, y = prob.for_data(data, x)
    return other.cable_z(y)


def cable_residual(prob: CalibrationProblem, x: FloatArray, data: Dataset) -> FloatArray:
    return prob.sample_residuals(x, data)[0] if len(data) else np.zeros(0)


def exclude_glitches(f: Fit, data: Dataset, max_excluded: float, glitch_sigma: float,
                     refit: Callable[[NDArray[np.bool_], Fit], Fit]) -> tuple[NDArray[np.bool_], dict[str, Any], Fit]:
    """Leave out the training samples flagged as glitches (beyond ``glitch_sigma`` robust σ) and refit with
    ``refit(excluded, fit)``, until no new one is flagged or the cap (``max_excluded`` of the samples) is reached;
    the worst go first when the cap binds."""
    cap = int(np.floor(max_excluded * len(data)))
    excluded = np.zeros(len(data), dtype=bool)
    rounds = 0
    capped = False
    for rounds in range(1, 11):  # noqa: B007 - the count is reported
        z = cable_z(f.problem, f.result.x, data)
        dev = robust_deviation(z, z[~excluded])
        new = (dev > glitch_sigma) & ~excluded
        if not new.any():
            break
        room = cap - int(excluded.sum())
        if new.sum() > room:
            capped = True
            worst = np.flatnonzero(new)[np.argsort(-dev[new])][: max(room, 0)]
            new = np.zeros_like(new)
            new[worst] = True
        if not new.any():
            break
        excluded |= new
        f = refit(excluded, f)
        if capped:
            break
    info: dict[str, Any] = {
        "rounds": rounds, "excluded": int(excluded.sum()), "cap": cap, "cap_fraction": max_excluded,
        "cap_reached": capped,
        "rule": f"the cable readings of the training samples beyond {glitch_sigma:g} robust σ of the standardised "
                "cable residual are left out (their dial readings stay) and the fit redone until no new one is flagged",
    }
    if capped:
        info["message"] = (f"more samples look like gross glitches than the cap allows ({cap} = "
                           f"{max_excluded:.0%} of {len(data)}): only the {cap} worst were excluded. So many bad "
                           "readings usually mean a set-up problem (anchor moved, wrong plane labels, wrong units), "
                           "not glitches: check the set-up before trusting this calibration")
    return excluded, info, f


def glitch_issues(ds: Dataset, z: FloatArray, rc: FloatArray, flagged: NDArray[np.bool_],
                   excluded: NDArray[np.bool_], part: str) -> list[dict[str, Any]]:
    """data_issues entries for the flagged samples of one part (train or test)."""
    out: list[dict[str, Any]] = []
    for i in np.flatnonzero(flagged):
        ex = bool(excluded[i])
        d: dict[str, Any] = {
            "row": int(ds.row[i]), "line": int(ds.line[i]), "column": "L",
            "message": (f"cable residual {rc[i]:+.3f} mm = {abs(z[i]):.1f} robust σ off the fitted model ({part} sample): a gross reading "
                        "error — cable snag or slack, a mistyped value, or the tool not settled on the plane; "
                        + ("excluded from the fit" if ex else "down-weighted by the robust fit; exclude it "
                           "(--exclude-outliers) or re-measure the pose")),
            "excluded": ex, "kind": "glitch", "residual_mm": float(rc[i]), "sigma_units": float(abs(z[i])), "part": part,
            "plane": str(ds.plane[i]), "q_deg": [float(v) for v in ds.q_deg[i]],
        }
        if ds.sheet[i]:
            d["sheet"] = str(ds.sheet[i])
        out.append(d)
    return out
