"""Glue between the calibration pipeline and the session archive (used by the CLI and the app)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from robocal.data import Dataset
from robocal.kinematics import RobotModel

from . import store
from .recorder import Recorder, get_recorder


def import_samples(session: store.Session, ds: Dataset, source: str) -> int:
    """Append the rows of ``ds`` that the session does not have yet (keyed by source sheet and row, so an
    import run twice adds nothing); one write and one fsync. Returns the number added."""
    keys = [f"{s}:{int(r)}" if s else str(int(r)) for s, r in zip(ds.sheet, ds.row, strict=True)]
    done = store.existing_keys(session, "pose_id")
    todo = np.array([k not in done for k in keys], dtype=bool)
    if not todo.any():
        return 0
    sub = ds.subset(np.flatnonzero(todo))
    store.append_samples(session, sub.q_deg, sub.L_mm, sub.D_mm, sub.plane, source=source,
                         pose_id=[k for k, t in zip(keys, todo, strict=True) if t])
    return int(todo.sum())


def open_for_calibration(session_dir: Path, robot: RobotModel, ds: Dataset) -> tuple[store.Session, Recorder]:
    """Open (or create) the session at ``session_dir``, store the data's samples in it, and start its recorder."""
    session = store.session_at(session_dir, create=True, robot=robot)
    import_samples(session, ds, source=ds.source or "import")
    rec = get_recorder(session)  # replays the stored samples, so the recording holds every one
    return session, rec


def save_calibration(session: store.Session, rec: Recorder | None, run: str, result: dict[str, Any]) -> Path:
    """Store ``results/<run>.json`` and log the run's result to the recording."""
    path = store.save_result(session, run, result)
    # the fitted set-up becomes the session's planes and anchors (shown in 3D on later opens)
    store.update_manifest(session, planes=result.get("planes", []), anchors=result.get("anchors", []))
    if rec is not None and rec.enabled:
        try:
            rec.log_setup(None, result.get("planes", []), result.get("anchors", []))
            rec.log_result(run, result)
            rec.flush()
        except Exception as exc:  # noqa: BLE001 - logging never breaks a calibration
            warnings.warn(f"rerun recorder: {exc}", stacklevel=2)
    return path
