"""What the wizard pages do, callable without streamlit: sessions, data, selection, calibration set-up, exports.

State of record is the session folder (``sessions.store``). Uploaded files are kept verbatim in
``<session>/upload/<name>`` and parsed as data only (``robocal.io``); captured samples live in ``samples.csv``.
Parsed data sets are cached in-process by file identity (path, size, mtime), so a page rerun never re-reads a
large XLSX.
"""

from __future__ import annotations

import io
import json
import re
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import sessions as store
from robocal import report as rpt
from robocal.calibrate import CalibrationOptions, screen_planes, split_indices
from robocal.data import DataIssue, Dataset
from robocal.io import DataFormatError, load_dataset_bytes
from robocal.kinematics import PRESETS, RobotModel, fk_jacobian
from robocal.problem import ProblemConfig, fit_plane_svd
from robocal.render import Table, md_escape
from robocal.result import CalibrationResult, DataIssueRecord
from robocal.solvers import available
from sessions.store import jsonable

from . import model_cache
from .launch import DEMO_ID
from .state import (
    DEFAULT_METHOD,
    MIN_SAMPLES,
    PlaneSpec,
    Progress,
    WizardState,
    graded_threshold,
    planes_problems,
)

UPLOAD_DIR = "upload"
DATA_EXT = (".csv", ".tsv", ".txt", ".xlsx", ".xlsm")
MAX_UPLOAD_BYTES = 50_000_000
MAX_ROBOT_JSON_BYTES = 1_000_000
SAMPLE_TABLE_COLUMNS = ("key", "sheet", "row", "plane", "q1", "q2", "q3", "q4", "q5", "q6", "L", "D")


class ReadOnlyError(ValueError):
    """The session is archived (read-only)."""


# ------------------------------------------------------------------------------------------------ sessions
def create_wizard_session(state: WizardState, root: str | Path | None = None) -> tuple[store.Session, WizardState]:
    """Create a session folder from the wizard's session step; returns it and its state."""
    if not state.operator.strip():
        raise ValueError("operator: enter the name of the person calibrating")
    robot = state.robot_model()
    session = store.create_session(
        root, operator=state.operator.strip(), robot=robot, planes=[p.to_dict() for p in state.planes]
    )
    m = store.update_manifest(session, wizard=state.wizard_dict())
    return session, WizardState.from_manifest(m)


def load_state(session: store.Session) -> WizardState:
    return WizardState.from_manifest(store.read_manifest(session))


def save_fields(session: store.Session, **changes: Any) -> WizardState:
    """Change some wizard fields: read-modify-write of the manifest under the session lock (so two tabs that
    change different fields never lose each other's change). Archived sessions raise :class:`ReadOnlyError`."""
    known = set(WizardState.__dataclass_fields__) - {"session_id", "status"}
    bad = sorted(set(changes) - known)
    if bad:
        raise ValueError(f"unknown wizard field(s): {', '.join(bad)}")
    if "planes" in changes:
        changes["planes"] = tuple(changes["planes"])
    for k in ("excluded", "compare"):
        if k in changes:
            changes[k] = tuple(changes[k])

    def fn(m: dict[str, Any]) -> None:
        if m.get("status") == "archived":
            raise ReadOnlyError(f"session {session.id!r} is archived; it is read-only (open it to view only)")
        st = replace(WizardState.from_manifest(m), **changes)
        m.update(st.manifest_fields())

    return WizardState.from_manifest(store.update_manifest(session, fn=fn))


def session_choices(root: str | Path | None = None) -> list[dict[str, Any]]:
    """Sessions for the resume list (newest first)."""
    return sorted(store.list_sessions(root), key=lambda e: str(e.get("created") or e["id"]), reverse=True)


# --------------------------------------------------------------------------------------------------- robot
def robot_from_json_bytes(data: bytes, filename: str) -> dict[str, Any]:
    """Parse and validate an uploaded robot JSON; returns the robot dict (RobotModel.to_dict)."""
    name = Path(filename).name or "robot.json"
    if len(data) > MAX_ROBOT_JSON_BYTES:
        raise ValueError(f"{name}: larger than {MAX_ROBOT_JSON_BYTES // 1000} kB; a robot JSON is a few hundred bytes")
    try:
        obj = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{name}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return RobotModel.from_dict(obj, where=name).to_dict()


