"""The Rerun web viewer for the archive step: rebuild a session's recording.rrd, serve it on 127.0.0.1
(``$ROBOCAL_VIEWER_BIND`` and fixed ports in Docker: see :mod:`sessions.viewer`).

One viewer process per app process (opening another session stops the previous one). The web viewer keeps
about half a core busy while it serves, so it is stopped when nobody looks at it: the archive page that embeds
it calls :func:`touch` every few seconds while it is open in a browser, and a watchdog thread stops the viewer
``IDLE_S`` seconds after the last touch (the tab was closed or the operator left the page); also at exit.
Uploaded data sets are not in samples.csv, so their samples are logged on top of the store's replay.
"""

from __future__ import annotations

import atexit
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import sessions as store
from robocal.data import Dataset

from .services import LoadedData

_LOCK = threading.Lock()
_CURRENT: dict[str, Any] = {}
IDLE_S = 60.0  # stop the viewer this long after the page showing it stopped touching it
TOUCH_EVERY_S = 10.0  # how often the archive page touches a shown viewer
_WATCH_EVERY_S = 2.0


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
        _stop_locked()
        proc, url = start_viewer(rrd)
        _CURRENT.update(proc=proc, url=url, session=session.id, touched=time.monotonic())
        _ensure_watchdog()
    return str(url)


def current() -> tuple[str, str] | None:
    """(session id, url) of the running viewer, if any."""
    with _LOCK:
        proc = _CURRENT.get("proc")
        if proc is None or proc.poll() is not None:
            return None
        return str(_CURRENT["session"]), str(_CURRENT["url"])


def touch() -> bool:
    """The page showing the viewer is still open; False when no viewer is running (stopped while idle)."""
    with _LOCK:
        proc = _CURRENT.get("proc")
        if proc is None or proc.poll() is not None:
            return False
        _CURRENT["touched"] = time.monotonic()
        return True


def stop_if_idle(idle_s: float = IDLE_S, now: float | None = None) -> bool:
    """Stop the viewer when it was not touched for ``idle_s`` seconds; True when it was stopped."""
    with _LOCK:
        if _CURRENT.get("proc") is None:
            return False
        t = time.monotonic() if now is None else now
        if t - float(_CURRENT.get("touched", t)) < idle_s:
            return False
        _stop_locked()
        return True


def _watch() -> None:
    while True:
        time.sleep(_WATCH_EVERY_S)
        stop_if_idle()
        with _LOCK:
            if _CURRENT.get("proc") is None:
                _WATCHDOG.clear()
                return


_WATCHDOG: list[threading.Thread] = []


def _ensure_watchdog() -> None:
    """Start the idle watchdog (caller holds _LOCK); it ends once no viewer runs."""
    if _WATCHDOG and _WATCHDOG[0].is_alive():
        return
    _WATCHDOG.clear()
    t = threading.Thread(target=_watch, name="robocal-viewer-idle", daemon=True)
    _WATCHDOG.append(t)
    t.start()


def _stop_locked() -> None:
    from sessions.viewer import stop_viewer as _stop

    proc = _CURRENT.pop("proc", None)
    _CURRENT.clear()
    if proc is not None:
        _stop(proc)


def stop_viewer() -> None:
    """Stop the running viewer (if any)."""
    with _LOCK:
        _stop_locked()


atexit.register(stop_viewer)
