"""The typed wizard state and the rules that lock and unlock the steps (no streamlit here).

The state of record is the session folder (``sessions.store``): ``manifest.json`` holds the operator, robot and
planes in its own fields and everything else the wizard needs under the key ``"wizard"``. A page run rebuilds
:class:`WizardState` from the manifest, so a reload, a second tab or a resumed session see the same state;
``st.session_state`` only remembers which session the browser tab has open.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from robocal.kinematics import DEFAULT_ROBOT, PRESETS, RobotModel
from robocal.result import CalibrationResult

STEPS: tuple[str, ...] = ("session", "planes", "capture", "select", "calibrate", "results", "archive")
STEP_TITLES: dict[str, str] = {
    "session": "1 · Session",
    "planes": "2 · Planes",
    "capture": "3 · Capture",
    "select": "4 · Select poses",
    "calibrate": "5 · Calibrate",
    "results": "6 · Results",
    "archive": "7 · Archive",
}
SOURCES: tuple[str, ...] = ("upload", "sim", "serial")
ANCHORS: tuple[str, ...] = ("auto", "per-plane", "shared")
KINEMATICS: tuple[str, ...] = ("auto", "identifiable", "strong")
SELECTORS: tuple[str, ...] = ("exchange", "de")
INDICES: tuple[str, ...] = ("O1", "O2", "O3", "O4", "O5", "O6")
MIN_SAMPLES = 12  # calibrate() needs >= 10 training samples after the 20 % test split
MAX_PLANES = 8
DEFAULT_METHOD = "ampc"


@dataclass(frozen=True)
class PlaneSpec:
    """One reference plane: label and nominal tilt to the ground (deg; 0 = parallel, 90 = perpendicular)."""

    label: str
    tilt_deg: float = 0.0

    def normal(self) -> tuple[float, float, float]:
        """Nominal unit normal (base frame) of a plane tilted towards the robot (−x), as in robocal.sim."""
        t = math.radians(self.tilt_deg)
        return (-math.sin(t), 0.0, math.cos(t))

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "tilt_deg": float(self.tilt_deg), "normal": list(self.normal())}

    @staticmethod
    def from_dict(d: Any) -> PlaneSpec:
        """A plane setting, or a fitted plane (a session calibrated by ``robocal calibrate --session-dir`` keeps the
        fitted planes, ``{label, normal, offset_mm}``): its tilt to the ground then comes from the normal."""
        if not isinstance(d, dict):
            raise ValueError("plane: expected an object with 'label'")
        tilt = d.get("tilt_deg")
        if not isinstance(tilt, (int, float)) or isinstance(tilt, bool):
            n = d.get("normal")
            ok = (isinstance(n, list) and len(n) == 3
                  and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in n))
            size = math.sqrt(sum(float(v) ** 2 for v in n)) if ok else 0.0
            tilt = math.degrees(math.acos(min(1.0, abs(float(n[2])) / size))) if size > 0 else 0.0
        return PlaneSpec(str(d.get("label", "")), float(tilt))


def default_planes(n: int = 3) -> list[PlaneSpec]:
    """P1..Pn at 0°, 45°, 90° (then 0° again): the paper's and the simulated rig's layout."""
    tilts = (0.0, 45.0, 90.0)
    return [PlaneSpec(f"P{i + 1}", tilts[i] if i < 3 else 0.0) for i in range(n)]


@dataclass(frozen=True)
class WizardState:
    """Everything the wizard asks for; ``session_id`` None means no session is open."""

    session_id: str | None = None
    operator: str = ""
    robot: dict[str, Any] | None = None  # robot JSON (RobotModel.to_dict)
    robot_source: str = f"preset:{DEFAULT_ROBOT}"
    status: str = "new"
    # 2 planes
    planes: tuple[PlaneSpec, ...] = field(default_factory=lambda: tuple(default_planes()))
    planes_confirmed: bool = False
    sigma_L_mm: float = 0.02
    sigma_D_mm: float = 0.005
    threshold_mm: float = 0.3
    anchor: str = "auto"  # decided by cross-validation unless the operator knows
    # 3 capture
    source: str = "upload"
    upload_file: str = ""  # file name inside <session>/upload/
    exclude_outliers: bool = False
    excluded: tuple[str, ...] = ()  # sample keys (see services.sample_keys) excluded by the operator
    sim_seed: int = 0
    sim_faults: float = 0.0
    n_poses: int = 60
    rig_toml: str = ""
    # 4 select
    select_enabled: bool = False
    select_index: str = "O6"
    select_k: int = 20
    selector: str = "exchange"
    selection_done: bool = False
    # 5 calibrate
    method: str = DEFAULT_METHOD
    compare: tuple[str, ...] = ()
    kinematics: str = "auto"  # nominal / strong / identifiable subset by cross-validation
    test_fraction: float = 0.2
    seed: int = 0
    last_run: str = ""

    # ------------------------------------------------------------------------------------------ (de)serialise
    def robot_model(self) -> RobotModel:
        """The session's robot (the preset ``DEFAULT_ROBOT`` when none is set)."""
        if self.robot is None:
            return PRESETS[DEFAULT_ROBOT]
        return RobotModel.from_dict(self.robot, where="session robot")

    def plane_labels(self) -> tuple[str, ...]:
        return tuple(p.label for p in self.planes)

    def wizard_dict(self) -> dict[str, Any]:
        """The part stored under manifest["wizard"] (operator, robot, planes, status live in the manifest)."""
        d = asdict(self)
        for k in ("session_id", "operator", "robot", "planes", "status"):
            d.pop(k)
        d["excluded"] = list(self.excluded)
        d["compare"] = list(self.compare)
        return d

    def manifest_fields(self) -> dict[str, Any]:
        return {
            "operator": self.operator,
            "robot": self.robot,
            "planes": [p.to_dict() for p in self.planes],
            "wizard": self.wizard_dict(),
        }

    @staticmethod
    def from_manifest(manifest: dict[str, Any]) -> WizardState:
        """Rebuild the state from a manifest; unknown or ill-typed wizard keys fall back to the defaults."""
        base = WizardState()
        raw = manifest.get("wizard") if isinstance(manifest.get("wizard"), dict) else {}
        assert isinstance(raw, dict)
        kw: dict[str, Any] = {}
        for f in fields(WizardState):
            if f.name in ("session_id", "operator", "robot", "planes", "status") or f.name not in raw:
                continue
            kw[f.name] = _coerce(getattr(base, f.name), raw[f.name])
        planes_raw = manifest.get("planes")
        planes = base.planes
        if isinstance(planes_raw, list) and planes_raw:
            try:
                planes = tuple(PlaneSpec.from_dict(p) for p in planes_raw)
            except (ValueError, TypeError):
                planes = base.planes
        robot = manifest.get("robot") if isinstance(manifest.get("robot"), dict) else None
        return replace(
            base,
            session_id=str(manifest.get("id")) if manifest.get("id") else None,
            operator=str(manifest.get("operator") or ""),
            robot=robot,
            status=str(manifest.get("status") or "new"),
            planes=planes,
            **kw,
        )