def preset_robot(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise ValueError(f"unknown robot preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name].to_dict()


# ---------------------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class LoadedData:
    """A session's samples as parsed: ``ds`` holds every valid row (flagged outliers included unless
    excluded on import); ``keys`` (N,) identify rows for the operator's exclude toggles."""

    ds: Dataset
    keys: np.ndarray
    origin: str  # "upload:<name>" | "samples.csv"

    @property
    def rejected(self) -> list[DataIssue]:
        """Issues of rows that are not in ``ds`` (invalid on import)."""
        return [i for i in self.ds.issues if i.excluded]


_CACHE: OrderedDict[tuple[Any, ...], LoadedData] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 8


def sample_keys(ds: Dataset) -> np.ndarray:
    """Stable key per row: ``<sheet>!<row>`` for spreadsheet rows, else ``<row>`` (1-based data row)."""
    rows = ds.row.astype(str)
    sheets = ds.sheet.astype(str)
    return np.where(sheets == "", rows, np.char.add(np.char.add(sheets, "!"), rows)).astype(str)


def _cached(key: tuple[Any, ...], make: Callable[[], LoadedData | None]) -> LoadedData | None:
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    val = make()
    if val is None:
        return None
    with _CACHE_LOCK:
        _CACHE[key] = val
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return val


def safe_filename(filename: str) -> str:
    """A file name safe to store: the base name with characters outside [A-Za-z0-9_.-] replaced by '_'."""
    base = Path(str(filename).replace("\\", "/")).name
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", base).lstrip(".") or "upload"
    if ".." in stem:
        stem = stem.replace("..", "_")
    return stem[:120]


def parse_upload(data: bytes, filename: str, exclude_outliers: bool = False) -> Dataset:
    """Parse an uploaded measurement file as data only; raises DataFormatError with the user-facing message."""
    name = safe_filename(filename)
    if Path(name).suffix.lower() not in DATA_EXT:
        raise DataFormatError(
            f"{name}: unsupported file type; expected a CSV (.csv, .tsv, .txt) or an Excel workbook (.xlsx, .xlsm)"
        )
    if len(data) > MAX_UPLOAD_BYTES:
        raise DataFormatError(f"{name}: {len(data) / 1e6:.1f} MB is larger than the {MAX_UPLOAD_BYTES // 1_000_000} MB limit")
    return load_dataset_bytes(data, name, exclude_outliers=exclude_outliers, max_bytes=MAX_UPLOAD_BYTES)


def import_upload(session: store.Session, filename: str, data: bytes) -> tuple[WizardState, Dataset, list[str]]:
    """Validate an upload, keep it in the session and make it the session's data. Returns the new state, the data
    set and notices for the operator (e.g. plane labels adopted from the file). Raises DataFormatError."""
    state = load_state(session)
    if state.status == "archived":
        raise ReadOnlyError(f"session {session.id!r} is archived; it is read-only")
    ds = parse_upload(data, filename, state.exclude_outliers)
    name = safe_filename(filename)
    d = session.path / UPLOAD_DIR
    d.mkdir(exist_ok=True)
    store.atomic_write_bytes(d / name, data)
    notices: list[str] = []
    changes: dict[str, Any] = {"source": "upload", "upload_file": name, "excluded": (), "selection_done": False}
    new_planes = adopt_planes(state.planes, ds.planes)
    if new_planes is not None:
        changes["planes"] = new_planes
        notices.append(
            f"The file's planes ({', '.join(ds.planes)}) replace the configured ones "
            f"({', '.join(state.plane_labels())}); nominal tilts kept in order — check them in step 2."
        )
    new_state = save_fields(session, **changes)
    if store.read_manifest(session)["status"] in ("new", "capturing"):
        store.mark_captured(session)
        new_state = load_state(session)
    return new_state, ds, notices


def adopt_planes(configured: tuple[PlaneSpec, ...], found: tuple[str, ...]) -> tuple[PlaneSpec, ...] | None:
    """New plane list when the data's labels differ from the configured ones (tilts kept by position)."""
    if set(found) <= set(p.label for p in configured) or not found:
        return None
    out = []
    for i, lab in enumerate(found):
        tilt = configured[i].tilt_deg if i < len(configured) else 0.0
        out.append(PlaneSpec(lab, tilt))
    return tuple(out) if not planes_problems(out) else None


def load_session_data(session: store.Session, state: WizardState) -> LoadedData | None:
    """The session's samples (upload file or samples.csv), cached by file identity; None when there are none."""
    if state.source == "upload":
        if not state.upload_file:
            return None
        p = session.path / UPLOAD_DIR / state.upload_file
        try:
            stt = p.stat()
        except FileNotFoundError:
            raise DataFormatError(f"{state.upload_file}: the uploaded file is missing from the session folder") from None
        key = ("upload", str(p), stt.st_size, stt.st_mtime_ns, state.exclude_outliers)

        def make_upload() -> LoadedData:
            ds = load_dataset_bytes(p.read_bytes(), state.upload_file, exclude_outliers=state.exclude_outliers,
                                    max_bytes=MAX_UPLOAD_BYTES)
            return LoadedData(ds, sample_keys(ds), f"upload:{state.upload_file}")

        return _cached(key, make_upload)
    p = session.samples_path
    try:
        stt = p.stat()
    except FileNotFoundError:
        return None
    key = ("samples", str(p), stt.st_size, stt.st_mtime_ns, state.exclude_outliers)

    def make_samples() -> LoadedData | None:
        raw = p.read_bytes()
        raw = raw[: raw.rfind(b"\n") + 1]  # a line being written is not a sample yet
        if raw.count(b"\n") <= 1:
            return None
        ds = load_dataset_bytes(raw, "samples.csv", exclude_outliers=state.exclude_outliers,
                                max_bytes=MAX_UPLOAD_BYTES)
        return LoadedData(ds, sample_keys(ds), "samples.csv")

    if store.sample_count(session) == 0:
        return None
    return _cached(key, make_samples)


def active_dataset(loaded: LoadedData, excluded: tuple[str, ...] | list[str]) -> Dataset:
    """The samples used for selection and calibration: all valid rows minus the operator's exclusions."""
    if not excluded:
        return loaded.ds
    keep = ~np.isin(loaded.keys, np.asarray(list(excluded), dtype=str))
    return loaded.ds.subset(np.flatnonzero(keep))


def progress(session: store.Session | None, state: WizardState) -> Progress:
    """Facts for :func:`app.state.step_status` (never raises: a broken upload counts as no data)."""
    if session is None:
        return Progress()
    try:
        loaded = load_session_data(session, state)
    except (DataFormatError, OSError, ValueError):
        loaded = None
    n_valid = 0
    mismatch: tuple[str, ...] = ()
    if loaded is not None:
        act = active_dataset(loaded, state.excluded)
        n_valid = len(act)
        mismatch = tuple(p for p in act.planes if p not in state.plane_labels())
    return Progress(n_valid=n_valid, n_runs=len(store.list_runs(session)), plane_mismatch=mismatch)


_WHERE = re.compile(r"^(sheet '[^']*' )?(line \d+ \(data row \d+\)|row \d+)(, |: )?(column [^:]+: )?")
ISSUE_WORDS = {
    "invalid": "invalid value", "duplicate": "duplicate pose", "outlier": "outlier reading",
    "glitch": "sudden jump (typing error?)", "out_of_range": "out of range", "unit": "unit", "format": "format",
    "plane_left_out": "plane left out",
}


def issue_text(i: DataIssue) -> str:
    """An import issue's message without its location prefix (the table shows sheet and line)."""
    return _WHERE.sub("", i.message, count=1)


def row_flags(ds: Dataset) -> dict[tuple[str, int], list[str]]:
    """(sheet, row) → messages of the import issues on rows that are in ``ds`` (kept outliers, duplicates)."""
    out: dict[tuple[str, int], list[str]] = {}
    for i in ds.issues:
        if i.excluded or i.row <= 0:
            continue
        out.setdefault((i.sheet or "", int(i.row)), []).append(
            f"{ISSUE_WORDS.get(i.kind, i.kind)} in {i.column}: {issue_text(i)}")
    return out


def sample_table(loaded: LoadedData, state: WizardState) -> pd.DataFrame:
    """One row per valid sample: exclude toggle, validation flags, key, sheet, line (as the user's spreadsheet or
    editor shows it), plane, q1..q6 (deg), L, D (mm)."""
    ds = loaded.ds
    flags = row_flags(ds)
    configured = set(state.plane_labels())
    msgs = []
    for sh, r, pl in zip(ds.sheet.tolist(), ds.row.tolist(), ds.plane.tolist(), strict=True):
        m = list(flags.get((str(sh), int(r)), []))
        if pl not in configured:
            m.append(f"plane {pl!r} is not one of the configured planes")
        msgs.append("; ".join(m))
    df = pd.DataFrame({
        "exclude": np.isin(loaded.keys, np.asarray(list(state.excluded), dtype=str)),
        "flags": msgs,
        "key": loaded.keys,
        "sheet": ds.sheet,
        "line": ds.line,
        "plane": ds.plane,
        **{f"q{i + 1}": ds.q_deg[:, i] for i in range(6)},
        "L": ds.L_mm,
        "D": ds.D_mm,
    })
    if not ds.sheet.astype(bool).any():
        df = df.drop(columns=["sheet"])
    return df


def import_issue_table(ds: Dataset) -> pd.DataFrame:
    """What import found, one row per issue: sheet, line, column, what, rejected or kept, message (no empty cells)."""
    rows = []
    for i in ds.issues:
        if i.row <= 0:
            continue
        rows.append({"sheet": i.sheet or "", "line": int(i.line), "column": i.column,
                     "what": ISSUE_WORDS.get(i.kind, i.kind),
                     "kept?": "rejected" if i.excluded else "kept (flagged)", "details": issue_text(i)})
    df = pd.DataFrame(rows, columns=["sheet", "line", "column", "what", "kept?", "details"])
    if not df["sheet"].astype(bool).any():
        df = df.drop(columns=["sheet"])
    return df


def issue_summary(ds: Dataset) -> dict[str, int]:
    """Import issue counts by kind in words (rows rejected vs kept-but-flagged)."""
    out: dict[str, int] = {}
    for i in ds.issues:
        k = f"{ISSUE_WORDS.get(i.kind, i.kind)} ({'rejected' if i.excluded else 'kept, flagged'})"
        out[k] = out.get(k, 0) + 1
    return out


def flagged_keys(loaded: LoadedData) -> list[str]:
    """Keys of rows with an import flag (outlier, glitch, duplicate) — candidates for "exclude all flagged"."""
    flags = row_flags(loaded.ds)
    sel = [bool(flags.get((str(s), int(r)))) for s, r in zip(loaded.ds.sheet.tolist(), loaded.ds.row.tolist(), strict=True)]
    return [str(k) for k, f in zip(loaded.keys.tolist(), sel, strict=True) if f]


def tcp_points(ds: Dataset, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Nominal TCP (N,3) mm and dial contact points TCP − D·z (N,3) mm."""
    if len(ds) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    p, z, _, _ = fk_jacobian(robot, ds.q_deg)
    return p, p - ds.D_mm[:, None] * z


FLATNESS_CONFLICT_MM = 2.0  # contact points farther than this (RMS) from one plane: not one plane's samples
TILT_OFFER_DEG = 10.0  # a fitted tilt this far from the configured one is offered as the plane's orientation
NARROW_PATCH = 0.05  # second/first singular value of the contact points below this: the orientation is undetermined


@dataclass(frozen=True)
class PlaneCheck:
    """The plane check of the capture step: ``table`` per configured plane; ``fitted`` the plane list with the
    tilts fitted from the data (None when nothing differs enough to offer); ``conflicts`` the real problems."""

    table: pd.DataFrame
    fitted: tuple[PlaneSpec, ...] | None
    conflicts: tuple[str, ...]


def plane_check(ds: Dataset, robot: RobotModel, planes: tuple[PlaneSpec, ...]) -> PlaneCheck:
    """Per configured plane: samples, the tilt fitted to the dial contact points (TCP − D·z, nominal kinematics)
    next to the configured tilt, and how flat the points are. A different tilt is offered, not warned about (the
    configured tilt is only a starting value); a conflict is points that do not lie on one plane."""
    _, contact = tcp_points(ds, robot)
    rows = []
    fitted: list[PlaneSpec] = []
    offer = False
    conflicts: list[str] = []
    for p in planes:
        sel = ds.plane == p.label
        n = int(sel.sum())
        tilt = rms = float("nan")
        narrow = False
        if n >= 3:
            pts = contact[sel]
            nrm, c = fit_plane_svd(pts, np.array(p.normal()))
            sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
            narrow = bool(sv[1] < NARROW_PATCH * max(sv[0], 1e-12))
            tilt = float(np.degrees(np.arccos(np.clip(abs(nrm[2]), 0.0, 1.0))))
            rms = float(np.sqrt(np.mean((pts @ nrm - c) ** 2)))
        if n == 0:
            check = "no samples on this plane yet"
        elif n < 3:
            check = "too few samples to fit the plane"
        elif rms > FLATNESS_CONFLICT_MM:
            check = (f"the contact points are {rms:.1f} mm (RMS) off one plane: some samples are from another plane "
                     "(label) or the plane moved during the recording")
            conflicts.append(f"plane {p.label}: {check}")
        elif narrow:
            check = "ok (the touched patch is too narrow to fit its orientation)"
        elif abs(tilt - p.tilt_deg) > TILT_OFFER_DEG:
            check = f"the data say {tilt:.1f}°, not the {p.tilt_deg:g}° set in step 2"
            offer = True
        else:
            check = "ok"
        fitted.append(PlaneSpec(p.label, round(tilt, 1)) if np.isfinite(tilt) and not narrow and
                      rms <= FLATNESS_CONFLICT_MM else p)
        rows.append({"plane": p.label, "samples": n, "tilt set in step 2 (deg)": f"{p.tilt_deg:g}",
                     "tilt fitted to the data (deg)": f"{tilt:.1f}" if np.isfinite(tilt) else "—",
                     "flatness RMS (mm)": f"{rms:.3f}" if np.isfinite(rms) else "—", "check": check})
    return PlaneCheck(pd.DataFrame(rows), tuple(fitted) if offer else None, tuple(conflicts))


# --------------------------------------------------------------------------------------- calibration set-up
def methods() -> list[str]:
    """Registered solver names, the default (AMPC, else LM) first."""
    names = available()
    first = DEFAULT_METHOD if DEFAULT_METHOD in names else "lm"
    return [first] + [m for m in names if m != first]


METHOD_WORDS = {
    "ampc": "adaptive multi-plane constraint fit (recommended)",
    "lm": "Levenberg–Marquardt least squares",
    "ls": "iterated linear least squares",
    "ekf": "extended Kalman filter",
    "ukf": "unscented Kalman filter",
    "pf": "particle filter",
    "pso": "particle swarm search",
    "sa": "simulated annealing search",
}
METHOD_HELP = ("How the final fit is solved. AMPC (the paper's method M8: ADMM with the plane constraints) is the "
               "default; LM is plain damped least squares; the Kalman, particle and search methods are the paper's "
               "baselines (M1–M7), slower and kept for comparison.")


def method_label(name: str) -> str:
    return rpt.method_label(name)


def method_choice_label(name: str) -> str:
    """The method in the method picker: ``AMPC — adaptive multi-plane constraint fit (recommended)`` (the code
    first: it names the run)."""
    words = METHOD_WORDS.get(name)
    return f"{name.upper()} — {words}" if words else name.upper()


def resolve_method(name: str) -> str:
    """``name`` if registered, else the default fallback (ampc → lm)."""
    names = available()
    return name if name in names else methods()[0]


def build_options(state: WizardState, method: str, select: bool | None = None) -> CalibrationOptions:
    """CalibrationOptions from the wizard state (sensor noise → ProblemConfig; MCS when enabled)."""
    use_sel = state.select_enabled if select is None else select
    cfg = ProblemConfig(sigma_L_mm=state.sigma_L_mm, sigma_D_mm=state.sigma_D_mm)
    return CalibrationOptions(
        method=method, anchor=state.anchor, drift="auto", kinematics=state.kinematics,
        test_fraction=state.test_fraction, seed=state.seed, select_k=state.select_k if use_sel else None,
        index=state.select_index, selector=state.selector, config=cfg,
    )


def run_name(method: str, state: WizardState) -> str:
    """The base name of a run (the worker makes it unique: ``ampc``, ``ampc-2``…)."""
    return f"{method}-mcs" if state.select_enabled else method


def run_specs(state: WizardState, exclude_outliers: bool = False) -> list[Any]:
    """The runs one click starts: the chosen method (with MCS when enabled), the comparison methods, and — when
    MCS selects from samples already recorded — the same method on all samples, so the Results page can say what
    the selection cost or gained. ``exclude_outliers``: leave the flagged gross glitches out and refit."""
    from .worker import RunSpec

    chosen = resolve_method(state.method)
    names = methods()
    out = [RunSpec(run_name(chosen, state), replace(build_options(state, chosen), exclude_outliers=exclude_outliers))]
    if state.select_enabled:
        out.append(RunSpec(chosen, replace(build_options(state, chosen, select=False),
                                           exclude_outliers=exclude_outliers), role="all samples"))
    for m in state.compare:
        if m != chosen and m in names:
            out.append(RunSpec(run_name(m, state), replace(build_options(state, m), exclude_outliers=exclude_outliers),
                               role="compare"))
    return out


# ------------------------------------------------------------------------------------------------ selection
def training_positions(ds: Dataset, opts: CalibrationOptions) -> np.ndarray:
    """Positions in ``ds`` of the training samples calibrate() will fit on (its plane screening and split)."""
    screened, _ = screen_planes(ds)
    base = np.flatnonzero(np.isin(ds.plane, list(screened.planes))) if len(screened) != len(ds) else np.arange(len(ds))
    train_idx, _ = split_indices(screened, opts.test_fraction, opts.seed, opts.per_plane)
    return np.asarray(base[train_idx], dtype=np.int64)


def compute_selection(ds: Dataset, robot: RobotModel, state: WizardState, curve_points: int = 8,
                      progress: model_cache.Progress | None = None) -> dict[str, Any]:
    """MCS preview on the training split: robocal.mcs.select with the model calibrate() will use (the same model
    choice — computed here once, with ``progress``, and reused by the calibration — the same noise levels and
    fit, so the same rows, glitches skipped alike). Returns the selected sample positions in ``ds``, their
    rows/lines/keys, the index value, and the index-vs-k curve."""
    import time

    from robocal.mcs import select

    t0 = time.perf_counter()
    opts = build_options(state, "lm", select=True)
    k = int(state.select_k)
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    choice, _ = model_cache.get(ds, robot, opts, progress=progress)
    t_choice = time.perf_counter() - t0
    train_pos = training_positions(ds, opts)
    train = ds.subset(train_pos)
    smallest = min(int(np.sum(train.plane == p)) for p in train.planes)
    n_pl = len(train.planes)
    start = choice.starts.get("kinematic")
    kmax = max(2, min(smallest, 3 * k))
    ks_per = sorted({int(round(v)) for v in np.geomspace(2, kmax, curve_points)} | {min(k, smallest)})
    if progress is not None:
        progress(1, 1, f"selecting {k} poses per plane from {len(train)} training samples")
    sel = select(train, robot, choice.config, choice.kinematics, k, index=state.select_index, selector=state.selector,
                 seed=state.seed, noise=choice.noise, start=start if start is not None and start[0].n_samples == len(train)
                 else None, curve_k=ks_per)
    pos = train_pos[sel.indices]
    keys = sample_keys(ds)
    curve_k, curve_v = sel.curve or ([], [])
    glitch_pos = train_pos[sel.glitches]
    return {
        "indices": [int(v) for v in ds.row[pos] - 1] if not ds.sheet.astype(bool).any() else [int(v) for v in pos],
        "positions": [int(v) for v in pos],
        "keys": [str(v) for v in keys[pos]],
        "rows": [int(v) for v in ds.row[pos]],
        "lines": [int(v) for v in ds.line[pos]],
        "sheets": [str(v) for v in ds.sheet[pos]],
        "planes": [str(v) for v in ds.plane[pos]],
        "k_per_plane": k,
        "index": state.select_index,
        "selector": state.selector,
        "value": float(sel.result.value),
        "observability": sel.observability(),
        "parameters": list(sel.names),
        "k": [int(v) for v in curve_k],
        "values": [float(v) for v in curve_v],
        "curve_method": "round-robin greedy build (a lower bound of the exchange optimum; the chosen k is exchanged)",
        "glitches_skipped": [int(v) for v in ds.row[glitch_pos]],
        "glitches_skipped_lines": [int(v) for v in ds.line[glitch_pos]],
        "n_train": len(train),
        "n_planes": n_pl,
        "time_s": {"model_choice": t_choice, "total": time.perf_counter() - t0},
        "settings": {"anchor": choice.config.anchor, "kinematics": choice.kinematics, "seed": state.seed,
                     "test_fraction": state.test_fraction},
    }


def save_selection(session: store.Session, sel: Mapping[str, Any]) -> WizardState:
    store.save_selection(session, sel)
    return save_fields(session, selection_done=True)


def selection_positions(sel: Mapping[str, Any] | None, loaded: LoadedData, ds: Dataset) -> np.ndarray:
    """Positions in ``ds`` of a stored selection's keys (those still present)."""
    if not sel or "keys" not in sel:
        return np.zeros(0, dtype=np.int64)
    keys = sample_keys(ds)
    return np.flatnonzero(np.isin(keys, np.asarray(sel["keys"], dtype=str)))


def poses_csv(ds: Dataset, positions: np.ndarray) -> bytes:
    """Poses to measure: q1..q6, plane, pose_id (the drivers' POSES.csv format, read by ``robocal capture``)."""
    buf = io.StringIO()
    buf.write("q1,q2,q3,q4,q5,q6,plane,pose_id\n")
    keys = sample_keys(ds)
    for i in np.asarray(positions, dtype=np.int64).tolist():
        q = ",".join(repr(float(v)) for v in ds.q_deg[i])
        pid = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{ds.plane[i]}-{keys[i]}")
        buf.write(f"{q},{ds.plane[i]},{pid}\n")
    return buf.getvalue().encode("utf-8")


def plan_from_candidates(data: bytes, filename: str, robot: RobotModel, k: int, index: str, selector: str,
                         seed: int) -> dict[str, Any]:
    """Pose planning before measuring (``robocal select``): which candidate rows to measure."""
    import tempfile

    from robocal.planning import plan_selection

    name = safe_filename(filename)
    if Path(name).suffix.lower() not in (".csv", ".txt", ".tsv"):
        raise ValueError(f"{name}: expected a CSV of candidate poses (q1..q6[, plane])")
    if len(data) > 20_000_000:
        raise ValueError(f"{name}: larger than 20 MB")
    with tempfile.TemporaryDirectory(prefix="robocal-plan-") as d:
        p = Path(d) / name
        p.write_bytes(data)
        try:
            return plan_selection(p, robot, k=k, index=index, method=selector, seed=seed)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None


# -------------------------------------------------------------------------------------------------- results
def list_results(session: store.Session) -> list[str]:
    return store.list_runs(session)


def load_result(session: store.Session, run: str) -> dict[str, Any]:
    return store.load_result(session, run)


def typed_result(result: Mapping[str, Any] | CalibrationResult, run: str = "RESULT") -> CalibrationResult:
    """The typed result (:class:`robocal.result.CalibrationResult`); ValueError naming ``results/<run>.json`` and
    the key when the dictionary is not a readable RESULT.json."""
    if isinstance(result, CalibrationResult):
        return result
    return CalibrationResult.from_json(result, where=f"results/{run}.json")


def table_frame(table: Table) -> pd.DataFrame:
    """A renderer table as a DataFrame (headers with units, cells as formatted text: no None)."""
    return pd.DataFrame(list(table.rows), columns=table.headers)


def metrics_table(result: Mapping[str, Any] | CalibrationResult) -> pd.DataFrame:
    """Cable-length error before and after (mm) — :func:`robocal.report.metrics_table`."""
    return table_frame(rpt.metrics_table(typed_result(result)))


def dh_frame(result: Mapping[str, Any] | CalibrationResult) -> pd.DataFrame:
    """The DH parameters: nominal, calibrated, change, 1σ, status (deg, mm) — :func:`robocal.report.dh_table`."""
    return table_frame(rpt.dh_table(typed_result(result)))


def load_typed_results(session: store.Session) -> tuple[list[tuple[str, CalibrationResult]], dict[str, str]]:
    """The session's readable runs (oldest first) and, per unreadable run, why (one line)."""
    runs: list[tuple[str, CalibrationResult]] = []
    bad: dict[str, str] = {}
    for run in store.list_runs(session):
        try:
            runs.append((run, typed_result(store.load_result(session, run), run)))
        except (OSError, ValueError) as exc:
            bad[run] = str(exc)
    return runs, bad


def runs_table(session: store.Session, threshold_mm: float,
               runs: Sequence[tuple[str, CalibrationResult]] | None = None) -> pd.DataFrame:
    """One row per readable run (``runs``: already loaded ones): method, outcome, before/held-out RMSE, acceptance
    (as graded when the run finished, against the threshold shown), kinematics, solver, time —
    :func:`robocal.report.runs_table`."""
    runs = load_typed_results(session)[0] if runs is None else runs
    frames = []
    for name, r in runs:
        thr = graded_threshold(r, threshold_mm)
        df = table_frame(rpt.runs_table([(name, r)], thr))
        df.insert(list(df.columns).index("acceptance") + 1, "threshold (mm)", f"{thr:.3f}")
        frames.append(df)
    if not frames:
        return table_frame(rpt.runs_table([], threshold_mm))
    return pd.concat(frames, ignore_index=True)


def result_json_bytes(result: Mapping[str, Any]) -> bytes:
    return (json.dumps(jsonable(result), indent=2, allow_nan=False) + "\n").encode("utf-8")


def calibrated_robot(result: Mapping[str, Any] | CalibrationResult, nominal: RobotModel, run: str) -> RobotModel:
    return typed_result(result, run).calibrated_robot(f"{nominal.name} calibrated ({run})", nominal.home_deg)


def robot_json_bytes(result: Mapping[str, Any] | CalibrationResult, nominal: RobotModel, run: str) -> bytes:
    return (json.dumps(calibrated_robot(result, nominal, run).to_dict(), indent=2) + "\n").encode("utf-8")


def predictions_csv_bytes(result: Mapping[str, Any] | CalibrationResult, ds: Dataset) -> bytes:
    """Per sample: measured and predicted L and D with the calibrated model, residuals, and train/test role."""
    from robocal.predict import predict_rows

    typed = typed_result(result)
    df = predict_rows(typed.to_json() if isinstance(result, CalibrationResult) else dict(result), ds)
    role = np.full(len(ds), "unused", dtype=object)
    keyset = {(r.sheet or "", r.row): "train" for r in typed.train_rows}
    keyset.update({(r.sheet or "", r.row): "test" for r in typed.test_rows})
    for i, (sh, rw) in enumerate(zip(ds.sheet.tolist(), ds.row.tolist(), strict=True)):
        role[i] = keyset.get((str(sh), int(rw)), "unused")
    df["role"] = role
    return df.to_csv(index=False).encode("utf-8")


def min_samples_message(n: int) -> str:
    return f"{n} valid samples; at least {MIN_SAMPLES} are needed to calibrate (20 % are held out for the test)"


# -------------------------------------------------------------------------------------------------- archive
_SUMMARY_CACHE: dict[tuple[str, int], dict[str, Any]] = {}


def _run_summary(session: store.Session, run: str) -> dict[str, Any] | None:
    p = session.results_dir / f"{run}.json"
    try:
        key = (str(p), p.stat().st_mtime_ns)
    except OSError:
        return None
    hit = _SUMMARY_CACHE.get(key)
    if hit is None:
        try:
            r = typed_result(store.load_result(session, run), run)
        except (OSError, ValueError):
            return None
        hit = {"run": run, "method": r.method, "test_rmse_mm": r.test_rmse_mm, "before_rmse_mm": r.before_rmse_mm,
               "threshold_mm": r.other_keys.get("acceptance", {}).get("threshold_mm")
               if isinstance(r.other_keys.get("acceptance"), Mapping) else None}
        _SUMMARY_CACHE[key] = hit
    return hit


def archive_rows(root: str | Path | None = None) -> list[dict[str, Any]]:
    """One row per session: id, status, created, operator, robot, data, runs, best test RMSE, acceptance."""
    rows = []
    for e in session_choices(root):
        row: dict[str, Any] = {"id": e["id"], "status": e.get("status"), "created": e.get("created"),
                               "operator": e.get("operator"), "robot": e.get("robot"), "data": None, "runs": "",
                               "best test RMSE (mm)": None, "acceptance": "—", "error": e.get("error")}
        if e.get("error"):
            rows.append(row)
            continue
        session = store.Session(e["id"], Path(e["path"]))
        try:
            state = load_state(session)
        except (OSError, ValueError) as exc:
            row["error"] = str(exc)
            rows.append(row)
            continue
        row["data"] = f"upload {state.upload_file}" if state.source == "upload" and state.upload_file else \
            f"{e.get('n_samples') or 0} captured samples"
        sums = [s for s in (_run_summary(session, r) for r in e.get("runs", [])) if s is not None]
        row["runs"] = ", ".join(str(s["run"]) for s in sums)
        scored = [s for s in sums if s["test_rmse_mm"] is not None]
        if scored:
            best = min(scored, key=lambda s: float(s["test_rmse_mm"]))
            thr = graded_threshold({"acceptance": {"threshold_mm": best["threshold_mm"]}}, state.threshold_mm)
            ok, _ = rpt.acceptance(float(best["test_rmse_mm"]), thr)
            row["best test RMSE (mm)"] = round(float(best["test_rmse_mm"]), 4)
            row["acceptance"] = "PASS" if ok else "FAIL"
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------------------------------- demo


def ensure_demo_session(root: str | Path | None = None, n_per_plane: int = 40) -> store.Session:
    """A session with samples captured on the simulated rig (seed 0), planes confirmed: the wizard can go
    straight to selection and calibration. Idempotent: a demo interrupted while being written is completed
    (pose ids), a complete one is left as it is."""
    from robocal.sim import make_rig

    rig = make_rig(0)
    try:
        session = store.open_session(DEMO_ID, root)
    except FileNotFoundError:
        planes = tuple(PlaneSpec(p.label, p.tilt_deg) for p in rig.planes)
        state = WizardState(operator="demo", robot=rig.nominal.to_dict(), source="sim", planes_confirmed=True,
                            planes=planes)
        try:
            session = store.create_session(root, session_id=DEMO_ID, operator=state.operator, robot=rig.nominal,
                                           planes=[p.to_dict() for p in planes], notes="simulated demo data (seed 0)")
        except FileExistsError:  # created concurrently
            session = store.open_session(DEMO_ID, root)
        else:
            store.update_manifest(session, wizard=state.wizard_dict())
    status = store.read_manifest(session)["status"]
    if status not in ("new", "capturing"):
        return session
    done = store.done_pose_ids(session)
    ds, _ = rig.dataset(n_per_plane, seed=1)
    t0 = 1_700_000_000.0
    for i in range(len(ds)):
        pid = f"demo-{i + 1:04d}"
        if pid not in done:
            store.append_sample(session, ds.q_deg[i], float(ds.L_mm[i]), float(ds.D_mm[i]), str(ds.plane[i]),
                                timestamp=t0 + i, source="simulated rig (seed 0)", pose_id=pid)
    store.mark_captured(session)
    return session


def glitch_table(glitches: Sequence[Mapping[str, Any] | DataIssueRecord]) -> pd.DataFrame:
    """The gross reading errors after the fit (``data_issues`` entries of kind glitch): where, plane, cable error,
    how far off, the pose — :func:`robocal.report.glitch_table`."""
    issues = [g if isinstance(g, DataIssueRecord) else DataIssueRecord.from_json(g, f"data_issues[{i}]")
              for i, g in enumerate(glitches)]
    return table_frame(rpt.glitch_table(issues))


# ------------------------------------------------------------------------------------------ results page
def line_map(ds: Dataset) -> dict[tuple[str, int], int]:
    """(sheet, 1-based data row) → the line the user's spreadsheet or editor shows (header counted)."""
    return {(str(s), int(r)): int(n) for s, r, n in zip(ds.sheet.tolist(), ds.row.tolist(), ds.line.tolist(),
                                                        strict=True)}


def with_lines(issues: Sequence[Mapping[str, Any]], lines: Mapping[tuple[str, int], int]) -> list[dict[str, Any]]:
    """``data_issues`` entries with ``line`` filled in from the session's data where the result has none (the
    fit-time glitches carry only the data row)."""
    out = []
    for i in issues:
        d = dict(i)
        if d.get("line") is None and int(d.get("row") or 0) > 0:
            n = lines.get((str(d.get("sheet") or ""), int(d["row"])))
            if n is not None:
                d["line"] = n
        out.append(d)
    return out


def fit_glitches(result: Mapping[str, Any], lines: Mapping[tuple[str, int], int]) -> list[DataIssueRecord]:
    """The gross reading errors found after the fit (kind glitch with a part), with the file's lines."""
    raw = [i for i in result.get("data_issues") or [] if i.get("kind") == "glitch" and i.get("part") is not None]
    return [DataIssueRecord.from_json(d, f"data_issues[{k}]") for k, d in enumerate(with_lines(raw, lines))]


def import_issues(result: Mapping[str, Any], lines: Mapping[tuple[str, int], int]) -> list[DataIssueRecord]:
    """What import and plane screening found (every issue but the fit-time glitches), with the file's lines."""
    raw = [i for i in result.get("data_issues") or [] if not (i.get("kind") == "glitch" and i.get("part") is not None)]
    return [DataIssueRecord.from_json(d, f"data_issues[{k}]") for k, d in enumerate(with_lines(raw, lines))]


def remeasure_poses(glitches: Sequence[DataIssueRecord]) -> list[Any]:
    """The poses of fit-time glitches as poses to capture again (drivers' Pose; ids ``remeasure-<plane>-<line>``)."""
    from drivers import Pose

    out = []
    for g in glitches:
        if g.q_deg is None or not g.plane:
            continue
        at = g.line if g.line is not None else g.row
        pid = re.sub(r"[^A-Za-z0-9_.-]", "_", f"remeasure-{g.plane}-{g.sheet + '-' if g.sheet else ''}{at}")
        out.append(Pose(pid, str(g.plane), tuple(float(v) for v in g.q_deg)))
    return out


@dataclass(frozen=True)
class SelectionCost:
    """An MCS run next to the same method on all samples: the cable RMSE of both (mm) on the same held-out samples
    — those neither run flags as a gross reading error (each run's ``metrics.test`` leaves out the glitches *it*
    flags, so those two numbers would not compare; ``test_all`` keeps the glitches, which then decide it) — and the
    difference."""

    reference_run: str
    n_selected: int
    n_all: int
    n_test: int
    selected_mm: float
    all_mm: float

    @property
    def cost_mm(self) -> float:
        """> 0: the selection cost accuracy; < 0: it gained."""
        return self.selected_mm - self.all_mm

    def sentence(self) -> str:
        head = (f"With all {self.n_all} training samples (run {self.reference_run}) the error on the {self.n_test} "
                f"held-out samples that neither run flags as a gross error is {self.all_mm:.3f} mm; with the "
                f"{self.n_selected} selected poses it is {self.selected_mm:.3f} mm")
        if abs(self.cost_mm) < 0.0005:
            return head + ": the selection cost nothing here."
        if self.cost_mm > 0:
            return head + f": the selection cost {self.cost_mm:.3f} mm here."
        return head + f": the selection gained {-self.cost_mm:.3f} mm here."


def selection_cost(session: store.Session, result: Mapping[str, Any]) -> SelectionCost | None:
    """For an MCS run with an all-samples reference run (``all_samples_run``): the comparison; else None."""
    ref = result.get("all_samples_run")
    if not isinstance(ref, str) or ref not in store.list_runs(session):
        return None
    try:
        other = typed_result(store.load_result(session, ref), ref)
    except (OSError, ValueError):
        return None
    mine = typed_result(result)

    def held_out(r: CalibrationResult) -> dict[tuple[str, int], float]:
        if r.residuals.evaluated_on != "test" or len(r.test_rows) != len(r.residuals.after_mm):
            return {}
        return {(t.sheet or "", t.row): float(v) for t, v in zip(r.test_rows, r.residuals.after_mm, strict=True)
                if v is not None and np.isfinite(v)}

    a, b = held_out(mine), held_out(other)
    common = sorted(set(a) & set(b))
    if not common:
        return None
    rms_a = float(np.sqrt(np.mean([a[k] ** 2 for k in common])))
    rms_b = float(np.sqrt(np.mean([b[k] ** 2 for k in common])))
    return SelectionCost(ref, mine.n_train, other.n_train, len(common), rms_a, rms_b)


def run_label(session: store.Session, run: str) -> str:
    """``ampc-mcs-2 · AMPC (M8) · kinematics corrected`` for the run picker (the name alone if unreadable)."""
    try:
        r = typed_result(store.load_result(session, run), run)
    except (OSError, ValueError):
        return f"{run} · damaged"
    return f"{run} · {rpt.method_label(r.method)} · {rpt.outcome(r).label}"


def markdown_table(table: Table) -> str:
    """A renderer table as a markdown table (long sentences wrap; a dataframe would cut them off)."""
    def cell(v: str) -> str:
        return md_escape(v).replace("\n", " ")

    head = "| " + " | ".join(cell(h) for h in table.headers) + " |"
    rule = "|" + "|".join(" ---: " if c.numeric else " --- " for c in table.columns) + "|"
    return "\n".join([head, rule, *("| " + " | ".join(cell(v) for v in row) + " |" for row in table.rows)])
