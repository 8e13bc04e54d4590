"""The typed calibration result: :class:`CalibrationResult`, the RESULT.json that :func:`robocal.calibrate.calibrate`
writes, as frozen nested records (:mod:`robocal.jsonrecord`).

``CalibrationResult.from_json(obj, where)`` validates a parsed RESULT.json (one :class:`RecordError` line naming the
file and the key path: missing keys, wrong types, inconsistent tables) and ``to_json()`` gives back exactly the
dictionary it was read from (``to_json(from_json(d)) == d`` for every result ``calibrate()`` writes; keys this
version does not declare are kept and written back).

Versions (``schema_version``): 1 is the first versioned schema — the dictionary ``calibrate()`` wrote before the key
existed, plus the key. Files without it (version 0) load the same way: the keys added on the way there (``noise``,
``accuracy``, ``covariance``, ``base_transform``, ``metrics.test_all``/``glitches_left_out``,
``model_selection.prior``, ``drift.order_span``) may be absent and read as None. Version 2 adds ``final_fit``: the
exported model (``dh``, set-up, ``noise``, ``covariance``, ``accuracy``) is by default the chosen model refit on the
training and held-out samples together after the held-out check, while ``metrics``, ``residuals``, ``iterations``
and ``history`` stay those of the training-only fit (``final_fit.validation_dh``); in versions 0 and 1 ``dh`` was
the training-only fit (``final_fit`` absent, read as None). A file of a newer schema than
:data:`SCHEMA_VERSION` is refused. ``to_json()`` writes the current version.

:class:`FittedSetup` is the part prediction needs (``dh``, ``anchors``, ``planes``, ``drift``), read with the same
records and messages from any object that has those keys (:func:`robocal.predict.check_result`).

Units: mm and deg as the key names say (``_mm``, ``_deg``); residuals are cable-length residuals in mm.

Longer than ~500 lines on purpose: it is the whole RESULT.json schema, one record per object, in one place.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from .jsonrecord import FrozenDict, KeyPath, Record, RecordError, key, shown
from .kinematics import DH_KINDS, KIN_NAMES, N_JOINTS, RobotModel

FloatArray = NDArray[np.float64]

SCHEMA_VERSION = 2
MAX_DRIFT_ORDER = 8
# dh_table column stem per DH kind (alpha → alpha_deg, ...)
TABLE_KEYS: dict[str, str] = {"alpha": "alpha_deg", "a": "a_mm", "d": "d_mm", "theta": "theta_offset_deg"}

__all__ = [
    "SCHEMA_VERSION", "TABLE_KEYS", "Acceptance", "AccuracyRegion", "Adequacy", "AdequacyBlock", "AdequacyPart", "Anchor", "AnchorEvidence", "BaseTransform", "CableMetrics",
    "CalibrationResult", "Covariance", "DHJoint", "DHTableRow", "DataIssueRecord", "Drift", "DriftEvidence",
    "Evidence", "EvidenceNoise", "Exclusion", "ExpectedChange", "FinalFit", "FittedSetup", "FrozenDict", "Gauge",
    "GlitchCounts", "Identifiability", "Iteration", "KinematicsEvidence", "Metrics", "ModelSelection", "Noise",
    "NoiseLevels", "Observability", "ParameterNote", "ParameterVerdict", "Plane", "PredictedAccuracy", "PriorChoice",
    "Record", "RecordError", "Residuals", "RowRef", "SelectionCheck", "Widening", "check_shape", "shown", "ChainJoint",
    "KinematicModel", "ModelParameter", "RobotFrame", "StandardDH",
]  # fmt: skip


# ------------------------------------------------------------------------------------------ kinematics
@dataclass(frozen=True, kw_only=True)
class DHJoint(Record):
    """One joint of the calibrated model (robot JSON ``dh`` entry); ``beta_deg``: Hayati's tilt, where the model
    has one (absent: 0, a standard DH joint)."""

    alpha_deg: float
    a_mm: float
    d_mm: float
    theta_offset_deg: float
    beta_deg: float | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class DHTableRow(Record):
    """One joint of ``dh_table``: calibrated value, change from nominal and 1σ (None where not estimated)."""

    joint: int
    alpha_deg: float
    delta_alpha_deg: float
    std_alpha_deg: float | None = key(absent="default")
    a_mm: float
    delta_a_mm: float
    std_a_mm: float | None = key(absent="default")
    d_mm: float
    delta_d_mm: float
    std_d_mm: float | None = key(absent="default")
    theta_offset_deg: float
    delta_theta_offset_deg: float
    std_theta_offset_deg: float | None = key(absent="default")
    beta_deg: float | None = key(absent="omit")  # Hayati's tilt, where the model has one
    delta_beta_deg: float | None = key(absent="omit")
    std_beta_deg: float | None = key(absent="omit")

    def value(self, kind: str) -> float:
        """Calibrated value of DH kind ``alpha`` / ``a`` / ``d`` / ``theta`` (deg or mm)."""
        return float(getattr(self, TABLE_KEYS[kind]))

    def delta(self, kind: str) -> float:
        return float(getattr(self, "delta_" + TABLE_KEYS[kind]))

    def std(self, kind: str) -> float | None:
        v = getattr(self, "std_" + TABLE_KEYS[kind])
        return None if v is None else float(v)

    def check(self, at: KeyPath) -> None:
        for kind in DH_KINDS:
            s = self.std(kind)
            if s is not None and s < 0:
                raise (at / f"std_{TABLE_KEYS[kind]}").error(f"must not be negative, got {s}")


@dataclass(frozen=True, kw_only=True)
class ParameterNote(Record):
    """A parameter held at nominal or weakly determined, and why."""

    name: str
    reason: str = key(absent="default", default="")


@dataclass(frozen=True, kw_only=True)
class ParameterVerdict(Record):
    name: str
    status: str  # identifiable | weak | fixed
    reason: str
    independence: float | None = key(absent="default", finite=False)


@dataclass(frozen=True, kw_only=True)
class Identifiability(Record):
    condition: float | None = key(finite=False)  # of the scaled Jacobian
    report_markdown: str
    verdicts: tuple[ParameterVerdict, ...]


# ------------------------------------------------------------------------------------------- set-up
@dataclass(frozen=True, kw_only=True)
class Anchor(Record):
    """The cable sensor's anchor for a group of planes: position (mm) and cable offset (mm)."""

    planes: tuple[str, ...] = key(what="a list of plane labels", label=True)
    position_mm: tuple[float, float, float] = key(what="3 finite numbers")
    cable_offset_mm: float


