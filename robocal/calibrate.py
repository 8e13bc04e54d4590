"""The calibration pipeline: split, model choice by cross-validation, identifiability, solve, report.

1. Split train/test per plane (seeded).
2. Anchor grouping (``shared`` / ``per-plane`` / ``auto``): auto compares K-fold CV cable RMSE of the
   nominal-kinematics fits of both groupings on the training data and says why.
3. Drift (``none`` / ``poly:K`` / ``auto``): auto picks the Legendre order by the same CV.
4. Identifiability at the set-up-only solution: exactly dependent DH parameters stay at nominal.
5. Kinematic model choice by CV on the training data: nominal kinematics (set-up only), the strongly
   identifiable DH subset, or all identifiable DH parameters. A kinematic fit that does not predict
   held-out folds better than nominal is not taken: "keep the nominal kinematics; the set-up was calibrated".
6. Optional MCS: select k configurations per plane on the chosen model's Jacobian, solve on those.
7. Solve with the chosen method; metrics before (nominal kinematics, set-up fitted on train) / train / test.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .data import Dataset
from .identifiability import IdentifiabilityReport, analyse, posterior_std
from .kinematics import DH_NAMES, RobotModel
from .metrics import cable_metrics, robust_sigma
from .problem import CalibrationProblem, ProblemConfig
from .solvers import get_solver
from .solvers.base import Callback, SolverResult
from .solvers.lm import solve_lm

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

KINEMATIC_MODES = ("nominal", "strong", "identifiable")


@dataclass(frozen=True)
class CalibrationOptions:
    """Everything that decides a calibration run (the CLI flags map onto these)."""

    method: str = "lm"
    anchor: str = "auto"  # shared | per-plane | auto
    drift: str = "auto"  # none | auto | poly:K
    kinematics: str = "auto"  # auto | nominal | strong | identifiable
    test_fraction: float = 0.2
    seed: int = 0
    per_plane: int | None = None  # draw this many samples per plane before splitting (benchmark protocol)
    select_k: int | None = None  # MCS: configurations per plane to keep
    index: str = "O6"
    selector: str = "exchange"  # exchange | de
    loss: str = "linear"
    f_scale: float = 3.0
    cv_folds: int = 5
    glitch_sigma: float = 5.0  # flag samples whose cable residual exceeds this many robust σ
    cv_max_per_plane: int | None = 250  # model choice on at most this many training samples per plane
    config: ProblemConfig = field(default_factory=ProblemConfig)
    solver_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.anchor not in ("shared", "per-plane", "auto"):
            raise ValueError(f"--anchor must be shared, per-plane or auto, got {self.anchor!r}")
        if not (0.0 <= self.test_fraction < 1.0):
            raise ValueError(f"--test-fraction must be in [0, 1), got {self.test_fraction}")
        if self.kinematics not in ("auto",) + KINEMATIC_MODES:
            raise ValueError(f"kinematics must be auto, nominal, strong or identifiable, got {self.kinematics!r}")
        parse_drift(self.drift)
        if self.cv_folds < 2:
            raise ValueError(f"cv_folds must be at least 2, got {self.cv_folds}")


def parse_drift(spec: str) -> int | None:
    """'none' → 0, 'poly:K' → K, 'auto' → None (decide by CV)."""
    if spec == "none":
        return 0
    if spec == "auto":
        return None
    if spec.startswith("poly:"):
        try:
            k = int(spec[5:])
        except ValueError:
            k = -1
        if 1 <= k <= 8:
            return k
    raise ValueError(f"--drift must be none, auto or poly:K with K in 1..8, got {spec!r}")


# --------------------------------------------------------------------------- splitting
def split_indices(ds: Dataset, test_fraction: float, seed: int, per_plane: int | None = None) -> tuple[IntArray, IntArray]:
    """Per-plane random split: (train, test) row indices into ``ds``; ``per_plane`` first draws that many."""
    rng = np.random.default_rng(seed)
    train: list[IntArray] = []
    test: list[IntArray] = []
    for pl in ds.planes:
        idx = np.flatnonzero(ds.plane == pl)
        perm = rng.permutation(idx)
        if per_plane is not None:
            if per_plane > perm.size:
                raise ValueError(f"plane {pl}: {per_plane} samples requested, only {perm.size} valid")
            perm = perm[:per_plane]
        n_test = int(round(test_fraction * perm.size))
        train.append(np.sort(perm[: perm.size - n_test]))
        test.append(np.sort(perm[perm.size - n_test:]))
    return np.concatenate(train).astype(np.int64), np.concatenate(test).astype(np.int64)


def kfold(ds: Dataset, k: int, seed: int) -> list[tuple[IntArray, IntArray]]:
    """Stratified (per plane) K folds: list of (train, validation) indices."""
    rng = np.random.default_rng(seed + 7919)
    fold_of = np.zeros(len(ds), dtype=int)
    for pl in ds.planes:
        idx = rng.permutation(np.flatnonzero(ds.plane == pl))
        fold_of[idx] = np.arange(idx.size) % k
    return [(np.flatnonzero(fold_of != f), np.flatnonzero(fold_of == f)) for f in range(k)]


# --------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class Fit:
    problem: CalibrationProblem  # the problem as solved (free mask = what was estimated)
    result: SolverResult
    setup_result: SolverResult  # nominal kinematics, set-up only
    setup_problem: CalibrationProblem
    report: IdentifiabilityReport | None  # None only for CV fits that skip it
    kinematics: str


def setup_only(problem: CalibrationProblem) -> CalibrationProblem:
    free = problem.free.copy()
    free[:24] = False
    return problem.with_free(free)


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
) -> Fit:
    """Set-up fit with nominal kinematics, identifiability, then the kinematic fit with ``method``.

    With ``config.auto_weights`` the block weights are variance components: σ_L and σ_D start at the robust
    residual scale of the set-up fit (never below the stated sensor noise) and are re-estimated from the
    kinematic fit's own residuals until they settle (at most three re-solves, warm-started; the history
    and iteration count cover all of them).
    """
    wcfg = replace(config, auto_weights=False)
    base = CalibrationProblem(data, robot, wcfg, plane_refs=plane_refs)
    sp = setup_only(base)
    sres = solve_lm(sp, loss=loss, f_scale=f_scale, max_iter=50)
    if config.auto_weights:
        # a block whose residual is far above the stated sensor noise (a dial that reads 0.4 mm off-plane, a
        # cable with path errors) must not dominate the fit
        s_l, s_d = _robust_sigmas(sp, sres.x, config)
        if s_l > config.sigma_L_mm * 1.05 or s_d > config.sigma_D_mm * 1.05:
            wcfg = replace(wcfg, sigma_L_mm=s_l, sigma_D_mm=s_d)
            base = CalibrationProblem(data, robot, wcfg, plane_refs=plane_refs)
            sp = setup_only(base)
            sres = solve_lm(sp, sres.x, loss=loss, f_scale=f_scale, max_iter=50)
    if kinematics == "nominal" and not report:
        return Fit(sp, sres, sres, sp, None, kinematics)
    rep = analyse(base, sres.x)
    if kinematics == "nominal":
        return Fit(sp, sres, sres, sp, rep, kinematics)
    free = rep.free.copy()
    if kinematics == "strong":
        for v in rep.weak:
            free[base.names.index(v.name)] = False
    prob = base.with_free(free)
    solver = get_solver(method)
    opts = dict(solver_options or {})
    opts.update(loss=loss, f_scale=f_scale)  # every solver takes them (the filters ignore them)
    res = solver(prob, sres.x, callback=callback, **opts)
    if config.auto_weights:
        for _ in range(3):
            s_l, s_d = _robust_sigmas(prob, res.x, config)
            now = prob.config
            if abs(s_l / now.sigma_L_mm - 1) < 0.25 and abs(s_d / now.sigma_D_mm - 1) < 0.25:
                break
            prob = CalibrationProblem(data, robot, replace(now, sigma_L_mm=s_l, sigma_D_mm=s_d),
                                      plane_refs=plane_refs).with_free(free)
            res = _chain(res, solver(prob, res.x, callback=callback, **opts))
    return Fit(prob, res, sres, sp, rep, kinematics)


def _chain(first: SolverResult, second: SolverResult) -> SolverResult:
    """One result for two consecutive solves (history renumbered, the second's start point dropped)."""
    off = first.history[-1].nit
    t_off = first.time_s
    tail = tuple(replace(h, nit=h.nit + off, time_s=h.time_s + t_off) for h in second.history[1:])
    return SolverResult(x=second.x, status=second.status, message=second.message, nit=first.nit + second.nit,
                        nfev=first.nfev + second.nfev, cost=second.cost, history=first.history + tail,
                        time_s=first.time_s + second.time_s, method=second.method)


def _robust_sigmas(prob: CalibrationProblem, x: FloatArray, config: ProblemConfig) -> tuple[float, float]:
    """Robust residual scale (1.4826·MAD) of the cable and plane blocks, floored at the stated sensor noise."""
    rc, rp = prob.predict(x)
    s_l = max(config.sigma_L_mm, robust_sigma(rc))
    s_d = config.sigma_D_mm
    if config.use_plane:
        s_d = max(config.sigma_D_mm, robust_sigma(rp))
    return s_l, s_d


def cv_rmse(data: Dataset, robot: RobotModel, config: ProblemConfig, kinematics: str, folds: list[tuple[IntArray, IntArray]],
            loss: str = "linear", f_scale: float = 3.0) -> FloatArray:
    """Held-out cable RMSE (mm, gross outliers trimmed) per fold for one model choice (LM)."""
    out = []
    for tr, va in folds:
        f = fit(data.subset(tr), robot, config, kinematics, "lm", loss=loss, f_scale=f_scale, report=False)
        rc, _ = f.problem.predict(f.result.x, data.subset(va))
        out.append(_trimmed_rms(rc))
    return np.asarray(out)


def _trimmed_rms(r: FloatArray, k: float = 5.0) -> float:
    """RMS of the residuals within k robust σ: model choice is judged on clean samples, since a few gross
    glitches (flagged separately) would otherwise decide every comparison."""
    s = robust_sigma(r)
    keep = np.abs(r - np.median(r)) <= k * max(s, 1e-9)
    return float(np.sqrt(np.mean(r[keep] ** 2)))


def _better(cand: FloatArray, ref: FloatArray, margin: float = 0.02) -> bool:
    """Take the more complex model only if it beats the simpler one on mean CV RMSE by a relative margin and
    in a majority of folds."""
    return bool(cand.mean() < ref.mean() * (1 - margin) and np.sum(cand < ref) * 2 > cand.size)


def _band95(gain: FloatArray) -> tuple[float, float]:
    """Paired fold gains: their mean and the 95 % band (t-based, small K) as (low, high)."""
    from scipy import stats

    half = float(stats.t.ppf(0.975, gain.size - 1)) * float(gain.std(ddof=1)) / np.sqrt(gain.size)
    return float(gain.mean()) - half, float(gain.mean()) + half


def _significant(gain: FloatArray) -> bool:
    """The lower end of the 95 % band of the paired fold gains is above zero."""
    return gain.size >= 2 and _band95(gain)[0] > 0


@dataclass(frozen=True)
class ModelChoice:
    config: ProblemConfig
    kinematics: str
    evidence: dict[str, Any]


def choose_model(train: Dataset, robot: RobotModel, opts: CalibrationOptions) -> ModelChoice:
    """Anchor grouping, drift order and kinematic subset by K-fold CV on the training data."""
    evidence: dict[str, Any] = {"folds": opts.cv_folds, "criterion": "held-out cable RMSE (mm) of the samples within "
                                "5 robust σ, K-fold CV on the training data"}
    cfg = opts.config
    if opts.cv_max_per_plane is not None and any(np.sum(train.plane == p) > opts.cv_max_per_plane for p in train.planes):
        # the choice is about model structure: a seeded subsample per plane decides it as well, in bounded time
        rng = np.random.default_rng(opts.seed + 104729)
        keep = np.concatenate([np.sort(rng.permutation(np.flatnonzero(train.plane == p))[: opts.cv_max_per_plane])
                               for p in train.planes])
        train = train.subset(keep)
        evidence["subsample_per_plane"] = opts.cv_max_per_plane
    n_planes = len(train.planes)
    need_cv = opts.anchor == "auto" and n_planes > 1 or opts.drift == "auto" or opts.kinematics == "auto"
    k = min(opts.cv_folds, max(2, min(int(np.sum(train.plane == p)) for p in train.planes) // 4))
    folds = kfold(train, k, opts.seed) if need_cv else []
    # anchors: judged with the kinematic model that may be fitted, or robot errors would pass for a moved sensor
    kin_for_anchor = "identifiable" if opts.kinematics in ("auto", "identifiable", "strong") else "nominal"
    if opts.kinematics == "strong":
        kin_for_anchor = "strong"
    cache: dict[tuple[str, int, str], FloatArray] = {}

    def score(anchor: str, drift: int, kin: str) -> FloatArray:
        key = (anchor, drift, kin)
        if key not in cache:
            cache[key] = cv_rmse(train, robot, replace(cfg, anchor=anchor, drift_order=drift), kin, folds,
                                 opts.loss, opts.f_scale)
        return cache[key]

    drift0 = parse_drift(opts.drift) or 0
    if n_planes == 1:
        cfg = replace(cfg, anchor="shared")
        evidence["anchor"] = {"choice": "shared", "reason": "one plane: one anchor"}
    elif opts.anchor == "auto":
        scores = {m: score(m, drift0, kin_for_anchor) for m in ("shared", "per-plane")}
        choice = "per-plane" if _better(scores["per-plane"], scores["shared"]) else "shared"
        s, p = scores["shared"].mean(), scores["per-plane"].mean()
        reason = (f"per-plane anchors predict held-out cable lengths better ({p:.3f} mm vs {s:.3f} mm shared): "
                  "the drawstring sensor was evidently moved between recordings" if choice == "per-plane" else
                  f"one shared anchor explains the data as well as one per plane ({s:.3f} mm vs {p:.3f} mm)")
        cfg = replace(cfg, anchor=choice)
        evidence["anchor"] = {"choice": choice, "reason": reason, "judged_with_kinematics": kin_for_anchor,
                              "cv_rmse_mm": {m: v.tolist() for m, v in scores.items()}}
    else:
        cfg = replace(cfg, anchor=opts.anchor)
        evidence["anchor"] = {"choice": opts.anchor, "reason": "set by the user"}
    # drift
    order = parse_drift(opts.drift)
    if order is None:
        # judged with the kinematic model that may be fitted: robot errors would hide a drift otherwise
        # forward selection: a higher order is tried only while the previous one helped
        scores_d = {0: score(cfg.anchor, 0, kin_for_anchor)}
        best = 0
        for K in (1, 2, 3):
            scores_d[K] = score(cfg.anchor, K, kin_for_anchor)
            if not _better(scores_d[K], scores_d[best]):
                break
            best = K
        cfg = replace(cfg, drift_order=best)
        evidence["drift"] = {"choice": best, "cv_rmse_mm": {str(K): v.tolist() for K, v in scores_d.items()}}
    else:
        cfg = replace(cfg, drift_order=order)
        evidence["drift"] = {"choice": order, "reason": "set by the user"}
    # kinematics
    if opts.kinematics == "auto":
        scores_k = {m: score(cfg.anchor, cfg.drift_order, m) for m in KINEMATIC_MODES}
        # a kinematic correction must win clearly: on average, in most folds, and with the paired 95 % band of
        # its gain above zero — a calibration must not come out worse than nominal on held-out data
        kin = "nominal"
        for m in ("strong", "identifiable"):
            if _better(scores_k[m], scores_k[kin]) and _significant(scores_k[kin] - scores_k[m]):
                kin = m
        evidence["kinematics"] = {"choice": kin, "cv_rmse_mm": {m: v.tolist() for m, v in scores_k.items()}}
        ref, best_s = scores_k["nominal"], scores_k[kin]
        diffs = ref - best_s
        evidence["expected_change_mm"] = {
            "mean": float(diffs.mean()),
            "band95": list(_band95(diffs)),
            "meaning": "CV estimate of how much the held-out cable RMSE drops against nominal kinematics",
        }
    else:
        kin = opts.kinematics
        evidence["kinematics"] = {"choice": kin, "reason": "set by the user"}
    return ModelChoice(cfg, kin, evidence)


# --------------------------------------------------------------------------- full run
def dh_table(model: RobotModel, nominal: RobotModel, std: FloatArray | None = None) -> list[dict[str, Any]]:
    """Per-joint calibrated DH with deltas (and standard deviations where known)."""
    rows = []
    d = model.params - nominal.params
    for i in range(6):
        row: dict[str, Any] = {"joint": i + 1}
        for j, (key, unit) in enumerate((("alpha", "deg"), ("a", "mm"), ("d", "mm"), ("theta_offset", "deg"))):
            k = 6 * j + i
            row[f"{key}_{unit}"] = float(model.params[k])
            row[f"delta_{key}_{unit}"] = float(d[k])
            if std is not None:
                row[f"std_{key}_{unit}"] = float(std[k]) if np.isfinite(std[k]) else None
        rows.append(row)
    return rows


def calibrate(ds: Dataset, robot: RobotModel, opts: CalibrationOptions | None = None,
              callback: Callback | None = None, choice: ModelChoice | None = None) -> dict[str, Any]:
    """Run the whole pipeline on a data set; returns the RESULT.json dictionary.

    ``choice`` reuses a model choice made earlier on the same training split (the benchmark shares one
    across methods); ``callback`` receives every solver iteration (return True to stop).
    """
    opts = opts or CalibrationOptions()
    get_solver(opts.method)  # validate early
    t0 = time.perf_counter()
    train_idx, test_idx = split_indices(ds, opts.test_fraction, opts.seed, opts.per_plane)
    train, test = ds.subset(train_idx), ds.subset(test_idx)
    if len(train) < 10:
        raise ValueError(f"only {len(train)} training samples; at least 10 are needed")
    if choice is None:
        choice = choose_model(train, robot, opts)
    t_choice = time.perf_counter() - t0
    cfg = choice.config
    fit_data = train
    selected_rows: list[int] | None = None
    observability: dict[str, Any] | None = None
    if opts.select_k is not None:
        from .selection_bridge import select_configurations

        sel = select_configurations(train, robot, cfg, choice.kinematics, opts.select_k, opts.index,
                                    opts.selector, opts.seed)
        fit_data = train.subset(sel["indices"])
        selected_rows = [int(r) for r in train.row[sel["indices"]]]
        observability = sel["observability"]
    t1 = time.perf_counter()
    method = "ampc" if opts.method.upper() == "M9" else opts.method
    f = fit(fit_data, robot, cfg, choice.kinematics, method, loss=opts.loss, f_scale=opts.f_scale,
            callback=callback, solver_options=opts.solver_options)
    solve_time = time.perf_counter() - t1
    x = f.result.x
    prob = f.problem
    model = prob.robot_of(x)
    # before: nominal kinematics with the set-up fitted on the same training data
    evaluate = test if len(test) else train
    rc_before, _ = f.setup_problem.predict(f.setup_result.x, evaluate)
    rc_train, rp_train = prob.predict(x)
    rc_test, _ = prob.predict(x, test) if len(test) else (np.zeros(0), None)
    std = posterior_std(prob, x)
    assert f.report is not None
    fixed = [{"name": v.name, "reason": v.reason} for v in f.report.fixed]
    if choice.kinematics == "nominal":
        fixed_names = {d["name"] for d in fixed}
        fixed += [{"name": n, "reason": "the data do not determine the kinematics better than nominal "
                   "(cross-validation); kept at nominal"} for n in DH_NAMES if n not in fixed_names]
    elif choice.kinematics == "strong":
        fixed += [{"name": v.name, "reason": v.reason + "; fixed: CV preferred the model without it"} for v in f.report.weak]
    setup = prob.setup_of(x)
    glitches = flag_glitches(prob, x, train, test, opts.glitch_sigma)
    result: dict[str, Any] = {
        "robocal_version": _version(),
        "robot": robot.name,
        "method": opts.method,
        "dh": model.to_dict()["dh"],
        "dh_table": dh_table(model, robot, std[:24]),
        "anchors": list(setup.anchors),
        "planes": list(setup.planes),
        "drift": {"order": cfg.drift_order, "coefficients_mm": setup.drift,
                  "span_mm": _drift_span(prob, x),
                  "order_span": {pl: list(v) for pl, v in prob.order_span.items()},
                  "basis": "Legendre P1..PK of the sample order scaled to [-1, 1] over order_span"},
        "base_transform": setup.base,
        "fixed_parameters": fixed,
        "weak_parameters": [{"name": v.name, "reason": v.reason} for v in f.report.weak],
        "identifiability": {
            "condition": f.report.condition,
            "report_markdown": f.report.markdown(),
            "verdicts": [v.to_dict() for v in f.report.verdicts],
        },
        "model_selection": {"anchor": cfg.anchor, "drift_order": cfg.drift_order, "kinematics": choice.kinematics,
                            "evidence": choice.evidence},
        "summary": summary_text(choice),
        "metrics": {
            "before": cable_metrics(rc_before),
            "train": cable_metrics(rc_train),
            "test": cable_metrics(rc_test) if len(test) else None,
            "train_plane_rms_mm": float(np.sqrt(np.mean(rp_train**2))),
        },
        "iterations": int(f.result.nit),
        "status": int(f.result.status),
        "message": f.result.message,
        "time_s": float(time.perf_counter() - t0),
        "solve_time_s": float(solve_time),
        "model_selection_time_s": float(t_choice),
        "history": [h.to_dict() for h in f.result.history],
        "n_train": len(fit_data),
        "n_test": len(test),
        "train_rows": _rows(train),
        "test_rows": _rows(test),
        "residuals": {
            "evaluated_on": "test" if len(test) else "train",
            "before_mm": rc_before.tolist(),
            "after_mm": (rc_test if len(test) else rc_train).tolist(),
        },
        "config": {k: v for k, v in cfg.__dict__.items() if k != "dh_free"},
        "data_issues": [i.to_dict() for i in ds.issues] + glitches,
        "source": ds.source,
    }
    if selected_rows is not None:
        result["selected_rows"] = selected_rows
        result["observability"] = observability
    return result


def flag_glitches(prob: CalibrationProblem, x: FloatArray, train: Dataset, test: Dataset,
                  threshold: float = 5.0) -> list[dict[str, Any]]:
    """Robust residual screening after the fit: every sample whose cable residual exceeds ``threshold`` robust σ
    (1.4826·MAD of the training residuals) is listed with its residual and a reason; nothing is dropped."""
    rc_tr, _ = prob.predict(x)
    sigma = robust_sigma(rc_tr)
    sigma = max(sigma, 1e-6)
    out: list[dict[str, Any]] = []
    for part, ds in (("train", train), ("test", test)):
        if not len(ds):
            continue
        rc = rc_tr if part == "train" else prob.predict(x, ds)[0]
        z = rc / sigma
        for i in np.flatnonzero(np.abs(z) > threshold):
            d: dict[str, Any] = {
                "row": int(ds.row[i]), "column": "L",
                "message": (f"cable residual {rc[i]:+.3f} mm = {abs(z[i]):.1f} robust σ (σ = {sigma:.3f} mm) after the "
                            f"fit ({part} sample): a gross reading error — cable snag or slack, a mistyped value, or the "
                            "tool not settled on the plane; re-measure this pose"),
                "excluded": False, "kind": "glitch", "residual_mm": float(rc[i]), "sigma_units": float(abs(z[i])),
                "plane": str(ds.plane[i]), "q_deg": [float(v) for v in ds.q_deg[i]],
            }
            if ds.sheet[i]:
                d["sheet"] = str(ds.sheet[i])
            out.append(d)
    return out


def _rows(ds: Dataset) -> list[dict[str, Any]]:
    return [{"row": int(r), **({"sheet": str(s)} if s else {})} for r, s in zip(ds.row, ds.sheet, strict=True)]


def _drift_span(prob: CalibrationProblem, x: FloatArray) -> dict[str, float]:
    K = prob.config.drift_order
    if not K:
        return {}
    from numpy.polynomial import legendre

    s = np.linspace(-1, 1, 201)
    V = legendre.legvander(s, K)[:, 1:]
    out = {}
    for j, pl in enumerate(prob.plane_labels):
        c = x[prob.i_drift + K * j: prob.i_drift + K * (j + 1)]
        curve = V @ c
        out[pl] = float(curve.max() - curve.min())
    return out


def summary_text(choice: ModelChoice) -> str:
    """What the data determine, in plain language."""
    ev = choice.evidence
    parts = [ev["anchor"]["reason"].capitalize() + "."] if "reason" in ev.get("anchor", {}) else []
    if choice.kinematics == "nominal":
        parts.append("Keep the nominal kinematics; the set-up was calibrated: on held-out folds no kinematic "
                     "correction predicted the cable lengths better than the nominal model.")
    else:
        ch = ev.get("expected_change_mm")
        if ch:
            parts.append(f"The kinematic correction is expected to lower the held-out cable RMSE by "
                         f"{ch['mean']:.3f} mm (95% band {ch['band95'][0]:.3f} to {ch['band95'][1]:.3f} mm).")
        else:
            parts.append(f"Kinematic parameters estimated ({choice.kinematics} subset, chosen by the user).")
    if choice.config.drift_order:
        parts.append(f"A drift of order {choice.config.drift_order} along each recording was modelled "
                     "(sensor set-up only; not in the exported kinematics).")
    return " ".join(parts)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("robocal")
    except Exception:  # noqa: BLE001 - metadata missing in a source checkout
        return "0+unknown"