def _coerce(default: Any, value: Any) -> Any:
    """``value`` converted to the type of ``default``; the default if that is not possible."""
    try:
        if isinstance(default, bool):
            return bool(value)
        if isinstance(default, int):
            return int(value) if not isinstance(value, bool) else default
        if isinstance(default, float):
            v = float(value)
            return v if math.isfinite(v) else default
        if isinstance(default, str):
            return str(value)
        if isinstance(default, tuple):
            return tuple(str(v) for v in value) if isinstance(value, (list, tuple)) else default
    except (TypeError, ValueError):
        return default
    return value


# ---------------------------------------------------------------------------------------------- validation
def planes_problems(planes: tuple[PlaneSpec, ...] | list[PlaneSpec]) -> list[str]:
    """Messages for an invalid plane list (empty list = valid)."""
    out: list[str] = []
    if not planes:
        return ["at least one plane is needed"]
    if len(planes) > MAX_PLANES:
        out.append(f"at most {MAX_PLANES} planes")
    seen: set[str] = set()
    for i, p in enumerate(planes, start=1):
        lab = p.label.strip()
        if not lab:
            out.append(f"plane {i}: the label is empty")
        elif lab in seen:
            out.append(f"plane {i}: label {lab!r} is used twice")
        elif len(lab) > 40 or any(c in lab for c in ",\n\r\"'"):
            out.append(f"plane {i}: label {lab!r} must be at most 40 characters without , ' \" or line breaks")
        seen.add(lab)
        if not (0.0 <= p.tilt_deg <= 180.0):
            out.append(f"plane {i}: tilt must be between 0 and 180 degrees, got {p.tilt_deg:g}")
    return out


