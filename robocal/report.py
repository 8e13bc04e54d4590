"""What a calibration result says, in words a technician reads: the verdict and the tables of a
:class:`~robocal.result.CalibrationResult` as one :class:`~robocal.render.Document`, which the CLI (text), the
recorder (markdown), the HTML report and the app pages (tables) render. Units in every header; ``—`` where there
is no value; the paper's references only in footnotes and tooltips.

The verdict (:func:`outcome`) is one of three outcomes, decided in this order:

1. **set-up problem** when any of these holds (each gives its reason in words; the short names in brackets make
   the headline):

   - (too many gross reading errors) the exclusion cap was reached (``exclusion.cap_reached``): more readings look
     like gross errors than ``--max-excluded`` allows; or gross reading errors (``metrics.glitches_left_out``,
     train + test) are more than :data:`GLITCH_SHARE` of the samples;
   - (anchor moved between planes) per-plane anchors chosen by cross-validation, one shared anchor predicting the
     held-out cable lengths more than :data:`ANCHOR_MOVED` times worse (``evidence.anchor.cv_rmse_mm``), and no
     kinematic correction supported (when one is supported anyway, the moved anchor is a note, not a problem: the
     per-plane anchors absorbed it);
   - (plane orientation mismatch) the dial scatter estimated on the fit (``noise.sigma_D_mm``) is more than
     :data:`NOISE_RATIO` times the dial's stated noise: the readings do not lie on flat planes (a plane's
     orientation does not match, samples under the wrong plane label, the tool not touching the plane);
   - (readings far above the sensor noise) the cable scatter estimated on the fit (``noise.sigma_L_mm``) is more
     than :data:`NOISE_RATIO` times the sensor's stated noise: the residuals after the fit are far above what the
     sensor does — something in the set-up changed during the recording.

   The two noise rules do not apply when the nominal kinematics were kept (by hand, or because no correction was
   supported): then the robot's kinematic error is in the residuals, expected scatter, not a set-up fault.

2. **kinematics corrected (expected gain X mm, band …)** when the kinematics are not nominal and there is a gain:
   chosen by cross-validation, X is ``model_selection.evidence.expected_change_mm`` (the expected drop of the
   held-out cable RMSE against nominal, with its 95 % band); with the kinematic model set by hand, X is the
   measured drop on the held-out samples (``metrics.before`` − ``metrics.test``), which must be positive.

3. **no correction supported — the robot matches its nominal model within Z mm on these data** otherwise, Z the
   held-out cable RMSE with nominal kinematics (``metrics.before``; the training samples when there is no test
   set).

numpy/stdlib only (through :mod:`robocal.render`); no plotting. Longer than ~500 lines on purpose: the verdict and
every table of a result live here, so that no consumer builds its own.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .kinematics import DH_KINDS, KIN_NAMES
from .render import (
    NO_VALUE,
    Block,
    Bullets,
    Column,
    Document,
    Paragraph,
    Section,
    Table,
    fmt,
    sig,
    to_html,
    to_markdown,
    to_text,
)
from .result import CalibrationResult, DataIssueRecord
from .solvers import PAPER_IDS

GLITCH_SHARE = 0.10  # more gross reading errors than this share of the samples: a set-up problem
NOISE_RATIO = 10.0  # estimated scatter above this many times the stated sensor noise: a set-up problem
ANCHOR_MOVED = 2.0  # one shared anchor this many times worse (CV) than one per plane: the anchor moved

CORRECTED, NOMINAL, SETUP = "corrected", "nominal", "setup"
LABELS = {CORRECTED: "kinematics corrected", NOMINAL: "no correction supported", SETUP: "set-up problem"}
TONE = {CORRECTED: "good", NOMINAL: "info", SETUP: "bad"}

__all__ = [
    "ANCHOR_MOVED", "CORRECTED", "GLITCH_SHARE", "LABELS", "NOISE_RATIO", "NOMINAL", "SETUP", "Outcome",
    "acceptance", "accuracy_text", "adequacy_table", "adequacy_text", "anchors_table", "dh_table", "document", "facts_table", "glitch_table",
    "issues_table", "method_label", "metrics_table", "noise_table", "outcome", "parameter_table", "param_words",
    "planes_table", "render_html", "render_markdown", "render_text", "runs_table", "setup_problems",
    "solver_words",
]  # fmt: skip

_METHOD_IDS = {v: k for k, v in PAPER_IDS.items()}
_UNIT = {"alpha": "deg", "a": "mm", "d": "mm", "theta": "deg"}
_SYMBOL = {"alpha": "α", "a": "a", "d": "d", "theta": "θ"}
_DIGITS = {"deg": 4, "mm": 3}


# --------------------------------------------------------------------------------------------- words
def method_label(method: str) -> str:
    """``lm`` → ``LM (M3)``, ``mcs-ampc`` → ``MCS-AMPC (M9)``."""
    pid = _METHOD_IDS.get(method.lower())
    return f"{method.upper()} ({pid})" if pid else method.upper()


def _dh_word(name: str) -> str:
    """``theta2`` → θ2; a Hayati tilt in words: ``beta2`` → β2 (joint 3 axis tilt about y)."""
    b = re.fullmatch(r"beta(\d)", name)
    if b:
        return f"β{b.group(1)} (joint {int(b.group(1)) + 1} axis tilt about y)"
    m = re.fullmatch(r"(alpha|a|d|theta)(\d)", name)
    return f"{_SYMBOL[m.group(1)]}{m.group(2)}" if m else name


_SETUP_WORDS: tuple[tuple[str, str], ...] = (
    (r"plane\[([^\]]+)\]\.offset", r"plane \1 position"),
    (r"plane\[([^\]]+)\]\.t[12]", r"plane \1 tilt"),
    (r"anchor\[shared\]\.([xyz])", r"anchor \1"),
    (r"anchor\[([^\]]+)\]\.([xyz])", r"anchor \2 (\1)"),
    (r"cable_offset\[shared\]", "cable offset"),
    (r"cable_offset\[([^\]]+)\]", r"cable offset (\1)"),
    (r"drift\[([^\]]+)\]\.\d+", r"cable drift of \1"),
    (r"base\.r([xyz])", r"tracker-frame rotation \1"),
    (r"base\.([xyz])", r"tracker-frame position \1"),
    (r"\b(alpha|theta|beta)(\d)\b", "DH"),
)


def param_words(text: str) -> str:
    """Parameter names in a sentence as a technician reads them: ``theta2`` → θ2, ``plane[P1].t1`` → plane P1
    tilt, ``cable_offset[shared]`` → cable offset; "held near nominal by the prior" → "held near nominal"."""
    for pat, rep in _SETUP_WORDS:
        if rep == "DH":
            text = re.sub(pat, lambda m: _dh_word(m.group(0)), text)
        else:
            text = re.sub(pat, rep, text)
    # a plane's two tilt angles read the same in words: name them once
    text = re.sub(r"\b(plane \S+ tilt)(, \1\b)+", r"\1", text)
    return text.replace(" by the prior", "")


def solver_words(status: int, stopped_by_operator: bool | None = None) -> str:
    """The solver's status code in words (the raw message stays in RESULT.json)."""
    if stopped_by_operator or status == -1:
        return "stopped by the operator (best point so far)"
    return {1: "converged (the error stopped decreasing)", 2: "converged (the parameters stopped changing)",
            3: "converged (no better direction left)", 0: "stopped at the iteration limit (may not be final)",
            -2: "failed"}.get(status, f"finished with status {status}")


