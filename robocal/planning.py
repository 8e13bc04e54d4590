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
from .mcs import select
from .problem import CalibrationProblem, ProblemConfig
from .selection import predicted_parameter_std

MAX_CANDIDATES = 10_000  # what selection handles in ≤ 2 s and ≤ 300 MB (benchmarks/bench_planning.py)
MAX_BYTES = 20_000_000


def read_candidates(path: Path) -> Dataset:
    """Candidate poses: q1..q6 (deg) and optionally plane, read and validated like a measurement file.

    :func:`robocal.io.load_candidates` (L and D not needed; invalid rows excluded with issues; at most MAX_BYTES).
    Raises :class:`robocal.io.DataFormatError` (a ValueError naming the file, line and column).
    """
    from .io import load_candidates

    cands = load_candidates(path, max_bytes=MAX_BYTES)
    if len(cands) > MAX_CANDIDATES:
        raise ValueError(f"{Path(path).name}: {len(cands)} candidate poses; at most {MAX_CANDIDATES} are planned at a "
                         "time (selection time and memory grow with the count): split the file by plane or region")
    return cands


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
                   seed: int = 0, per_plane: bool = True, config: ProblemConfig | None = None,
                   curve_points: int = 4) -> dict[str, Any]:
    """Which candidate rows to measure; ``k`` per plane (or in total with per_plane=False)."""
    cands = read_candidates(path)
    data = synthetic_readings(cands, robot)
    cfg = config or ProblemConfig(anchor="per-plane")
    n_pl = len(data.planes) if per_plane else 1
    smallest = min(int(np.sum(data.plane == p)) for p in data.planes) if per_plane else len(data)
    ks = sorted({int(round(v)) for v in np.geomspace(max(2, k // 4), max(k, min(smallest, 2 * k)), curve_points)})
    sel = select(data, robot, cfg, "identifiable", k, index=index, selector=method, seed=seed, per_plane=per_plane,
                 at_initial_point=True, screen=False, curve_k=[kp for kp in ks if kp <= smallest])
    idx = sel.indices
    # parameter standard deviations in natural units from the noise-weighted (unscaled) rows of the chosen poses
    names = sel.names
    std = predicted_parameter_std(sel.J_raw, sel.chosen_in_pool, 1.0)
    pb = CalibrationProblem(data, robot, cfg)
    curve_k, curve_v = sel.curve or ([], [])
    return {
        "n_candidates": int(len(data)),
        "selected_rows": [int(v) for v in data.row[idx]],
        "selected_planes": [str(v) for v in data.plane[idx]],
        "index": sel.result.index,
        "method": sel.result.method,
        "value": float(sel.result.value),
        "observability": sel.observability()["selected"],
        "predicted_std": {n: float(v) for n, v in zip(names, std, strict=True)},
        "predicted_std_units": {n: pb.units[pb.names.index(n)] for n in names},
        "curve": {"k": [int(v) * n_pl for v in curve_k], "value": [float(v) for v in curve_v],
                  "k_per_plane": [int(v) for v in curve_k]},
        "assumptions": f"stated sensor noise: cable {cfg.sigma_L_mm} mm, dial {cfg.sigma_D_mm} mm, repeatability "
                       f"{cfg.sigma_q_deg[0] if isinstance(cfg.sigma_q_deg, tuple) else cfg.sigma_q_deg}° per joint; "
                       "anchor 600 mm below each plane's candidate TCPs; planes through the candidate TCPs",
    }