def settings_problems(state: WizardState) -> list[str]:
    """Messages for invalid noise / threshold / anchor settings."""
    out = []
    for name, v in (("cable noise σ_L", state.sigma_L_mm), ("dial noise σ_D", state.sigma_D_mm)):
        if not (math.isfinite(v) and 0.0 < v <= 10.0):
            out.append(f"{name} must be in (0, 10] mm, got {v:g}")
    if not (math.isfinite(state.threshold_mm) and 0.0 < state.threshold_mm <= 100.0):
        out.append(f"acceptance threshold must be in (0, 100] mm, got {state.threshold_mm:g}")
    if state.anchor not in ANCHORS:
        out.append(f"anchor must be one of {', '.join(ANCHORS)}, got {state.anchor!r}")
    return out


@dataclass(frozen=True)
class StepStatus:
    """``unlocked``: the page can be used; ``done``: its output is there; ``reason``: why it is locked."""

    unlocked: bool
    done: bool
    reason: str = ""


@dataclass(frozen=True)
class Progress:
    """Facts about the session that the step rules need (computed by services from the store)."""

    n_valid: int = 0
    n_runs: int = 0
    plane_mismatch: tuple[str, ...] = ()


def step_status(state: WizardState, progress: Progress) -> dict[str, StepStatus]:
    """Which steps are unlocked/done. A step is unlocked once every earlier required step is valid; a locked
    step's ``reason`` names the first thing that blocks it (and the step where it is fixed)."""
    st: dict[str, StepStatus] = {}
    has_session = state.session_id is not None
    robot_ok = True
    try:
        state.robot_model()
    except ValueError:
        robot_ok = False
    s_ok = has_session and robot_ok
    if not has_session:
        blocker = "no session is open: create a new one or resume one in step 1"
    elif not robot_ok:
        blocker = "the session's robot description is not valid: choose the robot again in step 1"
    else:
        blocker = ""
    st["session"] = StepStatus(True, s_ok, "")
    planes_ok = s_ok and state.planes_confirmed and not planes_problems(state.planes) and not settings_problems(state)
    st["planes"] = StepStatus(s_ok, planes_ok, blocker)
    if s_ok and not planes_ok:
        blocker = ("the planes and settings have a problem: correct them in step 2" if state.planes_confirmed else
                   "the planes and settings are not confirmed yet: confirm them in step 2")
    cap_ok = planes_ok and progress.n_valid >= MIN_SAMPLES and not progress.plane_mismatch
    st["capture"] = StepStatus(planes_ok, cap_ok, blocker)
    if planes_ok and not cap_ok:
        if progress.n_valid < MIN_SAMPLES:
            blocker = (f"no valid samples yet: upload a file or capture at least {MIN_SAMPLES} samples in step 3"
                       if progress.n_valid == 0 else
                       f"{progress.n_valid} valid sample{'s' if progress.n_valid != 1 else ''} in use; at least "
                       f"{MIN_SAMPLES} are needed: capture or upload more (or include excluded ones) in step 3")
        else:
            names = ", ".join(progress.plane_mismatch)
            blocker = (f"the samples on plane{'s' if len(progress.plane_mismatch) > 1 else ''} {names} are on no "
                       "configured plane: add the plane in step 2, or exclude those samples in step 3")
    st["select"] = StepStatus(cap_ok, cap_ok and (state.selection_done or not state.select_enabled), blocker)
    st["calibrate"] = StepStatus(cap_ok, cap_ok and progress.n_runs > 0, blocker)
    res_reason = blocker if not has_session else "" if progress.n_runs else "no calibration has been run yet: run one in step 5"
    st["results"] = StepStatus(has_session and progress.n_runs > 0, progress.n_runs > 0, res_reason)
    st["archive"] = StepStatus(True, False, "")
    return st


