"""Pose planning before measuring: which k of N candidate poses to measure, and how well they will determine
the parameters (predicted standard deviations), from joint angles and the nominal model only.

Unknown before measuring: the drawstring anchor and the planes. We assume the anchor ``anchor_drop_mm``
below the centroid of each plane's candidate TCPs (a sensor on the floor or table under the work patch) and
planes through the candidate TCPs; the choice depends only weakly on these guesses.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .data import Dataset
from .kinematics import RobotModel, fk_jacobian
from .observability import all_indices
from .problem import CalibrationProblem, ProblemConfig
from .selection import index_curve, predicted_parameter_std, select_de, select_exchange
from .selection_bridge import configuration_jacobian

MAX_BYTES = 20_000_000


def read_candidates(path: Path) -> Dataset:
    """Candidate poses: q1..q6 (deg) and optionally plane, read and validated like a measurement file.

    :func:`robocal.io.load_candidates` (L and D not needed; invalid rows excluded with issues; at most MAX_BYTES).
    Raises :class:`robocal.io.DataFormatError` (a ValueError naming the file, line and column).
    """
    from .io import load_candidates

    return load_candidates(path, max_bytes=MAX_BYTES)


def synthetic_readings(cands: Dataset, robot: RobotModel, anchor_drop_mm: float = 600.0) -> Dataset:
    """Cable lengths to a guessed anchor and zero dial readings, so the problem's Jacobian can be formed."""
    p, _, _, _ = fk_jacobian(robot, cands.q_deg)
    L = np.zeros(len(cands))
    for pl in cands.planes:
        sel = cands.plane == pl
        anchor = p[sel].mean(axis=0) - [0.0, 0.0, anchor_drop_mm]
        L[sel] = np.linalg.norm(p[sel] - anchor, axis=1)
    return Dataset(cands.q_deg, L, np.zeros(len(cands)), cands.plane, cands.order, cands.row, cands.sheet,
                   source=cands.source)


def plan_selection(path: Path, robot: RobotModel, k: int, index: str = "O6", method: str = "exchange",
                   seed: int = 0, per_plane: bool = True, config: ProblemConfig | None = None) -> dict[str, Any]:
    """Which candidate rows to measure; ``k`` per plane (or in total with per_plane=False)."""
    cands = read_candidates(path)
    data = synthetic_readings(cands, robot)
    cfg = config or ProblemConfig(anchor="per-plane")
    pb = CalibrationProblem(data, robot, cfg)
    J, names = configuration_jacobian(data, robot, cfg, "identifiable", pb.x0)
    groups = data.plane.astype(str)
    kpg = {pl: min(k, int(np.sum(groups == pl))) for pl in data.planes} if per_plane else None
    kk = sum(kpg.values()) if kpg else k
    g = groups if per_plane else None
    if method == "exchange":
        sel = select_exchange(J, kk, index, groups=g, k_per_group=kpg)
    else:
        sel = select_de(J, kk, index, seed=seed, groups=g, k_per_group=kpg)
    idx = np.asarray(sel.indices)
    # unscaled Jacobian of the same columns for standard deviations in natural units
    Jraw = pb.sample_jacobian(pb.x0)[:, :, [pb.names.index(n) for n in names]]
    std = predicted_parameter_std(Jraw, idx, 1.0)
    ks = sorted({max(1, int(v)) for v in np.linspace(max(2, len(names) // J.shape[1] + 1), J.shape[0], 8)})
    curve_k, curve_v = index_curve(J, ks, index, "exchange")
    N, r, p = J.shape
    return {
        "n_candidates": int(N),
        "selected_rows": [int(v) for v in data.row[idx]],
        "selected_planes": [str(v) for v in data.plane[idx]],
        "index": sel.index,
        "method": sel.method,
        "value": float(sel.value),
        "observability": all_indices(J[idx].reshape(idx.size * r, p), int(idx.size)),
        "predicted_std": {n: float(s) for n, s in zip(names, std, strict=True)},
        "predicted_std_units": {n: pb.units[pb.names.index(n)] for n in names},
        "curve": {"k": [int(v) for v in curve_k], "value": [float(v) for v in curve_v]},
        "assumptions": f"sensor noise σ_L={cfg.sigma_L_mm} mm, σ_D={cfg.sigma_D_mm} mm; anchor 600 mm below each "
                       "plane's candidate TCPs; planes through the candidate TCPs",
    }