def _where(i: DataIssueRecord) -> str:
    sheet = f"sheet {i.sheet}, " if i.sheet else ""
    if i.row <= 0:
        return f"{sheet}whole file" if sheet else "whole file"
    return f"{sheet}line {i.line}" if i.line is not None else f"{sheet}data row {i.row}"


_KIND_WORDS = {"invalid": "invalid value", "duplicate": "duplicate", "outlier": "suspect value",
               "out_of_range": "out of range", "unit": "unit", "format": "format", "plane_left_out": "plane left out",
               "glitch": "likely data-entry error", "suspect": "suspect value"}


def acceptance(test_rmse_mm: float | None, threshold_mm: float) -> tuple[bool | None, str]:
    """(passed, sentence) of the acceptance test: held-out cable RMSE against the threshold (mm)."""
    if test_rmse_mm is None or not np.isfinite(test_rmse_mm):
        return None, "no held-out test samples: the acceptance test cannot be evaluated"
    ok = bool(test_rmse_mm <= threshold_mm)
    return ok, (f"{'PASS' if ok else 'FAIL'}: test RMSE {test_rmse_mm:.3f} mm {'≤' if ok else '>'} acceptance "
                f"threshold {threshold_mm:.3f} mm")


def graded(r: CalibrationResult, threshold_mm: float) -> tuple[bool | None, str, str]:
    """(accepted, label, sentence): the acceptance test of :func:`acceptance`, except that a run whose outcome is a
    set-up problem is never accepted — its cable lengths may fit, but it is no calibration to rely on. ``label``
    is PASS, FAIL, NOT ACCEPTED or — (no held-out samples)."""
    ok, sentence = acceptance(r.test_rmse_mm, threshold_mm)
    if ok and outcome(r).kind == SETUP:
        return False, "NOT ACCEPTED", (
            f"NOT ACCEPTED: the cable lengths fit (test RMSE {r.test_rmse_mm:.3f} mm ≤ acceptance threshold "
            f"{threshold_mm:.3f} mm), but with the set-up problem above this is no calibration to rely on: fix the "
            "set-up and measure again")
    return ok, NO_VALUE if ok is None else ("PASS" if ok else "FAIL"), sentence


