"""A calibration run in a session (``robocal calibrate --session-dir``): store the data file's samples, record
the run, save its result with the exact samples it used.

Sample identity: an imported row is ``pose_id`` = its sheet and data row (``"12"``, ``"P2:12"``), or the file's
own ``pose_id`` column (a session's samples.csv calibrated back into it); its content is q1..q6, L, D and plane
exactly as stored. Importing a file into a session is accepted only when it is the same measurement as what the
session holds — every row that already has a sample there has the same content (a file re-run, one with rows
excluded or added at the end) — so samples of two different files are never mixed, and a file's rows never
silently stand for another file's. Otherwise the import is refused before anything is written, with the message
``this session holds samples of good.csv: start a new session or add these as a new recording``.

Every result saved here gets a ``samples`` key: the source file, a SHA-256 of the samples it was computed on,
their count and their pose_ids in the session, so a result always says which samples it used.
"""

from __future__ import annotations

import hashlib
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robocal.data import Dataset
from robocal.kinematics import RobotModel

from . import store
from .recorder import Recorder, record_later, try_recorder
from .samples import BASE_COLUMNS, append_locked, batch_rows, read_samples_table

IMPORT_SOURCE = "import"


@dataclass(frozen=True)
class SampleRef:
    """Which samples of a session a calibration used: the data file (``source``), the SHA-256 of their content
    (q, L, D, plane in file order, see :func:`samples_sha256`), and their (N,) ``pose_ids`` in the session."""

    source: str
    sha256: str
    pose_ids: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "sha256": self.sha256, "n": len(self.pose_ids),
                "pose_ids": list(self.pose_ids)}  # fmt: skip


@dataclass(frozen=True)
class CalibrationSession(store.Session):
    """A session opened for one calibration run: the store handle plus the samples the run calibrates."""

    samples: SampleRef | None = field(default=None, compare=False)
    record_later: bool = field(default=False, compare=False)


def samples_sha256(ds: Dataset) -> str:
    """SHA-256 (hex) of the samples' content: q (N,6) deg, L, D (N,) mm as float64 and the plane labels."""
    h = hashlib.sha256()
    for arr in (ds.q_deg, ds.L_mm, ds.D_mm):
        h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    h.update("\x1f".join(ds.plane.astype(str).tolist()).encode("utf-8"))
    return h.hexdigest()


def sample_keys(ds: Dataset) -> list[str]:
    """The session pose_id of each row of ``ds``: its own ``pose_id`` column if complete, else sheet:row."""
    own = ds.extra.get("pose_id")
    if own is not None:
        ids = [str(v) for v in np.asarray(own).tolist()]
        if all(ids) and len(set(ids)) == len(ids):
            return ids
    return [f"{s}:{int(r)}" if s else str(int(r)) for s, r in zip(ds.sheet, ds.row, strict=True)]


_IMPORT_KEY = re.compile(r"(?:.+:)?[0-9]+")


def _held(pose_ids: list[str], sources: list[str]) -> str:
    """What the session holds, for the refusal message: "samples of good.csv" / "samples captured with rig"."""
    imported = [s for p, s in zip(pose_ids, sources, strict=True) if _IMPORT_KEY.fullmatch(p)]
    captured = [s for p, s in zip(pose_ids, sources, strict=True) if not _IMPORT_KEY.fullmatch(p)]
    parts = []
    for what, names in (("samples of", imported), ("samples captured with", captured)):
        uniq = [n for n in dict.fromkeys(names) if n] or (["another recording"] if names else [])
        if uniq:
            parts.append(f"{what} {', '.join(uniq[:3])}" + (f" and {len(uniq) - 3} more" if len(uniq) > 3 else ""))
    return " and ".join(parts) or "samples of another recording"


def import_samples(session: store.Session, ds: Dataset, source: str) -> int:
    """Store the rows of ``ds`` that the session does not have yet (one write, one fsync; see the module doc for
    the identity rule). Returns the number added; ValueError, with nothing written, when the session holds
    samples of another measurement."""
    keys = sample_keys(ds)
    rows = batch_rows(ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, source=source, pose_id=keys)
    with store.session_lock(session):
        table = read_samples_table(session)
        stored_ids = table.columns.get("pose_id", np.zeros(0, dtype=object)).tolist()
        position = {pid: i for i, pid in enumerate(stored_ids) if pid}
        overlap = [j for j, k in enumerate(keys) if k in position]
        differs = [j for j in overlap if any(table.columns[c][position[keys[j]]] != rows[j][c] for c in BASE_COLUMNS)]
        if len(table) and (differs or not overlap):
            sources = table.columns.get("source", np.full(len(table), "", dtype=object)).tolist()
            held = _held([str(p) for p in stored_ids], [str(s) for s in sources])
            where = ""
            if differs:
                j = differs[0]
                where = f" (row {keys[j]} of {source} differs from the stored sample {keys[j]})"
            raise ValueError(
                f"session {session.id!r}: this session holds {held}{where}: start a new session or add these as a "
                "new recording"
            )
        todo = [r for r, k in zip(rows, keys, strict=True) if k not in position]
        if todo:
            append_locked(session, todo)
    return len(todo)


def open_for_calibration(
    session_dir: Path, robot: RobotModel, ds: Dataset
) -> tuple[CalibrationSession, Recorder | None]:
    """Open (or create) the session at ``session_dir``, store the data's samples in it, and start its recorder.

    The recorder is None when another process is recording this session right now; the run is then recorded
    after its result is saved (:func:`save_calibration`).
    """
    session = store.session_at(session_dir, create=True, robot=robot)
    source = ds.source or IMPORT_SOURCE
    import_samples(session, ds, source=source)
    ref = SampleRef(source, samples_sha256(ds), tuple(sample_keys(ds)))
    rec = try_recorder(session)  # replays the stored samples, so the recording holds every one
    return CalibrationSession(session.id, session.path, samples=ref, record_later=rec is None), rec


def save_calibration(session: store.Session, rec: Recorder | None, run: str, result: Mapping[str, Any]) -> Path:
    """Store ``results/<run>.json`` (with ``samples``: which samples it used) and log the run to the recording —
    live, or afterwards when another process held the recorder."""
    ref = session.samples if isinstance(session, CalibrationSession) else None
    saved = dict(result)
    if ref is not None:
        saved["samples"] = ref.to_dict()
    path = store.save_result(session, run, saved)
    # the fitted set-up becomes the session's planes and anchors (shown in 3D on later opens)
    store.update_manifest(session, planes=result.get("planes", []), anchors=result.get("anchors", []))
    if rec is not None and rec.enabled:
        try:
            rec.log_setup(None, result.get("planes", []), result.get("anchors", []))
            rec.log_result(run, saved)
            rec.flush()
        except Exception as exc:  # noqa: BLE001 - logging never breaks a calibration
            warnings.warn(f"rerun recorder: {exc}", stacklevel=2)
    elif isinstance(session, CalibrationSession) and session.record_later:
        record_later(store.Session(session.id, session.path))
    return path