@dataclass(frozen=True, kw_only=True)
class Plane(Record):
    """A fitted plane: n·p = offset_mm (n need not be unit length in files; the fit writes it normalised)."""

    label: str = key(label=True)
    normal: tuple[float, float, float] = key(what="3 finite numbers")
    offset_mm: float

    def check(self, at: KeyPath) -> None:
        if not float(np.linalg.norm(self.normal)) > 1e-9:
            raise (at / "normal").error("must not be zero")


@dataclass(frozen=True, kw_only=True)
class Drift(Record):
    """Cable drift per plane: Legendre P1..PK of the sample order scaled to [-1, 1] over ``order_span``."""

    order: int = key(absent="default", default=0, between=(0, MAX_DRIFT_ORDER))
    coefficients_mm: Mapping[str, tuple[float, ...]] | None = key(absent="omit", what="an object (plane → list)")
    span_mm: Mapping[str, float] | None = key(absent="omit")
    order_span: Mapping[str, tuple[float, ...]] | None = key(absent="omit", what="an object (plane → [lo, hi])")
    basis: str | None = key(absent="omit")

    def check(self, at: KeyPath) -> None:
        if not self.order:
            return
        if self.coefficients_mm is None:
            raise at.missing("coefficients_mm")
        if self.order_span is None:
            raise at.missing("order_span")
        for pl, c in self.coefficients_mm.items():
            if len(c) != self.order:
                raise (at / "coefficients_mm" / pl).must(f"{self.order} finite numbers", c)
            s = self.order_span.get(pl)
            if s is None or len(s) != 2 or s[1] < s[0]:
                raise (at / "order_span" / pl).must("[lo, hi] with lo <= hi", s)