# ------------------------------------------------------------------------------------------- verdict
@dataclass(frozen=True)
class Outcome:
    """The verdict: ``kind`` (corrected | nominal | setup), the one-line ``headline``, the ``reasons`` behind it
    and ``notes`` worth knowing; ``gain_mm``/``band_mm`` (corrected) and ``within_mm`` (nominal) in mm."""

    kind: str
    headline: str
    reasons: tuple[str, ...]
    notes: tuple[str, ...] = ()
    gain_mm: float | None = None
    band_mm: tuple[float, float] | None = None
    within_mm: float | None = None

    @property
    def label(self) -> str:
        return LABELS[self.kind]

    @property
    def tone(self) -> str:
        return TONE[self.kind]


def _anchor_moved(r: CalibrationResult) -> str | None:
    ev = r.model_selection.evidence.anchor
    if ev is None or r.model_selection.anchor != "per-plane" or not ev.cv_rmse_mm:
        return None
    shared, per = ev.cv_mean_mm("shared"), ev.cv_mean_mm("per-plane")
    if shared is None or per is None or not shared > ANCHOR_MOVED * per:
        return None
    return (f"the cable sensor's anchor moved between planes: one anchor for all planes predicts the cable lengths "
            f"to {shared:.3f} mm, one anchor per plane to {per:.3f} mm")


def setup_problems(r: CalibrationResult) -> tuple[tuple[str, str], ...]:
    """The set-up problems found in ``r`` (module docstring, rule 1), each as (short name, sentence)."""
    out: list[tuple[str, str]] = []
    ms = r.model_selection
    if r.exclusion is not None and r.exclusion.cap_reached:
        out.append(("too many gross reading errors",
                    f"more readings look like gross errors than the limit allows ({r.exclusion.excluded} left out, "
                    f"limit {r.exclusion.cap}): so many usually mean a set-up problem, not bad luck"))
    g = r.metrics.glitches_left_out
    n = r.n_train + r.n_test  # every sample (--exclude-outliers leaves only their cable readings out)
    if g is not None and n and (g.train + g.test) > GLITCH_SHARE * n and not out:
        out.append(("too many gross reading errors",
                    f"{g.train + g.test} of {n} samples are gross reading errors (more than {GLITCH_SHARE:.0%}): "
                    "check the cable path, the sensor mounting and that the tool settles on the plane"))
    moved = _anchor_moved(r)
    if moved is not None and not _supported(r)[0]:
        out.append(("anchor moved between planes", moved + ", so the data cannot separate the kinematics from the "
                                                           "set-up: keep the sensor fixed for all planes"))
    nz = r.noise
    # with the nominal kinematics (forced, or kept because no correction was supported) the residuals hold the
    # robot's own kinematic error: scatter above the sensor noise is expected then, not a set-up problem
    if nz is not None and ms.kinematics != "nominal":
        if nz.stated.sigma_D_mm > 0 and nz.sigma_D_mm > NOISE_RATIO * nz.stated.sigma_D_mm:
            out.append(("plane orientation mismatch",
                        f"the dial readings do not lie on flat planes: they scatter {nz.sigma_D_mm:.3f} mm, "
                        f"{nz.sigma_D_mm / nz.stated.sigma_D_mm:.0f} times the dial's stated noise "
                        f"({nz.stated.sigma_D_mm:.3f} mm) — a plane's orientation does not match, samples are under "
                        "the wrong plane label, or the tool does not touch the plane"))
        if nz.stated.sigma_L_mm > 0 and nz.sigma_L_mm > NOISE_RATIO * nz.stated.sigma_L_mm:
            out.append(("readings far above the sensor noise",
                        f"the cable lengths scatter {nz.sigma_L_mm:.3f} mm around the fitted model, "
                        f"{nz.sigma_L_mm / nz.stated.sigma_L_mm:.0f} times the cable sensor's stated noise "
                        f"({nz.stated.sigma_L_mm:.3f} mm): something in the set-up changed during the recording "
                        "(anchor, plane, tool), or the stated noise is wrong"))
    return tuple(out)


def _supported(r: CalibrationResult) -> tuple[bool, float | None, tuple[float, float] | None]:
    """(correction supported, gain mm, 95 % band mm or None) — rule 2 of the module docstring."""
    ms = r.model_selection
    kin_ev = ms.evidence.kinematics
    by_hand = kin_ev is not None and not kin_ev.cv_rmse_mm
    change = ms.evidence.expected_change_mm
    if not r.corrected:
        return False, None, None
    if change is not None and not by_hand:
        return change.mean > 0, change.mean, change.band95
    before, after = r.before_rmse_mm, r.test_rmse_mm
    if before is not None and after is not None and before - after > 0:
        return True, before - after, None
    return False, None, None


