"""Model choice by cross-validation on the training data, in well under a second.

Decisions: the drawstring anchor (one shared by all planes, or one per plane), the drift order along each
recording, the kinematic subset (nominal / strong / identifiable), and the DH prior spread.

How it stays fast (and what was checked):

* The noise model is settled once, on a preliminary fit of the most flexible structure the options allow
  (variance components and, for the prior, empirical Bayes: :func:`robocal.estimate.settle_noise`). Every
  candidate is then fitted with those levels fixed: one set-up LM, one identifiability analysis, one kinematic
  LM (robust loss), no inner re-weighting loop.
* K-fold CV is approximated at each candidate's full fit: leaving fold f out moves the solution by one
  Gauss–Newton step δ_f = −(N − N_f)⁻¹ (g − g_f) (N = J̃ᵀJ̃, g = J̃ᵀr̃ with the robust IRLS weights of the full
  fit, N_f, g_f the fold's share), and the held-out cable residuals are predicted as r_f + A_f δ_f. One
  Jacobian per candidate and K small solves replace K refits; :func:`exact_cv` (K refits) is the reference the
  tests compare it with.
* A candidate is not fitted to convergence: from the nearest candidate already fitted (another drift order or
  anchor grouping, a warm start close to its optimum) it takes one LM step (``CANDIDATE_STEPS``), and the
  linearised CV is taken there — the fold steps above are Gauss–Newton steps from that point, so a start a little
  off the optimum moves the held-out residuals by second-order terms only. The nominal candidate is fitted in full
  (its set-up parameters move far from the start).
* The prior spread is not a CV candidate: held-out residuals from the measured region hardly depend on it (the
  prior acts where the data say little), so it is chosen by its marginal likelihood (empirical Bayes) instead.

The criterion is the held-out cable RMSE (mm) of the samples within 5 robust σ (a few gross glitches would
otherwise decide every comparison). A more complex candidate must beat the simpler one on the mean by 2 % and in
most folds; per-plane anchors and a kinematic correction must also have the paired 95 % band of their fold gains
above zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .estimate import Fit, fit
from .kinematics import RobotModel
from .metrics import t_quantile, within_robust
from .noise import NoiseLevels, levels_of
from .problem import CalibrationProblem, ProblemConfig
from .solvers.common import robust_rows

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# LM steps per warm-started candidate (None: to convergence). One step from the nearest candidate already fitted
# gave the same choices and CV within 0.0003 mm on the accuracy benchmark's rig (10 seeds x 3 glitch rates checked
# at 3 seeds) and on 10 HSR-P splits, with a fifth fewer evaluations; tests/test_engine.py checks its CV against
# exact refits.
CANDIDATE_STEPS: int | None = 1

CRITERION = ("held-out cable RMSE (mm) of the samples within 5 robust σ, K-fold CV on the training data "
             "(linearised: one Gauss–Newton step from the full fit per fold)")


@dataclass(frozen=True)
class ModelChoice:
    """The chosen structure (``config``: anchor, drift order, prior spread), kinematic subset, the noise levels
    the choice was made with, and the evidence."""

    config: ProblemConfig
    kinematics: str
    evidence: dict[str, Any]
    noise: NoiseLevels | None = None
    # warm starts for the final fit: (problem, solution) of the chosen candidate and of its set-up-only fit
    starts: dict[str, tuple[CalibrationProblem, FloatArray]] = field(default_factory=dict, compare=False, repr=False)


def kfold(ds: Dataset, k: int, seed: int) -> list[tuple[IntArray, IntArray]]:
    """Stratified (per plane) K folds: list of (train, validation) indices."""
    rng = np.random.default_rng(seed + 7919)
    fold_of = np.zeros(len(ds), dtype=int)
    for pl in ds.planes:
        idx = rng.permutation(np.flatnonzero(ds.plane == pl))
        fold_of[idx] = np.arange(idx.size) % k
    return [(np.flatnonzero(fold_of != f), np.flatnonzero(fold_of == f)) for f in range(k)]


def trimmed_rms(r: FloatArray, k: float = 5.0) -> float:
    """RMS of the residuals within k robust σ of their median."""
    keep = within_robust(r, k)
    return float(np.sqrt(np.mean(r[keep] ** 2)))


def linear_cv(prob: CalibrationProblem, x: FloatArray, folds: list[tuple[IntArray, IntArray]],
              loss: str = "linear", f_scale: float = 3.0) -> FloatArray:
    """Held-out cable RMSE (mm, trimmed) per fold, by one Gauss–Newton step from the full solution ``x``."""
    raw_r, raw_J = prob._eval(x, jac=True, scaled=False)
    assert raw_J is not None
    r, J = prob.whiten(raw_r, raw_J)
    assert J is not None
    w = np.ones_like(r)
    m = prob.data_rows
    w[:m] = robust_rows(r[:m], loss, f_scale)[1]  # the robust IRLS weights (the prior rows are quadratic)
    free = prob.free
    Jw = w[:, None] * J[:, free]
    rw = w * r
    n = prob.n_samples
    rc, Jc = raw_r[:n], raw_J[:n][:, free]
    N = Jw.T @ Jw
    g = Jw.T @ rw
    sample_of_row = np.full(prob.n_rows, -1, dtype=np.int64)
    sample_of_row[: prob.data_rows] = prob.row_sample()
    out = []
    for _, va in folds:
        rows = np.flatnonzero(np.isin(sample_of_row, va))
        Jf, rf = Jw[rows], rw[rows]
        A = N - Jf.T @ Jf
        b = g - Jf.T @ rf
        try:
            delta = -np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            delta = -np.linalg.lstsq(A, b, rcond=None)[0]
        out.append(trimmed_rms(rc[va] + Jc[va] @ delta))
    return np.asarray(out)


def exact_cv(data: Dataset, robot: RobotModel, config: ProblemConfig, kinematics: str,
             folds: list[tuple[IntArray, IntArray]], noise: NoiseLevels | None = None,
             loss: str = "linear", f_scale: float = 3.0) -> FloatArray:
    """The reference: K refits (noise levels fixed) and their held-out cable RMSE (mm, trimmed)."""
    out = []
    for tr, va in folds:
        f = quick_fit(data.subset(tr), robot, config, kinematics, noise, loss, f_scale)
        rc, _ = f.problem.sample_residuals(f.result.x, data.subset(va))
        out.append(trimmed_rms(rc))
    return np.asarray(out)


def quick_fit(data: Dataset, robot: RobotModel, config: ProblemConfig, kinematics: str,
              noise: NoiseLevels | None, loss: str = "linear", f_scale: float = 3.0,
              start_from: tuple[CalibrationProblem, FloatArray] | None = None, steps: int | None = None,
              setup_from: tuple[CalibrationProblem, FloatArray] | None = None) -> Fit:
    """A candidate's fit with the noise levels held: set-up LM, identifiability, kinematic LM (``steps``: at most
    that many LM steps, for a warm-started candidate whose CV is linearised at the result anyway)."""
    return fit(data, robot, replace(config, auto_weights=False), kinematics, "lm", loss=loss, f_scale=f_scale,
               noise=noise, report=kinematics != "nominal", start_from=start_from, quick=start_from is not None,
               history=False, solver_options=None if steps is None else {"max_iter": steps}, setup_from=setup_from)


def better(cand: FloatArray, ref: FloatArray, margin: float = 0.02) -> bool:
    """The more complex model wins only if it beats the simpler one on mean CV RMSE by a relative margin and
    in a majority of folds."""
    return bool(cand.mean() < ref.mean() * (1 - margin) and np.sum(cand < ref) * 2 > cand.size)


def band95(gain: FloatArray) -> tuple[float, float]:
    """Paired fold gains: the 95 % band (t-based, small K) of their mean as (low, high)."""
    half = t_quantile(0.975, gain.size - 1) * float(gain.std(ddof=1)) / np.sqrt(gain.size)
    return float(gain.mean()) - half, float(gain.mean()) + half


def significant(gain: FloatArray) -> bool:
    """The lower end of the 95 % band of the paired fold gains is above zero."""
    return gain.size >= 2 and band95(gain)[0] > 0


def choose_model(train: Dataset, robot: RobotModel, *, anchor: str = "auto", drift: int | None = None,
                 kinematics: str = "auto", config: ProblemConfig | None = None, folds: int = 5, seed: int = 0,
                 loss: str = "soft_l1", f_scale: float = 3.0, prior: str = "auto", vce: str = "forstner",
                 progress: Any = None) -> ModelChoice:
    """Anchor grouping, drift order (None: choose 0..3 forward), kinematic subset and prior spread.

    ``progress(done, total, label)`` is called after every candidate (for a progress bar).
    """
    cfg = config or ProblemConfig()
    if loss == "tukey":
        loss = "soft_l1"  # candidates are compared on trimmed held-out residuals: the convex loss suffices
    evidence: dict[str, Any] = {"folds": folds, "criterion": CRITERION}
    n_planes = len(train.planes)
    need_cv = (anchor == "auto" and n_planes > 1) or drift is None or kinematics == "auto"
    k = min(folds, max(2, min(int(np.sum(train.plane == p)) for p in train.planes) // 2))
    fold_list = kfold(train, k, seed) if need_cv else []
    evidence["folds"] = k
    kin_for_structure = "identifiable" if kinematics == "auto" else kinematics
    n_anchor = 2 if anchor == "auto" and n_planes > 1 else 1
    total = 1 + n_anchor * (4 if drift is None else 1) + (2 if kinematics == "auto" else 0)
    done = 0

    def tick(label: str) -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(min(done, total), total, label)

    # 1. the noise model (and prior spread), once, on the most flexible structure
    pre_anchor = ("per-plane" if n_planes > 1 else "shared") if anchor == "auto" else anchor
    pre_cfg = replace(cfg, anchor=pre_anchor, drift_order=drift or 0)
    # two rounds: the candidates need the levels roughly (the final fit settles them to their fixed point)
    pre = fit(train, robot, pre_cfg, kin_for_structure, "lm", loss=loss, f_scale=f_scale, vce=vce, prior=prior,
              report=kin_for_structure != "nominal", max_rounds=2, history=False, quick=True)
    noise = levels_of(pre.problem)
    cfg = replace(cfg, prior_len_mm=pre.problem.config.prior_len_mm, prior_ang_deg=pre.problem.config.prior_ang_deg)
    evidence["noise"] = {"sigma_L_mm": noise.sigma_L_mm, "sigma_D_mm": noise.sigma_D_mm,
                         "sigma_q_deg": list(noise.sigma_q_deg),
                         "estimated_on": f"anchor {pre_anchor}, drift {drift or 0}, kinematics {kin_for_structure}"}
    evidence["prior"] = {"choice": prior, "prior_len_mm": cfg.prior_len_mm, "prior_ang_deg": cfg.prior_ang_deg,
                         "reason": ("empirical Bayes: the spread of the DH deviations the data determine"
                                    if prior == "auto" else "as configured")}
    tick("noise model")
    cache: dict[tuple[str, int, str], FloatArray] = {}
    fits: dict[tuple[str, int, str], tuple[CalibrationProblem, FloatArray]] = {}
    weak_of: dict[tuple[str, int], Any] = {}  # the weakly determined parameters of each structure

    def score(anc: str, order: int, kin: str) -> FloatArray:
        key = (anc, order, kin)
        if key not in cache:
            # warm start from the nearest candidate fitted so far: the same grouping one drift order lower, the same
            # structure with the kinematics of the structure search, else the noise-model fit
            near = fits.get((anc, order - 1, kin)) or fits.get((anc, order, kin_for_structure))
            f = quick_fit(train, robot, replace(cfg, anchor=anc, drift_order=order), kin, noise, loss, f_scale,
                          start_from=near or (pre.problem, pre.result.x),
                          steps=None if kin == "nominal" else CANDIDATE_STEPS,
                          # the nominal candidate's set-up fit starts from the noise-model fit's (nominal kinematics)
                          setup_from=(pre.setup_problem, pre.setup_result.x) if kin == "nominal" else None)
            cache[key] = linear_cv(f.problem, f.result.x, fold_list, loss, f_scale) if fold_list else np.zeros(0)
            fits[key] = (f.problem, f.result.x)
            if f.report is not None:
                weak_of[(anc, order)] = f.report.weak
            tick(f"anchor {anc}, drift {order}, kinematics {kin}")
        return cache[key]

    def best_drift(anc: str) -> tuple[int, dict[int, FloatArray]]:
        """Forward selection of the drift order for one anchor grouping (a higher order only while it helps)."""
        if drift is not None:
            return drift, {drift: score(anc, drift, kin_for_structure)}
        scores_d = {0: score(anc, 0, kin_for_structure)}
        best = 0
        for K in (1, 2, 3):
            scores_d[K] = score(anc, K, kin_for_structure)
            if not better(scores_d[K], scores_d[best]):
                break
            best = K
        return best, scores_d

    # anchors and drift together: a per-recording drift also shifts each plane's mean cable reading, which a
    # per-plane cable offset would absorb — so each grouping is judged at its own best drift order
    if n_planes == 1 or anchor != "auto":
        chosen_anchor = "shared" if n_planes == 1 else anchor
        order, scores_d = best_drift(chosen_anchor)
        evidence["anchor"] = ({"choice": "shared", "reason": "one plane: one anchor"} if n_planes == 1 else
                              {"choice": anchor, "reason": "set by the user"})
    else:
        per = {m: best_drift(m) for m in ("shared", "per-plane")}
        s_sh, s_pp = per["shared"][1][per["shared"][0]], per["per-plane"][1][per["per-plane"][0]]
        # a moved sensor is a claim about the set-up: it must win clearly and consistently (paired 95 % band)
        chosen_anchor = "per-plane" if better(s_pp, s_sh) and significant(s_sh - s_pp) else "shared"
        s, p = s_sh.mean(), s_pp.mean()
        reason = (f"per-plane anchors predict held-out cable lengths better ({p:.3f} mm vs {s:.3f} mm shared): "
                  "the drawstring sensor was evidently moved between recordings" if chosen_anchor == "per-plane" else
                  f"one shared anchor explains the data as well as one per plane ({s:.3f} mm vs {p:.3f} mm)")
        evidence["anchor"] = {"choice": chosen_anchor, "reason": reason, "judged_with_kinematics": kin_for_structure,
                              "cv_rmse_mm": {"shared": s_sh.tolist(), "per-plane": s_pp.tolist()},
                              "drift_order_each": {m: per[m][0] for m in per}}
        order, scores_d = per[chosen_anchor]
    if drift is None:
        evidence["drift"] = {"choice": order, "cv_rmse_mm": {str(K): v.tolist() for K, v in scores_d.items()}}
    else:
        evidence["drift"] = {"choice": drift, "reason": "set by the user"}
    if kinematics == "auto":
        scores_k = {m: score(chosen_anchor, order, m) for m in ("nominal", "identifiable")}
        # "strong" is "identifiable" without the weakly determined parameters: the same model when there are none
        f_id = fits[(chosen_anchor, order, "identifiable")]
        if not any(v.status == "weak" for v in weak_of.get((chosen_anchor, order), ())):
            scores_k["strong"] = scores_k["identifiable"]
            fits[(chosen_anchor, order, "strong")] = f_id
        else:
            scores_k["strong"] = score(chosen_anchor, order, "strong")
        # with the prior holding the weakly determined parameters, "identifiable" is the default correction;
        # "strong" (those fixed at nominal) only where CV clearly prefers it — fixing them hides their error
        # from the covariance and the predicted accuracy
        corr = "strong" if better(scores_k["strong"], scores_k["identifiable"]) else "identifiable"
        kin = corr if (better(scores_k[corr], scores_k["nominal"])
                       and significant(scores_k["nominal"] - scores_k[corr])) else "nominal"
        evidence["kinematics"] = {"choice": kin, "cv_rmse_mm": {m: v.tolist() for m, v in scores_k.items()}}
        diffs = scores_k["nominal"] - scores_k[kin]
        evidence["expected_change_mm"] = {
            "mean": float(diffs.mean()),
            "band95": list(band95(diffs)),
            "meaning": "CV estimate of how much the held-out cable RMSE drops against nominal kinematics",
        }
    else:
        kin = kinematics
        evidence["kinematics"] = {"choice": kin, "reason": "set by the user"}
    if progress is not None:
        progress(total, total, "model chosen")
    starts: dict[str, tuple[CalibrationProblem, FloatArray]] = {}
    for name, key in (("kinematic", (chosen_anchor, order, kin)), ("setup", (chosen_anchor, order, "nominal"))):
        if key in fits:
            starts[name] = fits[key]
    if "kinematic" not in starts:
        starts["kinematic"] = (pre.problem, pre.result.x)
    return ModelChoice(replace(cfg, anchor=chosen_anchor, drift_order=order), kin, evidence, noise, starts)
