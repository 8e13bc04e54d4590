"""MCS on a calibration problem: the per-configuration Jacobian of the chosen model, then selection."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .identifiability import analyse
from .kinematics import RobotModel
from .metrics import robust_sigma
from .observability import all_indices, scale_columns
from .problem import CalibrationProblem, ProblemConfig
from .selection import select_de, select_exchange

FloatArray = NDArray[np.float64]


def configuration_jacobian(data: Dataset, robot: RobotModel, cfg: ProblemConfig, kinematics: str,
                           x: FloatArray | None = None) -> tuple[FloatArray, list[str]]:
    """Column-scaled (N, r, p) Jacobian of the parameters the chosen model estimates, and their names.

    ``kinematics='nominal'`` selects for the set-up parameters only; otherwise the identifiable (or strongly
    identifiable) set at the nominal model.
    """
    from .estimate import setup_only

    pb = CalibrationProblem(data, robot, cfg)
    x = pb.x0 if x is None else x
    if kinematics == "nominal":
        prob = setup_only(pb)
        free = prob.free
    else:
        rep = analyse(pb, x)
        free = rep.free.copy()
        if kinematics == "strong":
            for v in rep.weak:
                free[pb.names.index(v.name)] = False
    Js, _ = scale_columns(pb.sample_jacobian(x)[:, :, free])  # unit-norm columns over all configurations
    return Js, [pb.names[i] for i in np.flatnonzero(free)]


def select_configurations(train: Dataset, robot: RobotModel, cfg: ProblemConfig, kinematics: str, k: int,
                          index: str = "O6", selector: str = "exchange", seed: int = 0,
                          per_plane: bool = True) -> dict[str, Any]:
    """Pick k configurations per plane (or k in total) maximising ``index``; indices into ``train``."""
    from .estimate import fit

    f = fit(train, robot, cfg, "nominal")  # set-up solution: where the Jacobian is evaluated
    # gross glitches are no candidates: the most informative poses are the extreme ones, and a glitch there
    # would weigh most (they stay flagged in data_issues either way)
    rc, _ = f.setup_problem.predict(f.setup_result.x)
    sigma = robust_sigma(rc)
    clean = np.abs(rc - np.median(rc)) <= 5.0 * max(sigma, 1e-9)
    pool = np.flatnonzero(clean)
    J_all, names = configuration_jacobian(train, robot, cfg, kinematics, f.setup_result.x)
    J = J_all[pool]
    train_all, train = train, train.subset(pool)
    groups = train.plane.astype(str)
    kpg = {pl: min(k, int(np.sum(groups == pl))) for pl in train.planes} if per_plane else None
    kk = sum(kpg.values()) if kpg else k
    if selector == "exchange":
        sel = select_exchange(J, kk, index, groups=groups if per_plane else None, k_per_group=kpg)
    elif selector == "de":
        sel = select_de(J, kk, index, seed=seed, groups=groups if per_plane else None, k_per_group=kpg)
    else:
        raise ValueError(f"selector must be 'exchange' or 'de', got {selector!r}")
    N, r, p = J.shape
    idx = np.asarray(sel.indices, dtype=np.int64)
    return {
        "indices": pool[idx],
        "excluded_as_glitches": [int(v) for v in train_all.row[~clean]],
        "observability": {
            "index": sel.index,
            "value": float(sel.value),
            "method": sel.method,
            "time_s": float(sel.time_s),
            "history": [float(v) for v in sel.history],
            "parameters": names,
            "all_candidates": all_indices(J.reshape(N * r, p), N),
            "selected": all_indices(J[idx].reshape(idx.size * r, p), int(idx.size)),
        },
    }