def outcome(r: CalibrationResult) -> Outcome:
    """The verdict of ``r`` (the rule is in the module docstring)."""
    ms = r.model_selection
    kin_ev = ms.evidence.kinematics
    by_hand = kin_ev is not None and not kin_ev.cv_rmse_mm  # the kinematic model was set, not chosen by CV
    before, after = r.before_rmse_mm, r.test_rmse_mm
    if after is None and r.metrics.train is not None:
        after = r.metrics.train.rmse
    supported, gain, band = _supported(r)
    problems = setup_problems(r)
    notes: list[str] = []
    moved = _anchor_moved(r)
    if moved is not None and supported:
        notes.append(moved + "; the per-plane anchors absorbed it")
    if r.stopped_by_operator or r.status in (-1, -2, 0):
        notes.append("the solver " + solver_words(r.status, r.stopped_by_operator))
    if problems:
        names = list(dict.fromkeys(name for name, _ in problems))
        return Outcome(SETUP, f"set-up problem ({'; '.join(names)})", tuple(s for _, s in problems), tuple(notes),
                       gain, band, before)
    if supported:
        assert gain is not None
        if band is not None:
            head = f"kinematics corrected (expected gain {gain:.3f} mm, 95 % band {band[0]:.3f} to {band[1]:.3f} mm)"
            why = [f"on held-out data the correction lowers the cable-length error by {gain:.3f} mm on average "
                   f"(95 % band {band[0]:.3f} to {band[1]:.3f} mm)"]
        else:
            head = f"kinematics corrected (measured gain {gain:.3f} mm on the held-out samples)"
            why = [f"the kinematic model was set by hand ({ms.kinematics}); on the held-out samples the error dropped "
                   f"from {fmt(before, 3, unit='mm')} to {fmt(after, 3, unit='mm')}"]
        return Outcome(CORRECTED, head, tuple(why), tuple(notes), gain, band, None)
    within = before if before is not None else after
    head = ("no correction supported — the robot matches its nominal model within "
            f"{fmt(within, 3, unit='mm')} on these data")
    change = ms.evidence.expected_change_mm
    if by_hand and ms.kinematics == "nominal":
        why = ["the nominal kinematics were kept as requested (only the set-up was fitted)"]
    elif r.corrected:
        why = [f"the kinematic correction estimated on request ({ms.kinematics}) does not lower the held-out "
               f"cable-length error ({fmt(before, 3, unit='mm')} before, {fmt(after, 3, unit='mm')} after)"]
    else:
        why = ["on held-out data no kinematic correction predicted the cable lengths better than the nominal model"]
        if change is not None:
            why.append(f"the best correction would change the error by {-change.mean:+.3f} mm "
                       f"(95 % band {-change.band95[1]:+.3f} to {-change.band95[0]:+.3f} mm): not clearly better")
    return Outcome(NOMINAL, head, tuple(why), tuple(notes), None, None, within)


# -------------------------------------------------------------------------------------------- tables
def _count_train(r: CalibrationResult) -> int:
    return r.n_train - sum(1 for i in r.glitches if i.part == "train")  # metrics.train leaves every glitch out


def metrics_table(r: CalibrationResult) -> Table:
    """Cable-length error before (nominal kinematics) and after the calibration (mm), with sample counts."""
    m = r.metrics
    g = m.glitches_left_out
    n_scored = r.n_test - (g.test if g is not None else 0)
    evaluated = f"{n_scored}" if r.residuals.evaluated_on == "test" else f"{_count_train(r)}"
    rows = [("before: nominal kinematics", m.before, evaluated), ("after: training samples", m.train,
                                                                   str(_count_train(r))),
            ("after: held-out samples", m.test, str(n_scored) if m.test is not None else "0")]
    if m.test_all is not None and g is not None and g.test:
        rows.append(("after: held-out, gross errors included", m.test_all, str(r.n_test)))
    refit = r.final_fit is not None and r.final_fit.fitted_on == "train+test"
    cols = (Column("cable-length error", help="before: nominal DH with the set-up (anchor, planes) fitted on the "
                   "training samples; held-out samples were not used in the fit scored here"
                   + ("; the exported model is then refit on every sample (see Run)" if refit else "")
                   + "; gross reading errors are left out unless said"),
            Column("RMS", "mm", numeric=True), Column("mean |error|", "mm", numeric=True),
            Column("max |error|", "mm", numeric=True), Column("samples", numeric=True))
    return Table(cols, tuple((label, fmt(v.rmse_mm if v else None), fmt(v.mean_mm if v else None),
                              fmt(v.max_mm if v else None), n) for label, v, n in rows))


def _sq(values: Sequence[float]) -> str:
    return f"{values[0]:.4f}" if len(set(values)) == 1 else "/".join(f"{v:.4f}" for v in values)


def noise_table(r: CalibrationResult) -> Table | None:
    """The noise estimated on the fit against the stated sensor noise, and how many readings each rests on."""
    nz = r.noise
    if nz is None:
        return None
    red = nz.redundancy

    def rests(k: str) -> str:
        v = red.get(k)
        return NO_VALUE if v is None else f"{v:.0f}"

    cols = (Column("noise"), Column("estimated on the fit", numeric=True), Column("stated", numeric=True,
                                                                                   help="the sensor's or robot's specification, used as the floor"),
            Column("unit"), Column("rests on (readings)", numeric=True,
                                   help="redundancy: the residual degrees of freedom the estimate rests on "
                                        "(variance components, Förstner)"))
    rows = (("cable noise", f"{nz.sigma_L_mm:.3f}", f"{nz.stated.sigma_L_mm:.3f}", "mm", rests("cable")),
            ("dial noise", f"{nz.sigma_D_mm:.4f}", f"{nz.stated.sigma_D_mm:.4f}", "mm", rests("plane")),
            ("joint repeatability", _sq(nz.sigma_q_deg), _sq(nz.stated.sigma_q_deg), "deg", rests("joint")))
    return Table(cols, rows)


