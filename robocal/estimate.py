"""One fit of one model: set-up fit, identifiability, then the kinematic fit with the noise model settled on it.

:func:`fit` is the single place where a model (anchor grouping, drift order, kinematic subset) meets the data:

1. the set-up (anchors, cable offsets, planes, drift) is fitted with the nominal kinematics (LM);
2. identifiability at that solution decides which DH parameters can move (:func:`free_mask`);
3. with ``config.auto_weights`` the kinematic fit (LM, robust loss) and the noise model are iterated to a fixed
   point: variance components of cable, dial and joint readings (:mod:`robocal.noise`, never below the stated
   noise) and, with ``prior='auto'``, the spread of the DH prior (empirical Bayes) are re-estimated on the fit's
   own residuals, then the fit is redone warm-started, until the levels settle;
4. the chosen ``method`` then solves the weighted problem from the set-up solution (for LM, step 3's last solve
   is that solve).

Every iteration reaches ``callback`` with its phase ("setup", "weights", "solve") and one running iteration
number, so a live plot draws one monotone series however many solves a fit takes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .identifiability import IdentifiabilityReport, analyse
from .kinematics import N_KIN, RobotModel
from .noise import NoiseEstimate, NoiseLevels, levels_of, settle_at
from .problem import CalibrationProblem, ProblemConfig
from .solvers import get_solver
from .solvers.base import Callback, IterationRecord, SolverResult
from .solvers.lm import solve_lm

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

KINEMATIC_MODES = ("nominal", "strong", "identifiable")
PRIOR_MODES = ("fixed", "auto")
LOSSES = ("linear", "huber", "soft_l1", "tukey")
TUKEY_C = 4.685  # Tukey's biweight constant in σ units: 95 % efficiency for Gaussian rows
HARD_CUTOFF = 4.0  # then least squares on the rows within this many σ (a Gaussian row is beyond it 6e-5 of the time)
# empirical-Bayes prior spread stays within these multiples of the stated one
PRIOR_RANGE = (0.05, 2.0)
SETTLE = 0.02  # relative change of every σ below which the noise model has settled
LOOSE_FTOL = 1e-7  # LM tolerance of the re-solves between re-weightings (the last solve uses the requested one)
# LM's initial damping in the pipeline (relative to diag(JᵀJ)): its solves start near an optimum, where the
# Gauss–Newton step is right; LMOptions' 1e-4 damps the weakly determined directions for several iterations (a
# re-solve took 7 iterations where one Gauss–Newton step reaches the same cost). A rejected step raises it fast.
PIPELINE_MU0 = 1e-8
# the set-up fit of a model-choice fit (``quick``) is only the kinematic fit's start, and that fit moves the set-up
# too: it stops at a looser relative cost change
SETUP_FTOL_QUICK = 1e-4


@dataclass(frozen=True)
class Fit:
    """A fitted model. ``problem`` carries the final free mask, noise levels and prior."""

    problem: CalibrationProblem  # the problem as solved (free mask = what was estimated)
    result: SolverResult
    setup_result: SolverResult  # nominal kinematics, set-up only (same noise model)
    setup_problem: CalibrationProblem
    report: IdentifiabilityReport | None  # None only for quick fits that skip it
    kinematics: str
    noise: NoiseEstimate | None = None


def setup_only(problem: CalibrationProblem) -> CalibrationProblem:
    """The same problem with every DH parameter held at nominal."""
    free = problem.free.copy()
    free[:N_KIN] = False
    return problem.with_free(free)


def twin_prior(problem: CalibrationProblem, report: IdentifiabilityReport, free: BoolArray) -> CalibrationProblem:
    """The problem with the prior variance of each free DH parameter raised by that of the exactly dependent DH
    parameters held at nominal whose effect it repeats (their error ends up in it)."""
    mult = np.ones(N_KIN)
    for v in report.fixed:
        twin = v.twin
        if twin is None or v.name not in problem.names[:N_KIN] or twin not in problem.names[:N_KIN]:
            continue
        i, j = problem.names.index(v.name), problem.names.index(twin)
        if free[j]:
            mult[j] += (problem.prior_sigma[i] / problem.prior_sigma[j]) ** 2
    return problem if np.all(mult == 1.0) else problem.with_prior_multiples(mult)


def free_mask(problem: CalibrationProblem, report: IdentifiabilityReport, kinematics: str) -> BoolArray:
    """Free parameters of a kinematic mode: ``nominal`` (set-up only), ``strong`` (identifiable minus the weakly
    determined) or ``identifiable`` (all the data can separate)."""
    if kinematics not in KINEMATIC_MODES:
        raise ValueError(f"kinematics must be one of {', '.join(KINEMATIC_MODES)}, got {kinematics!r}")
    if kinematics == "nominal":
        return setup_only(problem).free
    free = report.free.copy()
    if kinematics == "strong":
        for v in report.weak:
            free[problem.names.index(v.name)] = False
    return free


class Tracker:
    """Forwards solver iterations to a callback with a phase label and one running iteration number; remembers
    a stop request so later phases are skipped."""

    def __init__(self, callback: Callback | None) -> None:
        self.callback = callback
        self.count = 0
        self.stopped = False

    def for_phase(self, phase: str) -> Callback | None:
        if self.callback is None:
            return None
        cb = self.callback

        def forward(rec: IterationRecord) -> bool:
            if rec.nit == 0 and self.count > 0:
                return self.stopped  # a warm start repeats the last point: not a new iteration
            self.count += 1
            stop = bool(cb(replace(rec, nit=self.count, phase=phase)))
            self.stopped = self.stopped or stop
            return stop

        return forward


def chain(first: SolverResult, second: SolverResult) -> SolverResult:
    """One result for two consecutive solves (history renumbered, the second's start point dropped)."""
    off = first.history[-1].nit if first.history else 0
    t_off = first.time_s
    tail = tuple(replace(h, nit=h.nit + off, time_s=h.time_s + t_off) for h in second.history[1:])
    return SolverResult(x=second.x, status=second.status, message=second.message, nit=first.nit + second.nit,
                        nfev=first.nfev + second.nfev, cost=second.cost, history=first.history + tail,
                        time_s=first.time_s + second.time_s, method=second.method)


def weighted_solve(prob: CalibrationProblem, x0: FloatArray, stated: NoiseLevels, callback: Callback | None,
                   tracker: Tracker, *, loss: str, f_scale: float, ftol: float,
                   solver_options: dict[str, Any] | None, history: bool, vce: str, prior: str,
                   prior_ref: tuple[float, float] | None, max_rounds: int, tukey: bool,
                   settle_tol: float = 0.005) -> tuple[CalibrationProblem, SolverResult, NoiseEstimate | None, str]:
    """LM on ``prob`` from ``x0`` with the noise model settled (``config.auto_weights``) and, with ``tukey``, the
    robust row weights redescended; returns the re-weighted problem, the chained result, the noise estimate and the
    loss the result was solved with ("linear" after the biweight: the robustness is then in the row weights)."""
    lm_opts: dict[str, Any] = {"ftol": ftol, "mu0": PIPELINE_MU0, **(solver_options or {})}
    if not history:  # e.g. a model-choice candidate: nobody reads its iteration history
        lm_opts["block_rms"] = False
    # the re-solves between re-weightings stop at a looser tolerance (their weights change again); one polish at
    # the requested tolerance ends the sequence
    polish = ftol < LOOSE_FTOL and "ftol" not in (solver_options or {}) and (prob.config.auto_weights or tukey)
    inner_opts = {**lm_opts, "ftol": LOOSE_FTOL} if polish else lm_opts

    def lm(p: CalibrationProblem, x: FloatArray) -> SolverResult:
        return solve_lm(p, x, loss=loss, f_scale=f_scale, callback=callback, **inner_opts)

    est: NoiseEstimate | None = None
    if prob.config.auto_weights:
        prob, res, est = settle_noise(prob, x0, stated, lm, vce=vce, prior=prior, max_rounds=max_rounds, tol=settle_tol,
                                      prior_ref=prior_ref)
    else:
        res = lm(prob, x0)
    if tukey:
        loss = "linear"  # from here on the robustness is in the row weights

        def lm_w(p: CalibrationProblem, x: FloatArray) -> SolverResult:
            return solve_lm(p, x, loss="linear", callback=callback, **inner_opts)

        prob, res = redescend(prob, res, lm_w)
    if polish and not tracker.stopped:
        res = chain(res, solve_lm(prob, res.x, loss=loss, f_scale=f_scale, callback=callback, **lm_opts))
    return prob, res, est, loss


def refit(f: Fit, data: Dataset, *, loss: str = "linear", f_scale: float = 3.0,
          cable_out: NDArray[np.bool_] | None = None, solver_options: dict[str, Any] | None = None) -> Fit:
    """``f``'s model on other samples of the same set-up (e.g. training and held-out samples together): the same
    free parameters, prior and noise model (the levels ``f`` settled), LM warm-started from ``f``'s solution. With
    the biweight (``loss='tukey'``) the rows start at the hard cut at ``f``'s solution (within :data:`HARD_CUTOFF`
    σ; ``f`` found the glitches with the biweight already) and the cut is redone until it is stable. The
    identifiability report, the set-up-only fit and the noise estimate stay ``f``'s (they describe the model and
    its noise, which are unchanged)."""
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    old = f.problem
    if tuple(data.planes) != tuple(old.plane_labels):
        raise ValueError(f"refit: the samples cover planes {list(data.planes)}, the fit {list(old.plane_labels)}")
    # the same plane tangent bases, drift scaling and tracker frame: the parameters keep their meaning
    prob = CalibrationProblem(data, old.robot, old.config,
                              plane_refs={pl: old.n0[j] for j, pl in enumerate(old.plane_labels)},
                              order_span=old.order_span, base_ref=old.R0 if old.n_points else None)
    if not np.all(old.prior_mult == 1.0):
        prob = prob.with_prior_multiples(old.prior_mult)
    x0 = old.transfer_by_name(f.result.x, prob)
    prob = prob.with_free(old.free).with_noise(*levels_of(old).astuple(), x=x0)
    if cable_out is not None and np.any(cable_out):
        prob = prob.with_cable_readings_out(cable_out)
    opts: dict[str, Any] = {"ftol": 1e-9, "mu0": PIPELINE_MU0, "block_rms": False, **(solver_options or {})}
    tukey = loss == "tukey"
    if tukey:
        r = prob.residual(x0)[: prob.data_rows]
        prob = prob.with_row_weights((np.abs(r) <= HARD_CUTOFF).astype(float))
        loss = "linear"
    res = solve_lm(prob, x0, loss=loss, f_scale=f_scale, **opts)
    if tukey:
        prob, res = redescend(prob, res, lambda p, x: solve_lm(p, x, loss="linear", **opts), max_rounds=0)
    return Fit(prob, res, f.setup_result, f.setup_problem, f.report, f.kinematics, f.noise)


def settle_noise(prob: CalibrationProblem, x: FloatArray, stated: NoiseLevels, solve: Callable[..., SolverResult],
                 *, vce: str = "forstner", prior: str = "fixed", prior_ref: tuple[float, float] | None = None,
                 max_rounds: int = 6, tol: float = 0.005) -> tuple[CalibrationProblem, SolverResult, NoiseEstimate]:
    """Iterate solve ↔ variance components (and the empirical-Bayes prior) to their fixed point from ``x``
    (``tol``: the relative change of a σ at which the components at one solution count as settled).

    ``solve(problem, x0)`` is the solver (warm-started); returns the re-weighted problem, the chained result of
    every solve, and the estimate. Each round settles the components at the current solution (they depend on
    it only through the residuals and the hat matrix: cheap), then re-solves once; the rounds stop when a
    re-solve no longer moves the components.
    """
    eb = prior == "auto" and bool(prob.free[:N_KIN].any())
    ref = prior_ref or (prob.config.prior_len_mm, prob.config.prior_ang_deg)
    bounds = ((PRIOR_RANGE[0] * ref[0], PRIOR_RANGE[1] * ref[0]), (PRIOR_RANGE[0] * ref[1], PRIOR_RANGE[1] * ref[1]))
    res = solve(prob, x)
    history = [levels_of(prob)]
    step = None
    converged = False
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        start = levels_of(prob)
        start_prior = (prob.config.prior_len_mm, prob.config.prior_ang_deg)
        prob, step, _ = settle_at(prob, res.x, stated, vce, prior_bounds=bounds if eb else None, tol=tol)
        history.append(levels_of(prob))
        moved = max(levels_of(prob).change(start), abs(prob.config.prior_len_mm / start_prior[0] - 1),
                    abs(prob.config.prior_ang_deg / start_prior[1] - 1))
        res = chain(res, solve(prob, res.x))  # the result always belongs to the final weights
        if moved < SETTLE and rounds > 1:
            converged = True
            break
    lv = levels_of(prob)
    floor = []
    if lv.sigma_L_mm <= stated.sigma_L_mm * (1 + 1e-9):
        floor.append("sigma_L_mm")
    if prob.config.use_plane and lv.sigma_D_mm <= stated.sigma_D_mm * (1 + 1e-9):
        floor.append("sigma_D_mm")
    if np.all(np.asarray(lv.sigma_q_deg) <= np.asarray(stated.sigma_q_deg) * (1 + 1e-9)):
        floor.append("sigma_q_deg")
    n = prob.n_samples
    rows = {"cable": n, **({"plane": n} if prob.config.use_plane else {})}
    est = NoiseEstimate(levels=lv, stated=stated, method=vce, redundancy=dict(step.redundancy) if step else {},
                        rows=rows, iterations=rounds, converged=converged, at_floor=tuple(floor),
                        masked_rows=step.masked if step else 0, history=tuple(history))
    return prob, res, est


def tukey_weights(z: FloatArray, c: float = TUKEY_C) -> FloatArray:
    """Tukey's biweight IRLS weights (1 − (z/c)²)² inside |z| < c, 0 outside."""
    u = np.clip(np.abs(z) / c, 0.0, 1.0)
    return np.asarray((1.0 - u**2) ** 2, dtype=float)


def redescend(prob: CalibrationProblem, res: SolverResult, solve: Callable[..., SolverResult],
              max_rounds: int = 10, cutoff: float | None = HARD_CUTOFF) -> tuple[CalibrationProblem, SolverResult]:
    """IRLS with Tukey's biweight on the standardised data rows, from a (soft-L1) solution: a gross glitch ends with
    weight 0 instead of the bounded pull a convex loss leaves. Then, with ``cutoff``, least squares on the rows
    within ``cutoff`` σ (weight 1) and none beyond (weight 0), redone until that set is stable: the biweight finds
    the outliers, and the clean rows get full weight back (the biweight alone keeps only 95 % efficiency)."""
    for _ in range(max_rounds):
        r = prob.with_row_weights(np.ones(prob.data_rows)).residual(res.x)[: prob.data_rows]
        w = tukey_weights(r)
        change = float(np.max(np.abs(w - prob.row_weight)))
        prob = prob.with_row_weights(w)
        if change < 0.01:
            break
        res = chain(res, solve(prob, res.x))
    if cutoff is None:
        return prob, res
    for _ in range(3):
        r = prob.with_row_weights(np.ones(prob.data_rows)).residual(res.x)[: prob.data_rows]
        w = (np.abs(r) <= cutoff).astype(float)
        if np.array_equal(w, prob.row_weight):
            break
        prob = prob.with_row_weights(w)
        res = chain(res, solve(prob, res.x))
    return prob, res


def fit(
    data: Dataset,
    robot: RobotModel,
    config: ProblemConfig,
    kinematics: str = "identifiable",
    method: str = "lm",
    *,
    loss: str = "linear",
    f_scale: float = 3.0,
    callback: Callback | None = None,
    solver_options: dict[str, Any] | None = None,
    plane_refs: dict[str, FloatArray] | None = None,
    report: bool = True,
    vce: str = "forstner",
    prior: str = "fixed",
    noise: NoiseLevels | None = None,
    max_rounds: int = 6,
    start_from: tuple[CalibrationProblem, FloatArray] | None = None,
    quick: bool = False,
    prior_ref: tuple[float, float] | None = None,
    setup_from: tuple[CalibrationProblem, FloatArray] | None = None,
    cable_out: NDArray[np.bool_] | None = None,
    history: bool = True,
) -> Fit:
    """Set-up fit, identifiability, the noise model settled on the kinematic fit, then ``method``.

    ``noise`` starts the noise model at given levels (the stated ones are ``config``'s and stay the floor);
    ``prior='auto'`` estimates the DH prior spread with the noise (empirical Bayes); ``report=False`` with
    ``kinematics='nominal'`` skips the identifiability analysis; ``start_from`` = (problem, solution) of a related
    model on the same data warm-starts both fits (parameters mapped by name); ``prior_ref`` (len mm, ang deg) is
    the stated prior the empirical-Bayes spread is bounded around (default: ``config``'s); ``setup_from`` warm-starts
    the set-up-only fit (e.g. from the model choice's nominal candidate); ``cable_out`` (N,) leaves the cable
    readings of those samples out (``--exclude-outliers``; their dial readings stay); ``quick`` (model-choice
    candidates) skips the set-up-only fit when it has a warm start (and its redo under the final weights: nobody reads
    it) and stops LM at a 1e-7 relative cost change;
    ``history=False`` leaves the per-block RMS out of the LM history (a fit whose history nobody reads).
    """
    if prior not in PRIOR_MODES:
        raise ValueError(f"prior must be one of {', '.join(PRIOR_MODES)}, got {prior!r}")
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    tukey = loss == "tukey"
    if tukey:
        loss = "soft_l1"  # the convex start; the biweight follows on the settled noise model
    tracker = Tracker(callback)
    base = CalibrationProblem(data, robot, config, plane_refs=plane_refs)
    stated = levels_of(base)
    if noise is not None:
        base = base.with_noise(*noise.astuple())
    if cable_out is not None and np.any(cable_out):
        base = base.with_cable_readings_out(cable_out)
    sp = setup_only(base)
    x_kin: FloatArray | None = None
    x_set = base.x0
    if start_from is not None:
        x_kin = start_from[0].transfer_by_name(start_from[1], base)
        x_kin[:N_KIN] = np.clip(x_kin[:N_KIN], base.lower[:N_KIN], base.upper[:N_KIN])
        x_set = x_kin.copy()
        x_set[:N_KIN] = robot.kin_params
    if setup_from is not None:
        x_set = setup_from[0].transfer_by_name(setup_from[1], base)
        x_set[:N_KIN] = robot.kin_params
    ftol = 1e-7 if quick else 1e-9
    if quick and x_kin is not None and kinematics != "nominal":
        sres = None  # a candidate of the model choice: no "before" reference needed
        x_ref = x_kin
    else:
        # a start point, not the answer: 1e-6 (robust losses crawl on the kinematic misfit of nominal kinematics)
        sres = solve_lm(sp, x_set, loss=loss, f_scale=f_scale, max_iter=50, ftol=SETUP_FTOL_QUICK if quick else 1e-6,
                        callback=tracker.for_phase("setup"), block_rms=history)
        x_ref = sres.x
    rep = analyse(base, x_ref) if (report or kinematics != "nominal") else None
    free = setup_only(base).free if rep is None else free_mask(base, rep, kinematics)
    prob = base.with_free(free)
    if rep is not None:
        prob = twin_prior(prob, rep, free)
    if x_kin is None or kinematics == "nominal":
        x_kin = x_ref
    elif sres is None:  # a warm-started candidate: the DH parameters it does not estimate are held at nominal
        x_kin = np.where(~free & base.is_dh, base.x0, x_ref)
    else:
        x_kin = np.where(free, x_kin, sres.x)
    weights_cb = tracker.for_phase("solve" if method.lower() in ("lm", "m3") and kinematics != "nominal"
                                   else "weights")
    is_lm = method.lower() in ("lm", "m3")
    prob, res, est, loss = weighted_solve(prob, x_kin, stated, weights_cb, tracker, loss=loss, f_scale=f_scale,
                                          ftol=ftol, solver_options=solver_options if is_lm else None,
                                          history=history, vce=vce, prior=prior, prior_ref=prior_ref,
                                          max_rounds=max_rounds, tukey=tukey,
                                          # the model choice's noise model needs the levels roughly (to SETTLE)
                                          settle_tol=SETTLE if quick else 0.005)
    # the set-up-only fit again under the final noise model: the "before" reference and the methods' start
    sp = setup_only(prob)
    if kinematics == "nominal":
        return Fit(sp, res, res, sp, rep, kinematics, est)
    if sres is None:
        return Fit(prob, res, res, sp, rep, kinematics, est)
    if (est is not None or tukey) and not quick:  # the weights moved since the set-up fit: redo it under the final ones
        sres = solve_lm(sp, sres.x, loss=loss, f_scale=f_scale, max_iter=50, ftol=1e-7, mu0=PIPELINE_MU0)
    if not is_lm and not tracker.stopped:
        solver = get_solver(method)
        opts = dict(solver_options or {})
        opts.update(loss=loss, f_scale=f_scale)
        res = solver(prob, sres.x, callback=tracker.for_phase("solve"), **opts)
    return Fit(prob, res, sres, sp, rep, kinematics, est)
