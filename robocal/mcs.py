"""Measurement configuration selection (MCS) on a calibration model: the one path every caller takes.

:func:`select` — used by :func:`robocal.calibrate.calibrate` (``--select``), the wizard's preview, pose planning
(``robocal select``) and the benchmark — forms the per-configuration Jacobian of the parameters the chosen model
estimates, leaves gross glitches out of the candidates, and picks k configurations per plane maximising an
observability index (:mod:`robocal.selection`). A preview and the calibration that follows it therefore pick the
same rows: they call this function with the same model.

Where the Jacobian is evaluated: at a solution of the chosen model when one is given (``start``: the model
choice's fit of the chosen structure; its residuals also screen the candidates for glitches), else at the
set-up-only fit of ``data``, else (pose planning, no readings yet) at the problem's initial point.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .estimate import KINEMATIC_MODES, fit, free_mask
from .identifiability import analyse
from .kinematics import RobotModel
from .metrics import within_robust
from .noise import NoiseLevels
from .observability import MONOTONE_INDICES, all_indices, scale_columns
from .problem import CalibrationProblem, ProblemConfig
from .selection import SelectionResult, greedy_curve, select_de, select_exchange

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SELECTORS = ("exchange", "de")
GLITCH_SIGMA = 5.0  # candidates whose standardised cable residual is beyond this many robust σ are no candidates


@dataclass(frozen=True)
class Selection:
    """The chosen configurations and what they rest on.

    ``indices``: chosen samples (indices into the candidate data); ``pool``: the candidates considered;
    ``glitches``: candidates left out as gross glitches; ``J`` (len(pool), r, p): column-scaled Jacobian of the
    parameters ``names``; ``k_per_plane``: how many were chosen per plane; ``curve``: (k per plane, index of a
    round-robin greedy build — a fast lower bound of the exchange optimum) when asked for.
    """

    indices: IntArray
    pool: IntArray
    glitches: IntArray
    names: tuple[str, ...]
    J: FloatArray
    J_raw: FloatArray  # the same rows before column scaling (noise-weighted, natural units)
    result: SelectionResult
    k_per_plane: dict[str, int]
    curve: tuple[list[int], list[float]] | None = None
    # identity of the candidate data (sheet, data row per sample): a later run reuses the selection only on these
    data_rows: IntArray | None = None
    data_sheets: NDArray[np.str_] | None = None
    settings: tuple[str, str, int] | None = None  # (index, selector, seed) the selection was made with

    def matches(self, data: Dataset, k: int, index: str, selector: str, seed: int) -> str | None:
        """None when this selection was made on exactly ``data``'s samples with these settings, else the reason
        it cannot be reused (in words)."""
        if self.data_rows is None or self.data_sheets is None or self.settings is None:
            return "the selection does not record the samples it was made on"
        if len(data) != self.data_rows.size or not (np.array_equal(self.data_rows, data.row)
                                                    and np.array_equal(self.data_sheets, data.sheet.astype(str))):
            return "the selection was made on other training samples (other data, split or seed)"
        if self.settings != (index, selector, int(seed)):
            return (f"the selection was made with index {self.settings[0]}, selector {self.settings[1]}, seed "
                    f"{self.settings[2]}; this run asks for {index}, {selector}, seed {seed}")
        if any(v != (int(k) if pl == "all" else min(int(k), int(np.sum(data.plane[self.pool] == pl))))
               for pl, v in self.k_per_plane.items()):
            return f"the selection holds {self.k_per_plane} configurations per plane; this run asks for {k}"
        return None

    @property
    def chosen_in_pool(self) -> IntArray:
        return np.asarray(np.searchsorted(self.pool, self.indices), dtype=np.int64)

    def observability(self) -> dict[str, Any]:
        """RESULT.json ``observability``: the index, its value and the classic indices of pool and selection."""
        N, r, p = self.J.shape
        sub = self.J[self.chosen_in_pool]
        return {
            "index": self.result.index,
            "value": float(self.result.value),
            "method": self.result.method,
            "time_s": float(self.result.time_s),
            "history": [float(v) for v in self.result.history],
            "parameters": list(self.names),
            "all_candidates": all_indices(self.J.reshape(N * r, p), N),
            "selected": all_indices(sub.reshape(-1, p), int(sub.shape[0])),
            "glitches_skipped": int(self.glitches.size),
        }


def _screen(prob: CalibrationProblem, x: FloatArray) -> NDArray[np.bool_]:
    """Candidates whose standardised cable residual is within GLITCH_SIGMA robust σ of the median."""
    return within_robust(prob.cable_z(x), GLITCH_SIGMA)


def model_jacobian(
    data: Dataset,
    robot: RobotModel,
    config: ProblemConfig,
    kinematics: str,
    *,
    noise: NoiseLevels | None = None,
    start: tuple[CalibrationProblem, FloatArray] | None = None,
    screen: bool = True,
    at_initial_point: bool = False,
) -> tuple[FloatArray, tuple[str, ...], NDArray[np.bool_]]:
    """Per-configuration weighted Jacobian (N, r, p) of the parameters the model estimates (not column-scaled),
    their names, and which samples are candidates (gross glitches are not). Arguments as for :func:`select`."""
    if kinematics not in KINEMATIC_MODES:
        raise ValueError(f"kinematics must be one of {', '.join(KINEMATIC_MODES)}, got {kinematics!r}")
    if start is not None:
        prob, x = start
        if prob.n_samples != len(data):
            raise ValueError(f"start: the problem has {prob.n_samples} samples, the data {len(data)}")
        free = prob.free  # what the chosen model estimates
    else:
        if at_initial_point:
            base = CalibrationProblem(data, robot, replace(config, auto_weights=False, dh_free=None))
            if noise is not None:
                base = base.with_noise(*noise.astuple())
            x = base.x0
        else:
            f = fit(data, robot, replace(config, auto_weights=noise is None, dh_free=None), "nominal", noise=noise,
                    report=False)
            x = f.setup_result.x
            base = f.setup_problem.with_free(f.setup_problem.free | f.setup_problem.is_dh)
        free = free_mask(base, analyse(base, x), kinematics)
        prob = base.with_free(free)
    keep = _screen(prob, x) if (screen and not at_initial_point) else np.ones(len(data), dtype=bool)
    J_all = prob.sample_jacobian(x)[:, :, free]
    names = tuple(prob.names[i] for i in np.flatnonzero(free))
    return np.asarray(J_all, dtype=float), names, keep


def configuration_jacobian(data: Dataset, robot: RobotModel, cfg: ProblemConfig, kinematics: str,
                           x: FloatArray | None = None) -> tuple[FloatArray, list[str]]:
    """Column-scaled (N, r, p) Jacobian of the parameters the model estimates, at the set-up-only fit of ``data``
    (no glitch screening), and their names — :func:`model_jacobian` for callers that select on their own."""
    J, names, _ = model_jacobian(data, robot, cfg, kinematics, screen=False)
    Js, _ = scale_columns(J)
    return Js, list(names)


def select(
    data: Dataset,
    robot: RobotModel,
    config: ProblemConfig,
    kinematics: str,
    k: int,
    *,
    index: str = "O6",
    selector: str = "exchange",
    seed: int = 0,
    per_plane: bool = True,
    noise: NoiseLevels | None = None,
    start: tuple[CalibrationProblem, FloatArray] | None = None,
    screen: bool = True,
    at_initial_point: bool = False,
    curve_k: list[int] | None = None,
) -> Selection:
    """Pick ``k`` configurations per plane (or in total with ``per_plane=False``) of ``data`` maximising ``index``.

    ``start`` = (problem, solution) of the chosen model on ``data`` (same samples); ``noise`` the levels it was fitted
    with; ``at_initial_point``: no readings to fit (pose planning) — the Jacobian at the problem's initial point,
    no screening. ``curve_k``: k values per plane for the index-vs-k curve.
    """
    if selector not in SELECTORS:
        raise ValueError(f"selector must be 'exchange' or 'de', got {selector!r}")
    if int(k) != k or k < 1:
        raise ValueError(f"k must be at least 1 configuration per plane, got {k}")
    J_all, names, keep = model_jacobian(data, robot, config, kinematics, noise=noise, start=start, screen=screen,
                                        at_initial_point=at_initial_point)
    pool = np.flatnonzero(keep).astype(np.int64)
    J, _ = scale_columns(J_all[pool])
    groups = data.plane[pool].astype(str)
    planes = [str(p) for p in data.planes]
    kpg = {pl: min(int(k), int(np.sum(groups == pl))) for pl in planes} if per_plane else None
    kk = sum(kpg.values()) if kpg else int(k)
    g = groups if per_plane else None
    curve_run: tuple[IntArray, FloatArray] | None = None
    order: list[int] = []
    if curve_k:
        curve_run = greedy_curve(J, curve_k, index, groups=g, chosen_out=order)
    elif selector == "exchange" and kpg is not None and all(v == int(k) for v in kpg.values()):
        # the same start as with a curve (its first k rounds), so a selection with and without the curve is one
        # and the same (the wizard's preview draws the curve, calibrate() does not)
        greedy_curve(J, [int(k)], index, groups=g, chosen_out=order)
    # the curve's first k rounds are a greedy design with k per plane: the exchange starts from it (one greedy build)
    n_g = len(planes) if per_plane else 1
    first = np.asarray(order[: int(k) * n_g], dtype=np.intp) if (
        kpg is not None and len(order) >= int(k) * n_g and all(v == int(k) for v in kpg.values())) else None
    if selector == "exchange":
        res = select_exchange(J, kk, index, groups=g, k_per_group=kpg, start=first)
    else:
        res = select_de(J, kk, index, seed=seed, groups=g, k_per_group=kpg)
    chosen = pool[np.asarray(res.indices, dtype=np.int64)]
    curve = None
    if curve_run is not None:
        ks, vals = curve_run
        vals = np.where(ks == int(k), float(res.value), vals)  # the chosen k: the exchange optimum itself
        if index in MONOTONE_INDICES:  # the optimum is non-decreasing in k, so a bound at k bounds every k' > k
            vals = np.maximum.accumulate(vals)
        curve = ([int(v) for v in ks], [float(v) for v in vals])
    return Selection(np.sort(chosen), pool, np.flatnonzero(~keep).astype(np.int64), names, J, J_all[pool], res,
                     kpg or {"all": kk}, curve, np.asarray(data.row, dtype=np.int64).copy(),
                     np.asarray(data.sheet, dtype=str).copy(), (index, selector, int(seed)))