def _status_of(r: CalibrationResult) -> dict[str, str]:
    fixed = {p.name for p in r.fixed_parameters}
    weak = {p.name for p in r.weak_parameters}
    return {n: "kept at nominal" if n in fixed else "weakly determined" if n in weak else "estimated"
            for n in KIN_NAMES}


def dh_table(r: CalibrationResult) -> Table:
    """The DH parameters, one row each: nominal, calibrated, change, 1σ and status (deg, mm)."""
    status = _status_of(r)
    rows = []
    for kind in DH_KINDS:
        unit = _UNIT[kind]
        d = _DIGITS[unit]
        for j, row in enumerate(r.dh_table):
            name = f"{kind}{j + 1}"
            value, delta, std = row.value(kind), row.delta(kind), row.std(kind)
            rows.append((_dh_word(name), unit, fmt(value - delta, d), fmt(value, d), fmt(delta, d, signed=True),
                         fmt(std, d) if std is not None else NO_VALUE, status[name]))
    for j, row in enumerate(r.dh_table):  # Hayati's tilts, where the model has them
        if row.beta_deg is None or (row.beta_deg == 0.0 and row.std_beta_deg is None):
            continue
        name, b, db = f"beta{j + 1}", row.beta_deg, row.delta_beta_deg or 0.0
        d = _DIGITS["deg"]
        rows.append((_dh_word(name), "deg", fmt(b - db, d), fmt(b, d), fmt(db, d, signed=True),
                     fmt(row.std_beta_deg, d) if row.std_beta_deg is not None else NO_VALUE, status[name]))
    cols = (Column("parameter", help="DH parameters α, a, d, θ (zero offset) of joints 1–6 (paper eq. (5)), and "
                   "Hayati's tilt β where two joint axes are nominally parallel"),
            Column("unit"), Column("nominal", numeric=True), Column("calibrated", numeric=True),
            Column("change", numeric=True), Column("± 1σ", numeric=True, help="standard deviation from the "
                                                                             "parameter covariance"),
            Column("status"))
    return Table(cols, tuple(rows))


def parameter_table(r: CalibrationResult) -> Table | None:
    """The parameters held at nominal (``fixed_parameters``) or weakly determined (``weak_parameters``) and why;
    parameters with the same reason share a row."""
    groups: dict[tuple[str, str], list[str]] = {}
    fixed = {p.name for p in r.fixed_parameters}
    for p in r.fixed_parameters:
        groups.setdefault(("kept at nominal", param_words(p.reason)), []).append(param_words(p.name))
    for p in r.weak_parameters:
        if p.name not in fixed:
            groups.setdefault(("weakly determined (held near nominal)", param_words(p.reason)), []).append(
                param_words(p.name))
    if not groups:
        return None
    rows = tuple((", ".join(names), status, why) for (status, why), names in groups.items())
    return Table((Column("parameters"), Column("status"), Column("why")), rows)


def anchors_table(r: CalibrationResult) -> Table:
    rows = tuple((", ".join(a.planes), *(f"{v:.3f}" for v in a.position_mm), f"{a.cable_offset_mm:.3f}")
                 for a in r.anchors)
    return Table((Column("anchor for planes"), Column("x", "mm", numeric=True), Column("y", "mm", numeric=True),
                  Column("z", "mm", numeric=True), Column("cable offset", "mm", numeric=True)), rows)


def planes_table(r: CalibrationResult) -> Table:
    drift = r.drift
    spans = drift.span_mm if drift is not None and drift.order and drift.span_mm else None
    cols = [Column("plane"), Column("normal x", numeric=True), Column("normal y", numeric=True),
            Column("normal z", numeric=True), Column("offset", "mm", numeric=True)]
    if spans is not None:
        cols.append(Column("cable drift over the recording", "mm", numeric=True))
    rows = []
    for p in r.planes:
        row = [p.label, *(f"{v:+.5f}" for v in p.normal), f"{p.offset_mm:.3f}"]
        if spans is not None:
            row.append(fmt(spans.get(p.label)))
        rows.append(tuple(row))
    return Table(tuple(cols), tuple(rows))


def issues_table(issues: Iterable[DataIssueRecord]) -> Table:
    """Import and screening issues: where (sheet, line as the file shows it), column, what, kept or left out."""
    rows = tuple((_where(i), i.column or NO_VALUE, _KIND_WORDS.get(i.kind, i.kind), i.message,
                  "left out" if i.excluded else "kept") for i in issues)
    return Table((Column("where"), Column("column"), Column("issue"), Column("what was found"), Column("sample")),
                 rows)