@dataclass(frozen=True, kw_only=True)
class BaseTransform(Record):
    """Tracker frame: tracker point = rotation · robot-base point + translation (mm)."""

    rotation: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    translation_mm: tuple[float, float, float]
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class RobotFrame(Record):
    """A fixed frame of the robot (``robot_base``: DH frame 0 in the robot's base frame; ``robot_tool``: the TCP in
    the flange frame), translation mm and fixed-axis roll-pitch-yaw deg, as in the robot JSON."""

    xyz_mm: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class ModelParameter(Record):
    """One kinematic parameter of RESULT.json ``model`` (deg or mm; ``std`` None where not estimated)."""

    name: str
    joint: int
    value: float
    std: float | None = key(absent="default")
    unit: str
    estimated: bool | None = key(absent="default")


@dataclass(frozen=True, kw_only=True)
class ChainJoint(Record):
    """A joint's frame at q = 0 in the robot's base frame (mm, fixed-axis rpy deg) and its axis (unit vector)."""

    joint: int
    xyz_mm: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]
    axis: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class KinematicModel(Record):
    """RESULT.json ``model``: the calibrated model itself (robocal.modelform.model_section)."""

    kind: str
    meaning: str | None = key(absent="omit")
    parameters: tuple[ModelParameter, ...]
    chain: tuple[ChainJoint, ...] = key(length=N_JOINTS, what=f"a list of {N_JOINTS} joints")
    flange: RobotFrame
    tool: RobotFrame
    base: RobotFrame


@dataclass(frozen=True, kw_only=True)
class StandardDH(Record):
    """RESULT.json ``standard_dh``: the nearest standard DH of a tilted model and the TCP miss it leaves (mm)."""

    dh: tuple[DHJoint, ...] = key(length=N_JOINTS, what=f"a list of {N_JOINTS} joints")
    tcp_rms_mm: float
    tcp_max_mm: float
    poses: int
    meaning: str | None = key(absent="omit")


def _check_setup(at: KeyPath, anchors: tuple[Anchor, ...], planes: tuple[Plane, ...]) -> None:
    """Plane labels unique; every anchor names planes that are listed."""
    seen: set[str] = set()
    for i, pl in enumerate(planes):
        if pl.label in seen:
            raise RecordError(f"{at.where}: {(at / 'planes' / i).text()}: plane {pl.label!r} is listed twice")
        seen.add(pl.label)
    for i, a in enumerate(anchors):
        for lab in a.planes:
            if lab not in seen:
                raise RecordError(f"{at.where}: {(at / 'anchors' / i).text()} names plane {lab!r}, which is not in "
                                  "'planes'")


# -------------------------------------------------------------------------------------- model choice
@dataclass(frozen=True, kw_only=True)
class PriorChoice(Record):
    """The DH prior spread (1σ of the deviations from nominal): chosen how, lengths mm, angles deg."""

    choice: str
    prior_len_mm: float
    prior_ang_deg: float
    reason: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class EvidenceNoise(Record):
    sigma_L_mm: float
    sigma_D_mm: float
    sigma_q_deg: tuple[float, ...]
    estimated_on: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class AnchorEvidence(Record):
    choice: str  # shared | per-plane
    reason: str | None = key(absent="omit")
    judged_with_kinematics: str | None = key(absent="omit")
    cv_rmse_mm: Mapping[str, tuple[float | None, ...]] | None = key(absent="omit", finite=False)
    drift_order_each: Mapping[str, int] | None = key(absent="omit")

    def cv_mean_mm(self, choice: str) -> float | None:
        """Mean held-out cable RMSE (mm) of the folds for one grouping (None when not cross-validated)."""
        return _mean((self.cv_rmse_mm or {}).get(choice))


@dataclass(frozen=True, kw_only=True)
class DriftEvidence(Record):
    choice: int
    reason: str | None = key(absent="omit")
    cv_rmse_mm: Mapping[str, tuple[float | None, ...]] | None = key(absent="omit", finite=False)


