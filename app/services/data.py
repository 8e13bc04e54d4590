"""The session's data: uploads parsed as data only, the in-process cache, sample and issue tables, the plane check."""

from __future__ import annotations

import re
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import sessions as store
from robocal.data import DataIssue, Dataset
from robocal.io import DataFormatError, load_dataset_bytes
from robocal.kinematics import RobotModel, fk_jacobian
from robocal.problem import fit_plane_svd

from ..state import (
    PlaneSpec,
    Progress,
    WizardState,
    planes_problems,
)
from .session import ReadOnlyError, load_state, save_fields

UPLOAD_DIR = "upload"
DATA_EXT = (".csv", ".tsv", ".txt", ".xlsx", ".xlsm")
MAX_UPLOAD_BYTES = 50_000_000
SAMPLE_TABLE_COLUMNS = ("key", "sheet", "row", "plane", "q1", "q2", "q3", "q4", "q5", "q6", "L", "D")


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