def glitch_table(issues: Iterable[DataIssueRecord]) -> Table:
    """The gross reading errors found after the fit: where, plane, cable error (mm), how far off, the pose."""
    rows = []
    for i in issues:
        q = i.q_deg or ()
        part = {"train": "training", "test": "held-out"}.get(i.part or "", i.part or NO_VALUE)
        use = "left out" if i.excluded else ("down-weighted" if i.part == "train" else "not scored")
        rows.append((_where(i), i.plane or NO_VALUE, part, fmt(i.residual_mm, 3, signed=True),
                     fmt(i.sigma_units, 1), use, *(fmt(q[k] if k < len(q) else None, 3) for k in range(6))))
    cols = (Column("where"), Column("plane"), Column("sample"), Column("cable error", "mm", numeric=True),
            Column("× typical scatter", numeric=True, help="standardised cable residual in robust σ units "
                                                          "(1.4826 · median absolute deviation)"),
            Column("in the fit"), *(Column(f"q{k + 1}", "deg", numeric=True) for k in range(6)))
    return Table(cols, tuple(rows))


def facts_table(r: CalibrationResult, run: str | None = None,
                extra: Sequence[tuple[str, str]] = ()) -> Table:
    """The run in facts: robot, method, samples, solver outcome, time, data source, versions (+ ``extra`` rows)."""
    rows: list[tuple[str, str]] = list(extra)
    rows.append(("robot", r.robot))
    if run is not None:
        rows.append(("run", run))
    rows.append(("method", method_label(r.method)))
    rows.append(("samples", f"{r.n_train} training, {r.n_test} held-out"))
    ff = r.final_fit
    if ff is not None:
        rows.append(("exported model", {
            "train+test": f"refit on all {ff.n_samples} samples after the held-out check (the error figures are "
                          "those of the fit on the training samples)",
            "train": f"the fit on the {ff.n_samples} training samples",
            "selected": f"the fit on the {ff.n_samples} selected samples"}.get(ff.fitted_on, ff.fitted_on)))
    rows.append(("solver", f"{solver_words(r.status, r.stopped_by_operator)} after {r.iterations} iterations"))
    rows.append(("time", f"{r.time_s:.2f} s (model choice {r.model_selection_time_s:.2f} s, final fit "
                         f"{r.solve_time_s:.2f} s)"))
    rows.append(("data source", r.source or NO_VALUE))
    rows.append(("robocal", f"{r.robocal_version} (result schema {r.schema_version})"))
    return Table((Column("item"), Column("value")), tuple((k, v or NO_VALUE) for k, v in rows))


def runs_table(runs: Sequence[tuple[str, CalibrationResult]], threshold_mm: float) -> Table:
    """One row per run: method, outcome, before and held-out RMSE (mm), acceptance, kinematics, solver, time."""
    rows = []
    for name, r in runs:
        _, label, _ = graded(r, threshold_mm)
        rows.append((name, method_label(r.method), outcome(r).label, fmt(r.before_rmse_mm), fmt(r.test_rmse_mm),
                     label, r.model_selection.kinematics,
                     str(r.iterations), solver_words(r.status, r.stopped_by_operator).split(" (")[0],
                     f"{r.time_s:.2f}"))
    cols = (Column("run"), Column("method"), Column("outcome"), Column("before", "mm", numeric=True),
            Column("held-out RMS", "mm", numeric=True), Column("acceptance", help=f"held-out RMS ≤ {threshold_mm:.3f} mm"),
            Column("kinematics"), Column("iterations", numeric=True), Column("solver"),
            Column("time", "s", numeric=True))
    return Table(cols, tuple(rows))


# --------------------------------------------------------------------------------------------- texts
def accuracy_text(r: CalibrationResult) -> str:
    """The predicted tool-point accuracy in one or two sentences."""
    acc = r.accuracy
    if acc is None:
        return "Predicted tool-point accuracy: not in this result (written by an older robocal)."
    if acc.tcp_rms_mm is None:
        return "Predicted tool-point accuracy: not determined — " + param_words(acc.reason or "no reason given") + "."
    out = (f"Predicted tool-point (TCP) accuracy over the measured poses: {acc.tcp_rms_mm:.3f} mm RMS, 95 % of the "
           f"poses within {fmt(acc.tcp_p95_mm)} mm (1σ; the base-frame offset a cable rig cannot see is removed).")
    if acc.widened is not None and acc.covariance_only:
        base = acc.covariance_only.get("tcp_rms_mm")
        out += (f" Widened from {fmt(base)} mm (the parameter covariance alone): the {acc.widened.by_block} readings "
                "are not explained by their noise model, so the prediction includes the model error their residuals "
                f"show ({acc.widened.model_error_mm:.3f} mm per reading).")
    if acc.set_by_prior:
        out += (" For " + ", ".join(_dh_word(n) for n in acc.set_by_prior) + " it rests mainly on the assumed spread "
                "of the nominal values: measuring with more varied tool orientations would tighten it.")
    return out


_BLOCK_WORDS = {"cable": "cable-length", "dial": "dial", "tracker": "tracker-point"}