@dataclass(frozen=True, kw_only=True)
class KinematicsEvidence(Record):
    choice: str  # nominal | strong | identifiable
    reason: str | None = key(absent="omit")
    cv_rmse_mm: Mapping[str, tuple[float | None, ...]] | None = key(absent="omit", finite=False)

    def cv_mean_mm(self, choice: str) -> float | None:
        return _mean((self.cv_rmse_mm or {}).get(choice))


@dataclass(frozen=True, kw_only=True)
class ExpectedChange(Record):
    """CV estimate of how much the held-out cable RMSE drops against nominal kinematics (mm), with its 95 % band."""

    mean: float
    band95: tuple[float, float]
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Evidence(Record):
    folds: int | None = key(absent="omit")
    criterion: str | None = key(absent="omit")
    noise: EvidenceNoise | None = key(absent="omit")
    prior: PriorChoice | None = key(absent="omit")
    anchor: AnchorEvidence | None = key(absent="omit")
    drift: DriftEvidence | None = key(absent="omit")
    kinematics: KinematicsEvidence | None = key(absent="omit")
    expected_change_mm: ExpectedChange | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class ModelSelection(Record):
    anchor: str  # shared | per-plane
    drift_order: int
    kinematics: str  # nominal | strong | identifiable
    prior: PriorChoice | None = key(absent="default")
    evidence: Evidence


# --------------------------------------------------------------------------- noise, accuracy, covariance
@dataclass(frozen=True, kw_only=True)
class NoiseLevels(Record):
    """Cable noise σ_L (mm), dial noise σ_D (mm), robot repeatability σ_q per joint (deg)."""

    sigma_L_mm: float
    sigma_D_mm: float
    sigma_q_deg: tuple[float, ...]


@dataclass(frozen=True, kw_only=True)
class Noise(Record):
    """The noise levels estimated on the final fit (variance components) with the stated floors and redundancy."""

    sigma_L_mm: float
    sigma_D_mm: float
    sigma_q_deg: tuple[float, ...]
    stated: NoiseLevels
    method: str
    redundancy: Mapping[str, float | None] = key(finite=False)
    rows: Mapping[str, int]
    iterations: int
    converged: bool
    at_floor: tuple[str, ...]
    masked_rows: int
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class AccuracyRegion(Record):
    poses: int
    joint_range_deg: tuple[tuple[float, float], ...]
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Gauge(Record):
    dh_names: tuple[str, ...]
    rigid_from_params: tuple[tuple[float, ...], ...]
    centre_mm: tuple[float, float, float]
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class PredictedAccuracy(Record):
    """Predicted 1σ TCP position error over the measured poses (mm), base-frame offset removed; None (with a
    ``reason``) when no kinematic parameter was estimated."""

    tcp_rms_mm: float | None
    tcp_p95_mm: float | None
    tcp_max_mm: float | None = key(absent="omit")
    over: AccuracyRegion | None = key(absent="omit")
    set_by_prior: tuple[str, ...] | None = key(absent="omit")
    gauge: Gauge | None = key(absent="omit")
    reason: str | None = key(absent="omit")
    note: str | None = key(absent="omit")
    covariance_only: Mapping[str, float] | None = key(absent="omit")  # before widening (robocal.adequacy)
    widened: Widening | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class AdequacyPart(Record):
    """One residual block on the training fit or the held-out rows (:mod:`robocal.adequacy`)."""

    rows: int
    rms_mm: float
    expected_rms_mm: float
    redundancy: float
    chi2: float
    chi2_p: float | None
    nearest_pose_correlation: float | None = key(finite=False)
    nearest_pose_p: float | None = key(finite=False)


@dataclass(frozen=True, kw_only=True)
class AdequacyBlock(Record):
    """A residual block (cable, dial, tracker) against its noise model: the checks, p-value and verdict."""

    label: str
    train: AdequacyPart
    test: AdequacyPart | None
    p_value: float | None
    verdict: str  # explained | not explained
    model_error_mm: float
    design_effect: float = key(absent="default", default=1.0)

    @property
    def explained(self) -> bool:
        return self.verdict == "explained"


