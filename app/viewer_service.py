"""The Rerun web viewer for the archive step: rebuild a session's recording.rrd, serve it on 127.0.0.1
(``$ROBOCAL_VIEWER_BIND`` and fixed ports in Docker: see :mod:`sessions.viewer`).

One viewer process per app process (opening another session stops the previous one); it is stopped at exit.
Uploaded data sets are not in samples.csv, so their samples are logged on top of the store's replay.
"""

from __future__ import annotations

import atexit
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import sessions as store
from robocal.data import Dataset

from .services import LoadedData

_LOCK = threading.Lock()
_CURRENT: dict[str, Any] = {}


def recorder_indices(ds: Dataset) -> np.ndarray:
    """Sample index per row on the recording's ``sample`` timeline: data row − 1 (position for workbooks)."""
    if ds.sheet.astype(bool).any():
        return np.arange(len(ds), dtype=np.int64)
    return np.asarray(ds.row, dtype=np.int64) - 1


def build_recording(session: store.Session, loaded: LoadedData | None = None, uploaded: bool = False) -> Path:
    """Rewrite ``recording.rrd`` from the session files (plus an uploaded data set); returns its path."""
    from sessions.recorder import Recorder

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = Recorder(session, replay=True)
    try:
        if not rec.enabled:
            why = "; ".join(str(w.message) for w in caught) or "unknown reason"
            raise RuntimeError(f"the Rerun recording could not be written: {why}")
        if uploaded and loaded is not None and len(loaded.ds):
            rec.log_samples(loaded.ds, indices=recorder_indices(loaded.ds))
            sel = store.load_selection(session)
            if sel and isinstance(sel.get("indices"), list):
                rec.log_selection(sel["indices"], sel.get("k"), sel.get("values"))
            for run in store.list_runs(session):
                try:
                    rec.log_result(run, store.load_result(session, run))
                except (OSError, ValueError):
                    continue
    finally:
        rec.close()
    return session.recording_path


def open_viewer(session: store.Session, loaded: LoadedData | None = None, uploaded: bool = False) -> str:
    """Rebuild the recording and (re)start the local web viewer on it; returns the URL to embed."""
    from sessions.viewer import start_viewer

    rrd = build_recording(session, loaded, uploaded)
    with _LOCK:
        stop_viewer()
        proc, url = start_viewer(rrd)
        _CURRENT.update(proc=proc, url=url, session=session.id)
    return str(url)


def current() -> tuple[str, str] | None:
    """(session id, url) of the running viewer, if any."""
    proc = _CURRENT.get("proc")
    if proc is None or proc.poll() is not None:
        return None
    return str(_CURRENT["session"]), str(_CURRENT["url"])


def stop_viewer() -> None:
    from sessions.viewer import stop_viewer as _stop

    proc = _CURRENT.pop("proc", None)
    _CURRENT.clear()
    if proc is not None:
        _stop(proc)


atexit.register(stop_viewer)