def adequacy_text(r: CalibrationResult) -> tuple[str, str] | None:
    """Whether the model explains every residual block within its noise, in one or two sentences, and a tone
    (``plain`` / ``warn``); None for results written before the check existed."""
    ad = r.adequacy
    if ad is None or not ad.blocks:
        return None
    bad = [b for b in ad.blocks.values() if not b.explained]
    if not bad:
        words = [_BLOCK_WORDS.get(b.label, b.label) for b in ad.blocks.values()]
        names = words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]
        return (f"Model check: the {names} residuals are explained by their noise model (no structure over the poses "
                f"and held-out readings as scattered as expected; level {ad.level:g}).", "plain")
    parts = []
    for b in bad:
        t = b.test or b.train
        parts.append(f"the {_BLOCK_WORDS.get(b.label, b.label)} residuals are not explained by their noise model "
                     f"(held-out RMS {t.rms_mm:.4f} mm vs {t.expected_rms_mm:.4f} mm expected; residuals at nearby "
                     f"poses agree, correlation {fmt(t.nearest_pose_correlation, 2)}: a model error of about "
                     f"{b.model_error_mm:.3f} mm per reading, {_p_words(b.p_value)})")
    widened = r.accuracy is not None and r.accuracy.widened is not None
    why = (" The kinematic model does not describe this robot completely (e.g. a tilted axis or a gear error the DH "
           "parameters cannot hold)" if r.corrected else
           " With the nominal kinematics kept, this is the robot's own kinematic error left in the readings (or a "
           "set-up effect that changes with the pose)")
    blind = ("" if "point" in ad.blocks or not widened else
             " Cable and dial readings see the tool-point error only along the cable and the plane normals: a model "
             "error can hide in the other directions, so the true error may still be several times the widened "
             "figure; laser-tracker points (x, y, z columns) measure it.")
    return ("Model check: " + "; ".join(parts) + "." + why
            + (", so the predicted accuracy was widened to include it." if widened else ".") + blind, "warn")


def _p_words(p: float | None) -> str:
    if p is None:
        return "p " + NO_VALUE
    return "p < 0.0001" if p < 1e-4 else f"p = {sig(p, 2)}"


def adequacy_table(r: CalibrationResult) -> Table | None:
    """Each residual block against its noise model on the training fit and the held-out rows."""
    ad = r.adequacy
    if ad is None or not ad.blocks:
        return None
    rows = []
    for b in ad.blocks.values():
        for part, c in (("training fit", b.train), ("held-out", b.test)):
            if c is None:
                continue
            rows.append((_BLOCK_WORDS.get(b.label, b.label), part, fmt(c.rms_mm, 4), fmt(c.expected_rms_mm, 4),
                         f"{c.redundancy:.0f}", f"{c.chi2:.1f}", sig(c.chi2_p) if c.chi2_p is not None else NO_VALUE, fmt(c.nearest_pose_correlation, 3),
                         sig(c.nearest_pose_p) if c.nearest_pose_p is not None else NO_VALUE, b.verdict))
    cols = (Column("residuals"), Column("rows from"), Column("RMS", "mm", numeric=True),
            Column("expected", "mm", numeric=True, help="what the noise model (estimated noise levels) expects"),
            Column("redundancy", numeric=True, help="the degrees of freedom the χ² rests on"),
            Column("χ²", numeric=True), Column("χ² p", numeric=True),
            Column("nearby-pose correlation", numeric=True, help="a residual against those at its 10 nearest poses: "
                   "≈ 0 for noise, positive for a model error"),
            Column("correlation p", numeric=True), Column("verdict"))
    return Table(cols, tuple(rows))


def _selection_text(r: CalibrationResult) -> str | None:
    if r.selected_rows is None:
        return None
    obs = r.observability
    how = f" (observability index {obs.index}, {obs.method} search)" if obs is not None else ""
    return (f"{len(r.selected_rows)} of the training samples were selected to make the parameters best observable"
            f"{how}; the final fit used only those.")


def _issue_counts(r: CalibrationResult) -> str | None:
    imp, gl = r.import_issues, r.glitches
    if not imp and not gl:
        return None
    parts = []
    if imp:
        parts.append(f"{len(imp)} found on import ({sum(i.excluded for i in imp)} samples left out)")
    if gl:
        parts.append(f"{len(gl)} gross reading error{'s' if len(gl) != 1 else ''} after the fit "
                     f"({sum(i.excluded for i in gl)} left out)")
    return "Data issues: " + "; ".join(parts) + "."