@dataclass(frozen=True, kw_only=True)
class Adequacy(Record):
    """RESULT.json ``adequacy`` (absent in files written before it: read as None)."""

    blocks: Mapping[str, AdequacyBlock]
    level: float
    explained: bool
    not_explained: tuple[str, ...]
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Widening(Record):
    """How ``accuracy`` was widened where a block is not explained (the rule in :mod:`robocal.adequacy`)."""

    by_block: str
    model_error_mm: float
    covariance_scale: float
    rule: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Covariance(Record):
    """Covariance of the free parameters (deg for angles, mm for lengths), symmetric, one row per name."""

    names: tuple[str, ...]
    matrix: tuple[tuple[float, ...], ...]
    variance_factor: float | None = key(absent="default", finite=False)
    units: str | None = key(absent="omit")

    def check(self, at: KeyPath) -> None:
        n = len(self.names)
        if len(set(self.names)) != n:
            raise (at / "names").error("has duplicates")
        if len(self.matrix) != n or any(len(r) != n for r in self.matrix):
            raise (at / "matrix").error(f"must be a {n}×{n} list of lists (one row per name)")
        M = self.array()
        scale = max(float(np.max(np.abs(M))) if n else 0.0, 1e-300)
        if not np.allclose(M, M.T, rtol=1e-6, atol=1e-9 * scale):
            raise (at / "matrix").error("is not symmetric")
        if n and np.any(np.diag(M) < 0):
            raise (at / "matrix").error("has a negative variance on the diagonal")

    def array(self) -> FloatArray:
        """The matrix (k, k)."""
        return np.asarray(self.matrix, dtype=float).reshape(len(self.names), len(self.names))

    def dh_block(self) -> tuple[tuple[str, ...], FloatArray]:
        """The kinematic parameters (DH and tilts) among ``names`` and their block of the matrix."""
        idx = [i for i, nm in enumerate(self.names) if nm in KIN_NAMES]
        return tuple(self.names[i] for i in idx), np.asarray(self.array()[np.ix_(idx, idx)], dtype=float)


# ------------------------------------------------------------------------------------------- metrics
@dataclass(frozen=True, kw_only=True)
class CableMetrics(Record):
    """Cable-length residual statistics (mm); None (NaN) for an empty set."""

    rmse_mm: float | None = key(finite=False)
    mean_mm: float | None = key(finite=False)
    max_mm: float | None = key(finite=False)

    @property
    def rmse(self) -> float | None:
        """``rmse_mm`` when it is a finite number."""
        return _finite(self.rmse_mm)


@dataclass(frozen=True, kw_only=True)
class GlitchCounts(Record):
    train: int
    test: int


@dataclass(frozen=True, kw_only=True)
class Metrics(Record):
    before: CableMetrics | None  # nominal kinematics, set-up fitted on the training samples
    train: CableMetrics | None
    test: CableMetrics | None  # held-out samples; None without a test set
    test_all: CableMetrics | None = key(absent="default")  # every held-out sample, glitches included
    train_plane_rms_mm: float | None = key(absent="default", finite=False)
    glitches_left_out: GlitchCounts | None = key(absent="default")
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Iteration(Record):
    """One solver iteration (``history``): cost, per-block RMS (mm), step, time (s), solver extras."""

    phase: str = key(absent="default", default="")
    nit: int
    cost: float | None = key(finite=False)
    block_rms: Mapping[str, float | None] = key(absent="default", default={}, finite=False)
    step: float | None = key(absent="default", finite=False)
    time_s: float | None = key(absent="default", finite=False)
    extra: Mapping[str, Any] = key(absent="default", default={})


@dataclass(frozen=True, kw_only=True)
class RowRef(Record):
    """A sample by its 1-based data row (and sheet) in the source file."""

    row: int
    sheet: str | None = key(absent="omit")
    line: int | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Residuals(Record):
    evaluated_on: str  # test | train
    before_mm: tuple[float | None, ...] = key(finite=False)
    after_mm: tuple[float | None, ...] = key(finite=False)


