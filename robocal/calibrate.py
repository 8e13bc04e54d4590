"""The calibration pipeline: screen, split, model choice, (optional) pose selection, final fit, report.

1. Screen the planes: a plane with fewer than ``MIN_PLANE_POSES`` distinct poses cannot determine its own
   orientation and offset (let alone an anchor): it is left out and reported (none left: refused).
2. Split train/test per plane (seeded).
3. Model choice on the training data (:mod:`robocal.modelchoice`): anchor grouping, drift order, kinematic
   subset by (linearised) K-fold CV; the noise model and the DH prior spread by variance components.
4. Optional MCS: select k configurations per plane on the chosen model's Jacobian (:mod:`robocal.mcs`).
5. Final fit (:func:`robocal.estimate.fit`): robust loss on the whitened residuals by default, the variance
   components (cable, dial, joint repeatability) and the prior spread re-estimated on this fit to their fixed
   point, then the chosen method. With ``exclude_outliers`` the samples flagged as gross glitches are left out
   and the fit redone until no new one is flagged (at most ``max_excluded`` of the training samples; a sample's
   dial reading stays in).
6. Metrics before (nominal kinematics, set-up fitted on train) / train / test and the glitches, on that fit.
7. The exported model (``refit_all``, LM): the same model refit on every sample (:func:`robocal.estimate.refit`),
   warm-started; the estimated noise with its redundancy, the parameter covariance and the predicted TCP accuracy
   are those of the exported model (``final_fit`` says which samples it rests on).
8. Model adequacy (:mod:`robocal.adequacy`, RESULT.json ``adequacy``): every residual block of the training fit of
   step 6 and of its prediction of the held-out samples against the noise model; where a block is not explained,
   the exported model's predicted accuracy is widened by that module's rule (``accuracy.widened``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from . import __version__
from .accuracy import parameter_covariance, predicted_accuracy, with_prior_variance
from .adequacy import adequacy_dict, check_blocks, widened_accuracy
from .data import DataIssue, Dataset
from .estimate import KINEMATIC_MODES, LOSSES, PRIOR_MODES, Fit, chain, fit, free_mask, refit, setup_only  # noqa: F401
from .geometry import drift_basis
from .glitches import cable_residual, cable_z, exclude_glitches, glitch_issues
from .kinematics import N_DH, N_KIN, RobotModel
from .metrics import GLITCH_SIGMA, cable_metrics, robust_sigma, within_robust
from .modelchoice import ModelChoice, band95, better, kfold, significant  # noqa: F401 - re-exported
from .modelchoice import choose_model as _choose_model
from .modelform import model_section, nearest_standard_dh
from .noise import VCE_METHODS, levels_of
from .problem import CalibrationProblem, ProblemConfig
from .result import SCHEMA_VERSION
from .solvers import resolve_method  # noqa: F401 - re-exported (M9 = MCS + AMPC)
from .solvers.base import Callback

if TYPE_CHECKING:
    from .mcs import Selection

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_PLANE_POSES = 10  # distinct poses a plane needs to take part (3 plane + 4 anchor parameters, and CV folds)
MAX_EXCLUDED_CAP = 0.5  # --max-excluded may not exceed this share of the training samples
POSE_DECIMALS = 6  # joint angles equal to this many decimals (deg) count as the same pose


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
    loss: str = "tukey"  # robust on the whitened residuals (soft-L1, then Tukey's biweight): glitches get weight 0
    f_scale: float = 3.0  # in σ units of the whitened residuals
    cv_folds: int = 5
    glitch_sigma: float = GLITCH_SIGMA  # flag samples whose standardised cable residual exceeds this many robust σ
    exclude_outliers: bool = False  # leave flagged samples out and refit until none is new
    refit_all: bool = True  # after the held-out check, refit the chosen model on train + test for the exported model
    max_excluded: float = 0.1  # at most this share of the training samples may be excluded as glitches
    vce: str = "forstner"  # variance components: forstner | ml
    # DH prior spread: fixed (the config's manufacturing tolerance, 2 mm / 0.5°) | auto (empirical Bayes). fixed is
    # the default since the tilt model: on the tilted rig the EB spread (0.05–0.12° for a true 0.15°) shrank the
    # kinematics and the prediction was 1.5x optimistic (benchmarks/bench_accuracy.py, docs/benchmarks-accuracy.md)
    prior: str = "fixed"
    cv_max_per_plane: int | None = None  # kept for callers of the earlier API; the linearised CV needs no subsample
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
        if self.loss not in LOSSES:
            raise ValueError(f"--loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if not (np.isfinite(self.f_scale) and self.f_scale > 0):
            raise ValueError(f"f_scale must be a positive number, got {self.f_scale!r}")
        if not (np.isfinite(self.glitch_sigma) and self.glitch_sigma > 0):
            raise ValueError(f"glitch_sigma must be a positive number, got {self.glitch_sigma!r}")
        if not (0.0 < self.max_excluded <= MAX_EXCLUDED_CAP):
            raise ValueError(f"--max-excluded must be in (0, {MAX_EXCLUDED_CAP}] (a share of the training samples), "
                             f"got {self.max_excluded!r}")
        if self.vce not in VCE_METHODS:
            raise ValueError(f"vce must be one of {', '.join(VCE_METHODS)}, got {self.vce!r}")
        if self.prior not in PRIOR_MODES:
            raise ValueError(f"--prior must be one of {', '.join(PRIOR_MODES)}, got {self.prior!r}")
        if self.select_k is not None and self.select_k < 1:
            raise ValueError(f"--select must be at least 1 configuration per plane, got {self.select_k}")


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


# --------------------------------------------------------------------------- screening and splitting
def screen_planes(ds: Dataset, minimum: int = MIN_PLANE_POSES) -> tuple[Dataset, list[DataIssue]]:
    """Leave out the planes with fewer than ``minimum`` distinct poses (issues say which and why); refuse data
    in which no plane has enough."""
    issues: list[DataIssue] = []
    keep: list[str] = []
    counts: dict[str, tuple[int, int]] = {}
    for pl in ds.planes:
        sel = ds.plane == pl
        distinct = int(np.unique(np.round(ds.q_deg[sel], POSE_DECIMALS), axis=0).shape[0])
        counts[pl] = (int(sel.sum()), distinct)
        if distinct >= minimum:
            keep.append(pl)
            continue
        n_s = counts[pl][0]
        what = f"{n_s} sample{'s' if n_s != 1 else ''}" + (f", {distinct} distinct poses" if distinct != n_s else "")
        issues.append(DataIssue(row=0, column="plane", kind="plane_left_out", excluded=True,
                                message=f"plane {pl}: {what}; a plane needs at least {minimum} distinct poses to be "
                                        "calibrated, so it was left out of the fit"))
    if not keep:
        detail = "; ".join(f"plane {pl}: {n} samples, {d} distinct poses" for pl, (n, d) in counts.items())
        raise ValueError(f"too few distinct poses to determine the set-up ({detail}); each plane needs at least "
                         f"{minimum} distinct poses")
    out = ds if len(keep) == len(ds.planes) else ds.plane_subset(keep)
    return out, issues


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


def choose_model(train: Dataset, robot: RobotModel, opts: CalibrationOptions, progress: Any = None) -> ModelChoice:
    """The model choice of :mod:`robocal.modelchoice` with the options of a calibration run."""
    return _choose_model(train, robot, anchor=opts.anchor, drift=parse_drift(opts.drift), kinematics=opts.kinematics,
                         config=opts.config, folds=opts.cv_folds, seed=opts.seed, loss=opts.loss, f_scale=opts.f_scale,
                         prior=opts.prior, vce=opts.vce, progress=progress)


# --------------------------------------------------------------------------- full run
def dh_table(model: RobotModel, nominal: RobotModel, std: FloatArray | None = None) -> list[dict[str, Any]]:
    """Per-joint calibrated DH with deltas (and standard deviations where known); ``std`` (24,) or (30,) in
    KIN_NAMES order. The tilt β (``beta_deg``, ``delta_beta_deg``, ``std_beta_deg``) is added to every row when the
    model has one (a β the fit could move, or a non-zero one)."""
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
        if model.has_tilt or nominal.has_tilt or (std is not None and std.size > N_DH and np.any(np.isfinite(std[N_DH:]))):
            k = N_DH + i  # Hayati's tilt, where the model has one
            row["beta_deg"] = float(model.beta_deg[i])
            row["delta_beta_deg"] = float(model.beta_deg[i] - nominal.beta_deg[i])
            if std is not None and std.size > k and np.isfinite(std[k]):  # absent where not estimated
                row["std_beta_deg"] = float(std[k])
        rows.append(row)
    return rows


def training_positions(ds: Dataset, opts: CalibrationOptions) -> IntArray:
    """Positions in ``ds`` (K,) of the training samples :func:`calibrate` fits on with ``opts`` (its plane screening
    and split): a selection made beforehand on ``ds.subset(training_positions(ds, opts))`` can be reused."""
    screened, _ = screen_planes(ds)
    base = np.flatnonzero(np.isin(ds.plane, list(screened.planes))) if len(screened) != len(ds) else np.arange(len(ds))
    train_idx, _ = split_indices(screened, opts.test_fraction, opts.seed, opts.per_plane)
    return np.asarray(base[train_idx], dtype=np.int64)


def calibrate(ds: Dataset, robot: RobotModel, opts: CalibrationOptions | None = None,
              callback: Callback | None = None, choice: ModelChoice | None = None,
              progress: Any = None, selection: Selection | None = None) -> dict[str, Any]:
    """Run the whole pipeline on a data set; returns the RESULT.json dictionary.

    ``choice`` reuses a model choice made earlier on the same training split (the benchmark shares one
    across methods); ``callback`` receives every solver iteration (return True to stop); ``progress(done,
    total, label)`` follows the model choice. ``selection`` (with ``opts.select_k``) reuses an MCS selection made
    earlier by :func:`robocal.mcs.select` on this run's training samples with this model and these settings (the
    wizard's preview); one made on anything else is refused (ValueError naming why), never silently used.
    """
    opts = opts or CalibrationOptions()
    solver_name, needs_selection = resolve_method(opts.method)
    if needs_selection and opts.select_k is None:
        raise ValueError("method M9 is MCS + AMPC: give the number of configurations per plane to select (--select K)")
    t0 = time.perf_counter()
    ds_all = ds
    ds, plane_issues = screen_planes(ds)
    train_idx, test_idx = split_indices(ds, opts.test_fraction, opts.seed, opts.per_plane)
    train, test = ds.subset(train_idx), ds.subset(test_idx)
    if len(train) < 10:
        raise ValueError(f"only {len(train)} training samples; at least 10 are needed")
    if choice is None:
        choice = choose_model(train, robot, opts, progress)
    t_choice = time.perf_counter() - t0
    cfg = choice.config
    fit_data = train
    selected_rows: list[int] | None = None
    observability: dict[str, Any] | None = None
    if selection is not None and opts.select_k is None:
        raise ValueError("a selection was given but no number of configurations per plane (--select K)")
    if opts.select_k is not None:
        from .mcs import select

        start = choice.starts.get("kinematic")
        start = start if start is not None and start[0].n_samples == len(train) else None
        if selection is not None:
            why = selection.matches(train, opts.select_k, opts.index, opts.selector, opts.seed)
            if why is None and start is not None:
                names = tuple(start[0].names[i] for i in np.flatnonzero(start[0].free))
                if names != selection.names:
                    why = "the selection was made for another kinematic model than this run's model choice"
            if why is not None:
                raise ValueError(f"cannot reuse the selection: {why}; select again")
            sel = selection
        else:
            sel = select(train, robot, cfg, choice.kinematics, opts.select_k, index=opts.index,
                         selector=opts.selector, seed=opts.seed, noise=choice.noise, start=start)
        fit_data = train.subset(sel.indices)
        selected_rows = [int(r) for r in train.row[sel.indices]]
        observability = sel.observability()
    t1 = time.perf_counter()
    prior_ref = (opts.config.prior_len_mm, opts.config.prior_ang_deg)

    def final_fit(data: Dataset, cb: Callback | None, start: Fit | None,
                  out: NDArray[np.bool_] | None = None) -> Fit:
        return fit(data, robot, cfg, choice.kinematics, solver_name, loss=opts.loss, f_scale=opts.f_scale, callback=cb,
                   cable_out=out,
                   prior_ref=prior_ref,
                   solver_options=opts.solver_options, vce=opts.vce, prior=opts.prior,
                   noise=levels_of(start.problem) if start else choice.noise,
                   start_from=(start.problem, start.result.x) if start else choice.starts.get("kinematic"),
                   setup_from=(start.setup_problem, start.setup_result.x) if start else choice.starts.get("setup"))

    f = final_fit(fit_data, callback, None)
    excluded = np.zeros(len(fit_data), dtype=bool)
    exclusion: dict[str, Any] | None = None
    if opts.exclude_outliers:
        excluded, exclusion, f = exclude_glitches(f, fit_data, opts.max_excluded, opts.glitch_sigma,
                                                  lambda out, start: final_fit(fit_data, None, start, out))
    solve_time = time.perf_counter() - t1
    x = f.result.x
    prob = f.problem
    model = prob.robot_of(x)
    # glitches of every sample (training rows left out included), on the final model
    z_fit = cable_z(prob, x, fit_data)
    ref = z_fit[~excluded]  # the scale of the samples the fit kept
    scale = max(robust_sigma(ref), 1e-9)
    z_test = cable_z(prob, x, test) if len(test) else np.zeros(0)
    test_glitch = ~within_robust(z_test, opts.glitch_sigma, ref)
    fit_glitch = ~within_robust(z_fit, opts.glitch_sigma, ref)
    # metrics on the held-out samples that are not gross glitches (those are data issues, listed and counted)
    scored = test.subset(~test_glitch) if len(test) else test
    evaluate = scored if len(scored) else fit_data.subset(~excluded & ~fit_glitch)
    rc_before, _ = f.setup_problem.sample_residuals(f.setup_result.x, evaluate)
    rc_train, rp_train = prob.sample_residuals(x)
    rc_train = rc_train[~fit_glitch]
    rc_test, _ = prob.sample_residuals(x, scored) if len(scored) else (np.zeros(0), None)
    rc_test_all, _ = prob.sample_residuals(x, test) if len(test) else (np.zeros(0), None)
    glitches = glitch_issues(fit_data, z_fit / scale, cable_residual(prob, x, fit_data), fit_glitch, excluded, "train")
    glitches += glitch_issues(test, z_test / scale, cable_residual(prob, x, test), test_glitch,
                               test_glitch & opts.exclude_outliers, "test")
    validation = f
    # model adequacy of the fit on the training rows and of its prediction of the held-out rows
    on_test = f.problem.for_data(scored, x) if len(scored) else (None, None)
    checks = check_blocks(f.problem, x, *on_test)
    final_info: dict[str, Any] = {"fitted_on": "selected" if opts.select_k is not None else "train",
                                  "n_samples": int(len(fit_data) - excluded.sum())}
    if not opts.refit_all:
        final_info["why"] = "the refit on all samples was turned off (--train-only)"
    elif not len(test):
        final_info["why"] = "no samples were held out: the training samples are all the samples"
    elif opts.select_k is not None:
        final_info["why"] = "the MCS selection is the measurement plan this method calibrates from"
    elif solver_name != "lm":
        final_info["why"] = (f"the refit is the LM pipeline's; {opts.method} is kept as it fitted the training "
                             "samples (a method comparison)")
    if "why" not in final_info:
        # the held-out check above scored the fit on the training rows; the exported model is the same model choice
        # refit on every sample (the flagged ones left out as in the training fit), warm-started from that fit
        t2 = time.perf_counter()
        both = np.concatenate([train_idx, test_idx])
        order = np.argsort(both)
        all_data = ds.subset(both[order])
        out = np.concatenate([excluded, test_glitch & opts.exclude_outliers])[order]
        f = refit(f, all_data, loss=opts.loss, f_scale=opts.f_scale, cable_out=out if out.any() else None,
                  solver_options=opts.solver_options)
        x, prob = f.result.x, f.problem
        model = prob.robot_of(x)
        solve_time += time.perf_counter() - t2
        final_info = {"fitted_on": "train+test", "n_samples": int(len(all_data) - out.sum()),
                      "iterations": int(f.result.nit), "status": int(f.result.status), "message": f.result.message,
                      "time_s": float(time.perf_counter() - t2),
                      "validation_dh": validation.problem.robot_of(validation.result.x).to_dict()["dh"]}
    final_info["meaning"] = (
        "the exported model (dh, set-up, noise, covariance, accuracy) is the chosen model fitted on "
        + {"train+test": "every sample, training and held-out (flagged glitches left out as in training); metrics, "
                         "residuals and iterations/history are those of the fit on the training samples alone "
                         "(validation_dh), scored on the held-out samples",
           "train": "the training samples, the fit the metrics score",
           "selected": "the selected training samples (MCS), the fit the metrics score"}[final_info["fitted_on"]])
    cov = parameter_covariance(prob, x)
    std = np.full(prob.n_params, np.inf)
    std[np.flatnonzero(prob.free)] = cov.std()
    assert f.report is not None
    # parameters the "strong" model holds at nominal although the data see them: their error is the prior's
    held = [v.name for v in f.report.weak] if choice.kinematics == "strong" else []
    accuracy = widened_accuracy(predicted_accuracy(prob, x, with_prior_variance(cov, held, prob), ds.q_deg), checks)
    if held:
        accuracy["held_at_nominal"] = held
    fixed = [{"name": v.name, "reason": v.reason} for v in f.report.fixed]
    if choice.kinematics == "nominal":
        fixed_names = {d["name"] for d in fixed}
        fixed += [{"name": n, "reason": "the data do not determine the kinematics better than nominal "
                   "(cross-validation); kept at nominal"} for n, kin in zip(prob.names, prob.is_dh, strict=True)
                  if kin and n not in fixed_names]
    elif choice.kinematics == "strong":
        fixed += [{"name": v.name, "reason": v.reason + "; fixed: CV preferred the model without it"} for v in f.report.weak]
    setup = prob.setup_of(x)
    robot_json = model.to_dict()
    standard: dict[str, Any] | None = None
    if model.has_tilt:  # what a DH-only format gets: the nearest standard DH, and what leaving the tilts out costs
        nearest, cost = nearest_standard_dh(model, ds.q_deg)
        standard = {"dh": nearest.to_dict()["dh"], **cost,
                    "meaning": "the standard DH table (no tilt) closest to the calibrated model over the samples it "
                               "was fitted on; tcp_rms_mm / tcp_max_mm: the TCP position difference that remains "
                               "there, what a DH-only export loses"}
    if exclusion is not None:
        exclusion["test_rows_excluded"] = int(np.sum(test_glitch)) if opts.exclude_outliers else 0
    ms_evidence = dict(choice.evidence)
    result: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "robocal_version": __version__,
        "robot": robot.name,
        "method": opts.method,
        "dh": robot_json["dh"],
        "dh_table": dh_table(model, robot, std[:N_KIN]),
        "model": model_section(model, std[:N_KIN], prob.free[:N_KIN]),
        # the robot's fixed frames the calibration used (a URDF's base link below joint 1; a tool), where it has them
        **({"robot_base": robot_json["base"]} if model.has_base else {}),
        **({"robot_tool": robot_json["tool"]} if model.has_tool else {}),
        **({"standard_dh": standard} if standard is not None else {}),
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
                            "prior": {"choice": opts.prior, "prior_len_mm": prob.config.prior_len_mm,
                                      "prior_ang_deg": prob.config.prior_ang_deg},
                            "evidence": ms_evidence},
        "summary": summary_text(choice),
        "noise": f.noise.to_dict() if f.noise is not None else None,
        "accuracy": accuracy,
        "adequacy": adequacy_dict(checks),
        "covariance": cov.to_dict(),
        "metrics": {
            "before": cable_metrics(rc_before),
            "train": cable_metrics(rc_train),
            "test": cable_metrics(rc_test) if len(scored) else None,
            "test_all": cable_metrics(rc_test_all) if len(test) else None,
            "train_plane_rms_mm": float(np.sqrt(np.mean(rp_train**2))),
            "glitches_left_out": {"train": int(np.sum(fit_glitch)), "test": int(np.sum(test_glitch))},
            "meaning": "cable-length residual (mm); before = nominal kinematics with the set-up fitted on the "
                       "training data; before/train/test leave out the samples flagged as gross glitches "
                       "(data_issues), test_all keeps every held-out sample",
        },
        "iterations": int(validation.result.nit),
        "status": int(validation.result.status),
        "message": validation.result.message,
        "time_s": float(time.perf_counter() - t0),
        "solve_time_s": float(solve_time),
        "model_selection_time_s": float(t_choice),
        "history": [h.to_dict() for h in validation.result.history],
        "final_fit": final_info,
        "n_train": int(len(fit_data)),
        "n_test": int(len(test)),
        "train_rows": _rows(fit_data),
        "test_rows": _rows(scored),
        "residuals": {
            "evaluated_on": "test" if len(scored) else "train",
            "before_mm": rc_before.tolist(),
            "after_mm": (rc_test if len(scored) else rc_train).tolist(),
        },
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items() if k != "dh_free"},
        "data_issues": [i.to_dict() for i in ds_all.issues] + [i.to_dict() for i in plane_issues] + glitches,
        "source": ds.source,
    }
    if exclusion is not None:
        result["exclusion"] = exclusion
    if selected_rows is not None:
        result["selected_rows"] = selected_rows
        result["observability"] = observability
    return result


def _rows(ds: Dataset) -> list[dict[str, Any]]:
    """``train_rows``/``test_rows``: each sample's 1-based data ``row``, its ``line`` as the user's editor or
    spreadsheet shows it, and its sheet (XLSX)."""
    return [{"row": int(r), "line": int(n), **({"sheet": str(s)} if s else {})}
            for r, n, s in zip(ds.row, ds.line, ds.sheet, strict=True)]


def _drift_span(prob: CalibrationProblem, x: FloatArray) -> dict[str, float]:
    K = prob.config.drift_order
    if not K:
        return {}
    V = drift_basis(np.linspace(-1, 1, 201), K)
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