# ------------------------------------------------------------------------------------------ document
def document(r: CalibrationResult, *, run: str | None = None, threshold_mm: float | None = None,
             facts: Sequence[tuple[str, str]] = (), detail: str = "full") -> Document:
    """The result as a document. ``detail``: ``full`` (every table) or ``summary`` (the terminal report: verdict,
    errors, noise, what the data determine, counts). ``threshold_mm`` adds the acceptance test to the verdict;
    ``facts`` rows go first in the run table (session, operator …)."""
    if detail not in ("full", "summary"):
        raise ValueError(f"detail must be 'full' or 'summary', got {detail!r}")
    full = detail == "full"
    o = outcome(r)
    verdict: list[Block] = [Paragraph(o.headline, o.tone), Bullets(o.reasons)]
    if o.notes:
        verdict.append(Bullets(tuple("note: " + n for n in o.notes)))
    if threshold_mm is not None:
        ok, label, sentence = graded(r, threshold_mm)
        verdict.append(Paragraph(sentence, "warn" if ok is None or label == "NOT ACCEPTED" else "good" if ok else "bad"))
    sections = [Section("verdict", "Verdict", tuple(verdict))]
    errors: list[Block] = [metrics_table(r), Paragraph(accuracy_text(r))]
    adq = adequacy_text(r)
    if adq is not None:
        errors.append(Paragraph(adq[0], adq[1]))
        at = adequacy_table(r)
        if at is not None and full:
            errors.append(at)
    sections.append(Section("accuracy", "Cable-length error and predicted accuracy", tuple(errors),
                            notes=("Acceptance and the error figures use the held-out samples: drawn at random per "
                                   "plane before the fit and not used by it.",)))
    nt = noise_table(r)
    if nt is not None:
        sections.append(Section("noise", "Measurement noise", (nt,),
                                notes=("Estimated on the final fit by variance components (Förstner); the stated "
                                       "values are the floors given to the calibration.",)))
    model: list[Block] = [Paragraph(r.summary)]
    sel = _selection_text(r)
    if sel is not None:
        model.append(Paragraph(sel))
    pt = parameter_table(r)
    if pt is not None and full:
        model.append(pt)
    elif pt is not None:
        model.append(Paragraph("Not determined by these data (kept at or near nominal): "
                               + ", ".join(row[0] for row in pt.rows) + "."))
    notes = [f"How well these poses separate the parameters (condition number; smaller is better, above 1e6 some "
             f"combinations are not determined): {fmt(r.identifiability.condition, 0)}."]
    if r.observability is not None:
        notes.append(f"Poses chosen by observability index {r.observability.index} = {sig(r.observability.value)} "
                     "(how well the chosen poses determine the parameters; larger is better — O6 is eq. (8) of Wang "
                     "et al.).")
    sections.append(Section("model", "What the data determine", tuple(model), notes=tuple(notes)))
    if full:
        dh: tuple[Block, ...] = ((dh_table(r),) if r.corrected else
                                 (Paragraph("No DH parameter was changed: the nominal kinematics were kept, so the "
                                            "calibrated robot equals the nominal one."),))
        sections.append(Section("dh", "Calibrated DH parameters", dh,
                                notes=("Angles in degrees, lengths in mm; change = calibrated − nominal.",)))
        setup: list[Block] = [anchors_table(r), planes_table(r)]
        if r.base_transform is not None:
            t = r.base_transform.translation_mm
            setup.append(Paragraph(f"Tracker frame found: origin of the robot base at ({t[0]:.3f}, {t[1]:.3f}, "
                                   f"{t[2]:.3f}) mm in tracker coordinates."))
        sections.append(Section("setup", "Fitted set-up", tuple(setup)))
    counts = _issue_counts(r)
    if counts is not None:
        issues: list[Block] = [Paragraph(counts)]
        if r.exclusion is not None:
            issues.append(Paragraph(f"Left out as gross errors: the cable readings of {r.exclusion.excluded} training "
                                    f"samples, their dial readings kept (limit "
                                    f"{r.exclusion.cap}, {r.exclusion.cap_fraction:.0%})."
                                    + (" " + r.exclusion.message if r.exclusion.message else ""),
                                    "warn" if r.exclusion.cap_reached else "plain"))
        if full and r.glitches:
            issues.append(glitch_table(r.glitches))
        if full and r.import_issues:
            issues.append(issues_table(r.import_issues))
        sections.append(Section("issues", "Data issues", tuple(issues)))
    sections.append(Section("run", "Run", (facts_table(r, run, facts),)))
    title = f"Calibration of {r.robot}" + (f" — run {run}" if run else "")
    return Document(title, tuple(sections))


def render_text(r: CalibrationResult, *, run: str | None = None, threshold_mm: float | None = None) -> str:
    """The terminal report (``robocal calibrate``): :func:`document` with ``detail='summary'``, as text."""
    return to_text(document(r, run=run, threshold_mm=threshold_mm, detail="summary"))


def render_markdown(r: CalibrationResult, *, run: str | None = None, threshold_mm: float | None = None,
                    level: int = 1) -> str:
    """The full document as markdown (the recorder's run report)."""
    return to_markdown(document(r, run=run, threshold_mm=threshold_mm), level)


def render_html(r: CalibrationResult, *, run: str | None = None, threshold_mm: float | None = None,
                facts: Sequence[tuple[str, str]] = (), figures: Mapping[str, Iterable[str]] | None = None) -> str:
    """The full document as an HTML fragment (``figures``: raw HTML placed at the end of the named sections)."""
    return to_html(document(r, run=run, threshold_mm=threshold_mm, facts=facts), figures)