@dataclass(frozen=True, kw_only=True)
class DataIssueRecord(Record):
    """One ``data_issues`` entry: an import issue (kind invalid, duplicate, outlier, …), a plane left out
    (``plane_left_out``, row 0) or a fit-time glitch (``glitch`` with ``part``, residual, σ units, plane, pose; the
    importer's data-entry glitches are ``glitch`` without ``part``)."""

    row: int
    line: int | None = key(absent="omit")  # the row as the user's editor or spreadsheet shows it
    column: str
    message: str
    excluded: bool
    sheet: str | None = key(absent="omit")
    kind: str = key(absent="default", default="invalid")
    residual_mm: float | None = key(absent="omit")
    sigma_units: float | None = key(absent="omit", finite=False)
    part: str | None = key(absent="omit")  # train | test (glitches)
    plane: str | None = key(absent="omit", label=True)
    q_deg: tuple[float, ...] | None = key(absent="omit")

    @property
    def is_fit_glitch(self) -> bool:
        """A gross reading error found after the fit (kind ``glitch`` with a ``part``); the importer's data-entry
        glitches have no part."""
        return self.kind == "glitch" and self.part is not None


@dataclass(frozen=True, kw_only=True)
class Exclusion(Record):
    """``--exclude-outliers``: rounds, samples excluded, the cap (count and share) and whether it was reached."""

    rounds: int
    excluded: int
    cap: int
    cap_fraction: float
    cap_reached: bool
    rule: str | None = key(absent="omit")
    message: str | None = key(absent="omit")
    test_rows_excluded: int | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class FinalFit(Record):
    """Which samples the exported model was fitted on (schema 2). ``fitted_on``: ``train+test`` (the chosen model
    refit on every sample after the held-out check; ``validation_dh`` is the training-only fit the metrics score),
    ``train`` or ``selected`` (the MCS selection)."""

    fitted_on: str
    n_samples: int
    meaning: str
    iterations: int | None = key(absent="omit")
    status: int | None = key(absent="omit")
    message: str | None = key(absent="omit")
    time_s: float | None = key(absent="omit")
    validation_dh: tuple[DHJoint, ...] | None = key(absent="omit", length=N_JOINTS,
                                                    what=f"a list of {N_JOINTS} joints")
    why: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class Observability(Record):
    """The measurement configuration selection (MCS): index, its value, method, and the indices compared."""

    index: str
    value: float | None = key(finite=False)
    method: str
    time_s: float | None = key(absent="omit", finite=False)
    history: tuple[float | None, ...] | None = key(absent="omit", finite=False)
    parameters: tuple[str, ...] | None = key(absent="omit")
    all_candidates: Mapping[str, float | None] | None = key(absent="omit", finite=False)
    selected: Mapping[str, float | None] | None = key(absent="omit", finite=False)


@dataclass(frozen=True, kw_only=True)
class Acceptance(Record):
    """``acceptance`` (written by the wizard when a run finishes): the verdict with the threshold it was graded
    against, so that a later change of the threshold does not re-grade the run."""

    threshold_mm: float
    test_rmse_mm: float | None = key(finite=False)
    passed: bool | None
    sentence: str
    meaning: str | None = key(absent="omit")


@dataclass(frozen=True, kw_only=True)
class SelectionCheck(Record):
    """``selection_check`` (the wizard): whether the run was fitted on exactly the poses its preview selected."""

    same: bool
    preview: int
    run: int


# ---------------------------------------------------------------------------------------------- roots
@dataclass(frozen=True, kw_only=True)
class FittedSetup(Record):
    """What prediction needs from a RESULT.json: the calibrated DH, anchors, planes and drift."""

    missing_hint: ClassVar[str] = " (not a robocal RESULT.json?)"
    root_what: ClassVar[str] = "a JSON object (a robocal RESULT.json)"

    dh: tuple[DHJoint, ...] = key(length=N_JOINTS, what=f"a list of {N_JOINTS} joints")
    anchors: tuple[Anchor, ...] = key(min_length=1, what="a non-empty list of objects")
    planes: tuple[Plane, ...] = key(min_length=1, what="a non-empty list of objects")
    drift: Drift | None = key(absent="default", what="an object or null")
    robot_base: RobotFrame | None = key(absent="omit")
    robot_tool: RobotFrame | None = key(absent="omit")

    def robot_model(self, name: str) -> RobotModel:
        """The calibrated robot the set-up belongs to: ``dh`` with the robot's base and tool frames."""
        return _robot_of(name, self.dh, self.robot_base, self.robot_tool)

    @classmethod
    def from_json(cls, obj: Any, where: str = "RESULT.json") -> Self:
        return super().from_json(obj, where)

    def check(self, at: KeyPath) -> None:
        _check_setup(at, self.anchors, self.planes)