def first_open_step(status: dict[str, StepStatus]) -> str:
    """The first unlocked step that is not done (where a resumed session continues)."""
    for s in STEPS[:-1]:  # the archive is never "the next thing to do"
        if status[s].unlocked and not status[s].done:
            return s
    return "results"


def test_rmse(result: Mapping[str, Any] | CalibrationResult) -> float | None:
    """Held-out cable RMSE (mm) of a result (glitches left out), None without one (or when the result cannot be
    read) — :attr:`robocal.result.CalibrationResult.test_rmse_mm`."""
    typed = _typed(result)
    return None if typed is None else typed.test_rmse_mm


def _typed(result: Mapping[str, Any] | CalibrationResult) -> CalibrationResult | None:
    try:
        return result if isinstance(result, CalibrationResult) else CalibrationResult.from_json(dict(result))
    except ValueError:
        return None


def acceptance_record(result: Mapping[str, Any], threshold_mm: float) -> dict[str, Any]:
    """RESULT.json ``acceptance`` (written by the wizard when a run finishes): the verdict with the threshold it was
    graded against, so a later change of the threshold does not re-grade the run."""
    ok, sentence = verdict_of(result, threshold_mm)
    return {"threshold_mm": float(threshold_mm), "test_rmse_mm": test_rmse(result), "passed": ok, "sentence": sentence,
            "meaning": "acceptance test at the time of the run: held-out cable RMSE ≤ threshold_mm and no set-up "
                       "problem"}


def graded_threshold(result: Mapping[str, Any] | CalibrationResult, threshold_mm: float) -> float:
    """The threshold a run was graded against when it finished (RESULT.json ``acceptance``, written by the wizard),
    else ``threshold_mm`` (runs written before the wizard stored it, or by the CLI)."""
    if isinstance(result, CalibrationResult):
        return float(result.acceptance.threshold_mm) if result.acceptance is not None else float(threshold_mm)
    acc = result.get("acceptance")
    if isinstance(acc, Mapping):
        thr = acc.get("threshold_mm")
        if isinstance(thr, (int, float)) and not isinstance(thr, bool) and math.isfinite(thr):
            return float(thr)
    return float(threshold_mm)


def run_verdict(result: Mapping[str, Any] | CalibrationResult, threshold_mm: float) -> tuple[bool | None, str, float]:
    """(passed, sentence, threshold) of a run: graded against the threshold stored with it (see
    :func:`graded_threshold`); a set-up problem is never accepted (:func:`robocal.report.graded`)."""
    thr = graded_threshold(result, threshold_mm)
    ok, sentence = verdict_of(result, thr)
    return ok, sentence, thr


def verdict_of(result: Mapping[str, Any] | CalibrationResult, threshold_mm: float) -> tuple[bool | None, str]:
    """(accepted, sentence) of a run against ``threshold_mm`` (:func:`robocal.report.graded`; an unreadable result:
    the bare acceptance test on its RMSE)."""
    from robocal.report import graded

    typed = _typed(result)
    if typed is None:
        return verdict(None, threshold_mm)
    ok, _, sentence = graded(typed, threshold_mm)
    return ok, sentence


def verdict(test_rmse_mm: float | None, threshold_mm: float) -> tuple[bool | None, str]:
    """(passed, sentence) for the acceptance test on the held-out cable RMSE (:func:`robocal.report.acceptance`)."""
    from robocal.report import acceptance

    return acceptance(test_rmse_mm, threshold_mm)