@dataclass(frozen=True, kw_only=True)
class CalibrationResult(Record):
    """RESULT.json (see the module docstring; the key meanings are those of :func:`robocal.calibrate.calibrate`)."""

    missing_hint: ClassVar[str] = " (not a robocal RESULT.json?)"
    root_what: ClassVar[str] = "a JSON object (a robocal RESULT.json)"

    schema_version: int = key(absent="default", default=0)
    robocal_version: str
    robot: str
    method: str
    dh: tuple[DHJoint, ...] = key(length=N_JOINTS, what=f"a list of {N_JOINTS} joints")
    dh_table: tuple[DHTableRow, ...] = key(length=N_JOINTS, what=f"a list of {N_JOINTS} joints")
    robot_base: RobotFrame | None = key(absent="omit")
    robot_tool: RobotFrame | None = key(absent="omit")
    model: KinematicModel | None = key(absent="omit")
    standard_dh: StandardDH | None = key(absent="omit")
    anchors: tuple[Anchor, ...] = key(min_length=1, what="a non-empty list of objects")
    planes: tuple[Plane, ...] = key(min_length=1, what="a non-empty list of objects")
    drift: Drift | None = key(what="an object or null")
    base_transform: BaseTransform | None = key(absent="default")
    fixed_parameters: tuple[ParameterNote, ...]
    weak_parameters: tuple[ParameterNote, ...]
    identifiability: Identifiability
    model_selection: ModelSelection
    summary: str
    noise: Noise | None = key(absent="default")
    accuracy: PredictedAccuracy | None = key(absent="default")
    adequacy: Adequacy | None = key(absent="omit")
    covariance: Covariance | None = key(absent="default")
    metrics: Metrics
    iterations: int
    status: int
    message: str
    time_s: float
    solve_time_s: float
    model_selection_time_s: float
    history: tuple[Iteration, ...]
    final_fit: FinalFit | None = key(absent="default")  # schema 2
    n_train: int
    n_test: int
    train_rows: tuple[RowRef, ...]
    test_rows: tuple[RowRef, ...]
    residuals: Residuals
    config: Mapping[str, Any]
    data_issues: tuple[DataIssueRecord, ...]
    source: str
    exclusion: Exclusion | None = key(absent="omit")
    selected_rows: tuple[int, ...] | None = key(absent="omit")
    observability: Observability | None = key(absent="omit")
    stopped_by_operator: bool | None = key(absent="omit")  # the app's worker: the operator stopped the solver
    # written by the wizard's worker
    acceptance: Acceptance | None = key(absent="omit")
    all_samples_run: str | None = key(absent="omit")  # this MCS run's reference run on all samples
    reference_for: str | None = key(absent="omit")  # this all-samples run is the reference of that MCS run
    selection_check: SelectionCheck | None = key(absent="omit")
    selection_reused: bool | None = key(absent="omit")  # the preview's selection was reused (not selected again)

    @classmethod
    def from_json(cls, obj: Any, where: str = "RESULT.json") -> Self:
        """Validate and read a parsed RESULT.json (RecordError: one line naming ``where`` and the key path)."""
        return super().from_json(obj, where)

    def check(self, at: KeyPath) -> None:
        if self.schema_version < 0 or self.schema_version > SCHEMA_VERSION:
            raise (at / "schema_version").error(
                f"is {self.schema_version}: this robocal reads RESULT.json schema 0..{SCHEMA_VERSION} (a newer robocal "
                "wrote it?)")
        _check_setup(at, self.anchors, self.planes)
        for i, (row, joint) in enumerate(zip(self.dh_table, self.dh, strict=True)):
            for kind in DH_KINDS:
                stem = TABLE_KEYS[kind]
                value, cal = row.value(kind), float(getattr(joint, stem))
                if abs(value - cal) > 1e-9 * max(1.0, abs(value)):
                    raise RecordError(f"{at.where}: {(at / 'dh_table' / i).text()}.{stem} = {value} disagrees with "
                                      f"dh[{i}].{stem} = {cal}")

    def to_json(self) -> dict[str, Any]:
        out = super().to_json()
        out["schema_version"] = SCHEMA_VERSION  # what to_json writes is the current layout
        return out

    # ------------------------------------------------------------------------------ derived values
    @property
    def corrected(self) -> bool:
        """The kinematics were calibrated (not kept at nominal)."""
        return self.model_selection.kinematics != "nominal"

    @property
    def test_rmse_mm(self) -> float | None:
        """Held-out cable RMSE (mm, glitches left out), None without a (finite) test value."""
        return self.metrics.test.rmse if self.metrics.test is not None else None

    @property
    def before_rmse_mm(self) -> float | None:
        return self.metrics.before.rmse if self.metrics.before is not None else None

    @property
    def glitches(self) -> tuple[DataIssueRecord, ...]:
        """The samples flagged as gross reading errors after the fit."""
        return tuple(i for i in self.data_issues if i.is_fit_glitch)

    @property
    def import_issues(self) -> tuple[DataIssueRecord, ...]:
        """What import and screening found (everything but the fit-time glitches)."""
        return tuple(i for i in self.data_issues if not i.is_fit_glitch)

    def params(self) -> FloatArray:
        """Calibrated DH packed (24,) in DH_NAMES order (deg, mm)."""
        return np.array([getattr(j, TABLE_KEYS[k]) for k in DH_KINDS for j in self.dh], dtype=float)

    def nominal_params(self) -> FloatArray:
        """Nominal DH (calibrated − delta) packed (24,) in DH_NAMES order."""
        return np.array([r.value(k) - r.delta(k) for k in DH_KINDS for r in self.dh_table], dtype=float)

    def nominal_kin_params(self) -> FloatArray:
        """Nominal kinematic vector (30,) in KIN_NAMES order: the nominal DH and the nominal tilts (calibrated − delta
        where ``dh_table`` has them, else 0)."""
        beta = [(j.beta_deg or 0.0) - (r.delta_beta_deg or 0.0) for j, r in zip(self.dh, self.dh_table, strict=True)]
        return np.concatenate([self.nominal_params(), np.asarray(beta, dtype=float)])

    def std_params(self) -> FloatArray:
        """1σ per DH parameter (24,), NaN where not estimated."""
        return np.array([np.nan if (s := r.std(k)) is None else s for k in DH_KINDS for r in self.dh_table], dtype=float)

    def calibrated_robot(self, name: str | None = None, home_deg: Any = None) -> RobotModel:
        """The calibrated model as a robot (``name`` default ``"<robot> (calibrated)"``)."""
        return _robot_of(name or f"{self.robot} (calibrated)", self.dh, self.robot_base, self.robot_tool, home_deg)


def _robot_of(name: str, dh: tuple[DHJoint, ...], base: RobotFrame | None, tool: RobotFrame | None,
              home_deg: Any = None) -> RobotModel:
    """A robot from RESULT.json ``dh`` and the robot's fixed frames (``robot_base``, ``robot_tool``)."""
    obj: dict[str, Any] = {"name": name, "dh": [j.to_json() for j in dh]}
    if home_deg is not None:
        obj["home_deg"] = [float(v) for v in home_deg]
    for key_, frame in (("base", base), ("tool", tool)):
        if frame is not None:
            obj[key_] = frame.to_json()
    return RobotModel.from_dict(obj, where="RESULT.json dh")


def _finite(v: float | None) -> float | None:
    return v if v is not None and np.isfinite(v) else None


def _mean(vals: tuple[float | None, ...] | None) -> float | None:
    good = [v for v in (vals or ()) if v is not None and np.isfinite(v)]
    return float(np.mean(good)) if good else None


def check_shape(obj: Any, where: str = "RESULT.json") -> str | None:
    """Why ``obj`` is not a readable RESULT.json (the one-line message), or None if it is."""
    try:
        CalibrationResult.from_json(obj, where)
    except RecordError as exc:
        return str(exc)
    return None

