"""A Rerun recording of a calibration session (``recording.rrd`` in the session folder).

One ``rr.RecordingStream`` per session (never the global stream), application id ``robocal``, recording id =
session id, with a file sink and optionally a live gRPC server sink bound to 127.0.0.1. Entity paths are listed
in docs/rerun-entities.md. Every public method swallows its own errors (a :class:`RecorderWarning` is issued):
recording must never break a capture or a calibration.

Re-opening a session rebuilds ``recording.rrd`` from the session files (manifest, samples.csv, selection.json,
results/*.json) — the files are the source of truth; the previous recording is kept as ``recording.prev.rrd``
until the new recorder closes cleanly (recorders still open at exit are closed then; the export leaves a
``recording.prev.rrd`` of a killed process out).

One recorder per session at a time (``.recording.lock``): a file sink cannot be shared by two processes. A run
that finds the session being recorded by another process (e.g. four ``robocal calibrate --session-dir`` at once)
calibrates without live logging and, once its result is saved, :func:`record_later` waits for the other
recorder to close and rebuilds the recording from the files, so every saved run ends up in it (history
included). If that wait times out, :func:`recording_stale` makes ``robocal sessions view`` rebuild it.

Longer than ~500 lines for a reason: one class whose methods share one ``RecordingStream`` and the state logged
so far (TCPs per sample, plane colours, runs); the pure parts live in :mod:`sessions.recording_layout` (geometry,
blueprint) and :mod:`sessions.report_md` (markdown rendering).
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import functools
import os
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np

from robocal.data import Dataset
from robocal.kinematics import RobotModel, fk, frames
from robocal.result import CalibrationResult, RecordError
from robocal.solvers.base import IterationRecord

from . import store
from .recording_layout import (
    CONTACT_RADIUS_MM,
    NOT_EVALUATED,
    PALETTE,
    PLANE_HALF_SIZE_MM,
    RESIDUAL_MID,
    RESIDUAL_NEG,
    RESIDUAL_POS,
    SELECTED_RADIUS_MM,
    TCP_RADIUS_MM,
    blueprint,
    contact_points,
    palette_color,
    place_plane,
    plane_caption,
    plane_patch,
    residual_colors,
)
from .report_md import dh_markdown, report_markdown, session_markdown
from .store import Session

try:
    import rerun as rr
except ImportError:  # pragma: no cover - rerun-sdk is a dependency
    rr = None  # type: ignore[assignment]

__all__ = [
    "APPLICATION_ID", "PALETTE", "PLANE_HALF_SIZE_MM", "SELECTED_RADIUS_MM", "TCP_RADIUS_MM", "Recorder",
    "RecorderWarning", "dh_markdown", "get_recorder", "plane_patch", "rebuild_recording", "report_markdown",
    "try_recorder",
]  # fmt: skip

APPLICATION_ID = "robocal"
# the viewer's series name of a block_rms key that is not a block name
RMS_WORDS = {"cable_kept": "cable without gross errors"}
RECORD_WAIT_S = 120.0  # how long a run that could not record live waits for the session's recorder to close
F = TypeVar("F", bound=Callable[..., Any])


class RecorderWarning(UserWarning):
    """A Rerun logging call failed; the calibration goes on."""


def _safe(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(self: Recorder, *args: Any, **kwargs: Any) -> Any:
        if not self.enabled:
            return None
        try:
            with self._mutex:
                return fn(self, *args, **kwargs)
        except Exception as exc:
            self.errors += 1
            warnings.warn(
                f"rerun recorder: {fn.__name__} failed: {type(exc).__name__}: {exc}", RecorderWarning, stacklevel=2
            )
            return None

    return wrapper  # type: ignore[return-value]


def _part(name: Any) -> str:
    """One entity-path part for an arbitrary label (plane, block, key)."""
    s = str(name)
    return rr.escape_entity_path_part(s) if rr is not None else s


class Recorder:
    """Log a session to ``recording.rrd`` (and optionally to a live viewer).

    ``Recorder(session)`` rebuilds the recording from the session files when ``replay`` (default) — so a
    resumed session's recording holds everything. ``live=True`` adds a gRPC server sink on 127.0.0.1
    (``live_port`` or a free port; URL in ``live_url``, open it with ``viewer.start_viewer(rec.live_url)``);
    ``connect`` streams to an already running viewer/proxy URL. ``path`` records without a session.
    A second recorder on the same session (another process, tab or instance) is disabled with a warning.
    Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        session: Session | None = None,
        live: bool = False,
        *,
        path: str | Path | None = None,
        replay: bool = True,
        live_port: int | None = None,
        connect: str | None = None,
        wait: float = 0.0,
        warn_busy: bool = True,
    ) -> None:
        self.session = session
        self.enabled = False
        self.busy = False  # another recorder holds the session's recording
        self.errors = 0
        self.live_url: str | None = None
        self.path: Path | None = None
        self._mutex = threading.RLock()
        self._rec: Any = None
        self._lock_fd: int | None = None
        self._prev: Path | None = None
        self._robot: RobotModel | None = None
        self._planes: list[dict[str, Any]] = []
        self._anchors: list[dict[str, Any]] = []
        self._plane_color: dict[str, tuple[int, int, int]] = {}
        self._tcp = np.full((0, 3), np.nan)  # (M,3) TCP of sample index i, NaN if not logged
        self._contact = np.full((0, 3), np.nan)  # (M,3) dial contact point (TCP − D·z_tool), NaN if unknown
        self._q = np.full((0, 6), np.nan)  # (M,6) joint angles deg of sample index i
        self._D = np.full(0, np.nan)  # (M,) dial reading mm
        self._plane_of = np.full(0, "", dtype=object)  # (M,) plane label of sample index i
        self._index_of: dict[str, int] = {}  # sample key ("12", "HSR-P1:12" or its pose_id) → sample index
        self._runs: list[str] = []
        self._iterations: dict[str, int] = {}
        self._styled: set[str] = set()  # series whose display name was logged
        try:
            self._open(live, path, live_port, connect, wait)
            self.enabled = True
            if session is not None and replay:
                self.replay()
        except Exception as exc:
            self.enabled = False
            if self._rec is not None:
                with contextlib.suppress(Exception):
                    self._rec.disconnect()
                self._rec = None
            if self._prev is not None and self.path is not None:  # put the previous recording back
                with contextlib.suppress(OSError):
                    os.replace(self._prev, self.path)
                self._prev = None
            self._release()
            if not (self.busy and not warn_busy):
                warnings.warn(f"rerun recorder disabled: {type(exc).__name__}: {exc}", RecorderWarning, stacklevel=2)

    # ------------------------------------------------------------------------------------------ lifecycle

    def _open(
        self, live: bool, path: str | Path | None, live_port: int | None, connect: str | None, wait: float
    ) -> None:
        if rr is None:
            raise RuntimeError("rerun-sdk is not installed")
        if self.session is not None:
            self.path = self.session.recording_path
            lock_path = self.session.path / ".recording.lock"
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            deadline = time.monotonic() + wait
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        os.close(fd)
                        self.busy = True
                        raise RuntimeError(
                            f"session {self.session.id!r} is already being recorded by another recorder"
                        ) from None
                    time.sleep(0.05)
            self._lock_fd = fd
            recording_id = self.session.id
        elif path is not None:
            self.path = Path(path)
            recording_id = self.path.stem
        else:
            raise ValueError("Recorder needs a session or a path")
        prev = self.path.with_name(self.path.stem + ".prev.rrd")
        if self.path.exists():
            os.replace(self.path, prev)
            self._prev = prev
        elif prev.exists():  # left by a recorder that was killed: removed when this one closes cleanly
            self._prev = prev
        rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=recording_id, make_default=False, make_thread_default=False
        )
        sinks: list[Any] = [rr.FileSink(str(self.path))]
        if live:
            from .viewer import free_port, port_is_free

            port = live_port if live_port is not None else free_port("127.0.0.1")
            if port_is_free("127.0.0.1", port):
                sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
                self.live_url = f"rerun+http://127.0.0.1:{port}/proxy"
            else:  # recording to the file matters more than the live view
                warnings.warn(
                    f"rerun recorder: port {port} is in use; no live viewer sink", RecorderWarning, stacklevel=3
                )
        if connect is not None:
            sinks.append(rr.GrpcSink(connect))
        rec.set_sinks(*sinks)
        self._rec = rec
        rec.send_recording_name(recording_id)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name, label in (("samples/L", "L (mm)"), ("samples/D", "D (mm)")):
            rec.log(name, rr.SeriesPoints(names=label, marker_sizes=2.0), static=True)
        self._send_blueprint()

    def _release(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
            self._lock_fd = None

    def close(self) -> None:
        """Flush and disconnect (writes the .rrd footer); idempotent. Later calls are no-ops."""
        with self._mutex:
            if self._rec is not None:
                ok = True
                for step in ("flush", "disconnect"):
                    try:
                        if step == "flush":
                            self._rec.flush(timeout_sec=30.0)
                        else:
                            self._rec.disconnect()
                    except Exception as exc:
                        ok = False
                        warnings.warn(f"rerun recorder: {step} failed on close: {exc}", RecorderWarning, stacklevel=2)
                if ok and self._prev is not None:
                    with contextlib.suppress(OSError):
                        os.unlink(self._prev)
                self._rec = None
            self.enabled = False
            self._release()
            if self.session is not None and _REGISTRY.get(str(self.session.path)) is self:
                _REGISTRY.pop(str(self.session.path), None)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @_safe
    def flush(self) -> None:
        """Push buffered data to the sinks (blocks until written)."""
        self._rec.flush(timeout_sec=30.0)

    # ------------------------------------------------------------------------------------------- blueprint

    def blueprint(self) -> Any:
        """The layout for the runs logged so far (see :func:`sessions.recording_layout.blueprint`)."""
        return blueprint(self._runs)

    def _send_blueprint(self) -> None:
        self._rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)

    def _ensure_run(self, run: str) -> str:
        store.validate_id(run, "run name")
        if run not in self._runs:
            self._runs.append(run)
            for kind in ("cost", "step"):
                self._rec.log(f"runs/{run}/{kind}", rr.SeriesLines(names=f"{run}: {kind}"), static=True)
            self._send_blueprint()
        return run

    # ------------------------------------------------------------------------------------------------ setup

    def _color_for(self, plane: str) -> tuple[int, int, int]:
        if plane not in self._plane_color:
            self._plane_color[plane] = palette_color(len(self._plane_color))
        return self._plane_color[plane]

    def _anchor_for(self, plane: str) -> np.ndarray | None:
        for a in self._anchors:
            planes = a.get("planes")
            if isinstance(planes, (list, tuple)) and plane in planes:
                return np.asarray(a["position_mm"], dtype=float).reshape(3)
        if len(self._anchors) == 1:
            return np.asarray(self._anchors[0]["position_mm"], dtype=float).reshape(3)
        return None

    def _log_skeleton(self, entity: str, robot: RobotModel, color: tuple[int, int, int]) -> None:
        pts = frames(robot, robot.home_deg)[0, :, :3, 3]
        self._rec.log(entity, rr.LineStrips3D([pts], colors=[color], radii=6.0, labels=[robot.name]), static=True)
        self._rec.log(f"{entity}/joints", rr.Points3D(pts, colors=[color], radii=10.0), static=True)

    def _plane_points(self, label: str, contact: np.ndarray | None = None) -> np.ndarray:
        """The dial contact points (M,3) of plane ``label`` (default: nominal model; else the given (S,3) table)
        — or its TCPs where the contact points are unknown (no robot model)."""
        src = self._contact if contact is None else contact
        mine = self._plane_of[: len(src)] == label
        pts = src[mine & np.all(np.isfinite(src), axis=1)]
        if not len(pts) and contact is None:
            pts = self._tcp[mine & np.all(np.isfinite(self._tcp), axis=1)]
        return np.asarray(pts)

    def _log_patch(self, entity: str, plane: Mapping[str, Any], pts: np.ndarray, caption: str, label: str) -> None:
        corners = plane_patch(plane, pts if len(pts) else None, center_hint=self._anchor_for(label))
        r, g, b = self._color_for(label)
        self._rec.log(
            entity,
            rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]], albedo_factor=[r, g, b, 70]),
            rr.LineStrips3D([np.vstack([corners, corners[:1]])], colors=[(r, g, b)], radii=1.5, labels=[caption]),
            static=True,
        )

    def _log_planes(self, prefix: str = "world/planes") -> None:
        """The set-up planes, each through its dial contact points: a fitted plane (known offset) as it is, one
        given by its orientation only through the centroid of its points, labelled as not yet fitted."""
        lines = []
        for i, p in enumerate(self._planes):
            label = str(p.get("label", f"plane{i + 1}"))
            pts = self._plane_points(label)
            placed, fitted = place_plane(p, pts)
            self._log_patch(f"{prefix}/{_part(label)}", placed, pts, plane_caption(label, fitted), label)
            lines.append(f"- {plane_caption(label, fitted)}: colour rgb{self._color_for(label)}")
        head = ("**Points coloured by plane** (no calibration run yet). Large points: the TCP; small points: where "
                "the dial touched the plate (TCP − D along the tool axis), on the plane patches.")
        text = "\n".join([head, "", *lines]) + "\n"
        self._rec.log("session/legend", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    @_safe
    def log_setup(
        self,
        robot: RobotModel | None,
        planes: Sequence[Mapping[str, Any]] | None = None,
        anchors: Sequence[Mapping[str, Any]] | None = None,
    ) -> None:
        """Nominal robot (home-pose skeleton ``world/robot/nominal``), plane patches ``world/planes/<label>``
        (Mesh3D quads) and anchor points ``world/anchors`` (mm), all static; plus ``session/info`` markdown.
        An argument left as None keeps what was set before (e.g. ``log_setup(None, fitted_planes,
        fitted_anchors)`` after a run keeps the robot)."""
        if robot is not None:
            self._robot = robot
        robot = self._robot
        if planes is not None:
            self._planes = [dict(p) for p in planes]
        if anchors is not None:
            self._anchors = [dict(a) for a in anchors]
        for p in self._planes:
            self._color_for(str(p.get("label", "")))
        if robot is not None:
            self._log_skeleton("world/robot/nominal", robot, (200, 200, 200))
        self._log_planes()
        if self._anchors:
            pos = np.array([np.asarray(a["position_mm"], dtype=float).reshape(3) for a in self._anchors])
            labels = [",".join(map(str, a.get("planes", []))) or f"anchor{i + 1}" for i, a in enumerate(self._anchors)]
            self._rec.log(
                "world/anchors", rr.Points3D(pos, radii=15.0, colors=[(250, 200, 0)], labels=labels), static=True
            )
        self._rec.log(
            "session/info", rr.TextDocument(self._session_md(), media_type=rr.MediaType.MARKDOWN), static=True
        )

    def _session_md(self) -> str:
        manifest: dict[str, Any] = {}
        if self.session is not None:
            with contextlib.suppress(Exception):
                manifest = store.read_manifest(self.session)
        return session_markdown(
            None if self.session is None else self.session.id,
            manifest,
            None if self._robot is None else self._robot.name,
            [p.get("label", "?") for p in self._planes],
        )

    # ---------------------------------------------------------------------------------------------- samples

    def _remember(
        self, idx: np.ndarray, tcp: np.ndarray, contact: np.ndarray, q: np.ndarray, D: np.ndarray, planes: np.ndarray
    ) -> None:
        top = int(idx.max()) + 1 if idx.size else 0
        if top > len(self._tcp):
            size = max(top, 2 * len(self._tcp))

            def grow(a: np.ndarray, fill: Any) -> np.ndarray:
                out = np.full((size, *a.shape[1:]), fill, dtype=a.dtype)
                out[: len(a)] = a
                return out

            self._tcp, self._contact, self._q = (grow(a, np.nan) for a in (self._tcp, self._contact, self._q))
            self._D, self._plane_of = grow(self._D, np.nan), grow(self._plane_of, "")
        self._tcp[idx] = tcp
        self._contact[idx] = contact
        self._q[idx] = q
        self._D[idx] = D
        self._plane_of[idx] = planes.astype(str)

    def _remember_keys(self, ds: Dataset, idx: np.ndarray) -> None:
        """Sample keys of ``ds`` rows (as :func:`sessions.calibration_io.sample_keys` and a result's rows name
        them) → their sample index, to put a result's per-row residuals on the right points."""
        own = ds.extra.get("pose_id")
        keys = [f"{s}:{int(r)}" if s else str(int(r)) for s, r in zip(ds.sheet, ds.row, strict=True)]
        for j, k in enumerate(keys):
            self._index_of[k] = int(idx[j])
        if own is not None:
            for j, k in enumerate(np.asarray(own).tolist()):
                if k:
                    self._index_of[str(k)] = int(idx[j])

    def _send_samples(
        self,
        idx: np.ndarray,
        q: np.ndarray,
        L: np.ndarray,
        D: np.ndarray,
        plane: np.ndarray,
        tcp: np.ndarray | None,
        timestamps: np.ndarray | None,
    ) -> None:
        n = idx.size
        if n == 0:
            return
        with_time = timestamps is not None and bool(np.all(np.isfinite(timestamps)))

        def times(mask: np.ndarray | None = None) -> list[Any]:
            sel = slice(None) if mask is None else mask
            cols = [rr.TimeColumn("sample", sequence=idx[sel])]
            if with_time:
                cols.append(rr.TimeColumn("capture_time", timestamp=np.asarray(timestamps)[sel]))
            return cols

        self._rec.send_columns("samples/L", indexes=times(), columns=rr.Scalars.columns(scalars=L))
        self._rec.send_columns("samples/D", indexes=times(), columns=rr.Scalars.columns(scalars=D))
        T = fk(self._robot, q) if self._robot is not None else None
        if tcp is None and T is not None:
            tcp = T[:, :3, 3]
        if tcp is None:
            return
        tcp = np.asarray(tcp, dtype=float).reshape(n, 3)
        if T is not None:  # the tool axis of the nominal model (also for a TCP given by the caller)
            T = T.copy()
            T[:, :3, 3] = tcp
            contact = contact_points(T, D)
        else:
            contact = np.full((n, 3), np.nan)
        plane = plane.astype(str)
        self._remember(idx, tcp, contact, q, D, plane)
        labels, inverse = np.unique(plane, return_inverse=True)
        palette = np.array([self._color_for(str(lb)) for lb in labels], dtype=np.uint8).reshape(-1, 3)
        colors = palette[inverse]
        self._rec.send_columns(
            "world/tcp",
            indexes=times(),
            columns=rr.Points3D.columns(
                positions=tcp, colors=colors, radii=np.full(n, TCP_RADIUS_MM, dtype=np.float32)
            ),
        )
        if T is not None:
            self._rec.send_columns(
                "world/contact",
                indexes=times(),
                columns=rr.Points3D.columns(
                    positions=contact, colors=colors, radii=np.full(n, CONTACT_RADIUS_MM, dtype=np.float32)
                ),
            )
        anchor_of = [self._anchor_for(str(lb)) for lb in labels]
        has_lbl = np.array([a is not None for a in anchor_of])
        has = has_lbl[inverse]
        if has.any():
            table = np.array([a if a is not None else np.full(3, np.nan) for a in anchor_of]).reshape(-1, 3)
            strips = np.stack([table[inverse[has]], tcp[has]], axis=1)
            self._rec.send_columns(
                "world/cables", indexes=times(has), columns=rr.LineStrips3D.columns(strips=strips, colors=colors[has])
            )
        if self._robot is not None:
            skel = frames(self._robot, q)[:, :, :3, 3]
            self._rec.send_columns(
                "world/robot/pose",
                indexes=times(),
                columns=rr.LineStrips3D.columns(strips=cast(Any, skel), colors=np.tile([[220, 220, 220]], (n, 1))),
            )

    @_safe
    def log_samples(
        self,
        ds: Dataset,
        tcp_mm: np.ndarray | None = None,
        start_index: int = 0,
        *,
        indices: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """All samples of ``ds`` in one batch (``send_columns``) on the ``sample`` timeline (and
        ``capture_time`` when ``ds.extra['timestamp']`` is complete): ``samples/L``, ``samples/D``,
        ``world/tcp`` (TCP (N,3) mm; from ``tcp_mm`` or nominal fk), ``world/cables`` (anchor → TCP),
        ``world/robot/pose``. Sample indices are ``start_index + 0..N-1`` unless ``indices`` is given.
        Plane patches are refitted to the TCP points."""
        n = len(ds)
        idx = (
            np.asarray(indices, dtype=np.int64).reshape(n)
            if indices is not None
            else start_index + np.arange(n, dtype=np.int64)
        )
        ts = ds.extra.get("timestamp")
        ts_arr = np.asarray(ts, dtype=float) if ts is not None else None
        self._send_samples(idx, ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, tcp_mm, ts_arr)
        self._remember_keys(ds, idx)
        if self._planes and n:
            self._log_planes()

    @_safe
    def log_sample(
        self, index: int, q: Any, L: float, D: float, plane: str, tcp: Any = None, timestamp: float | None = None
    ) -> None:
        """One sample during live capture (same entities as :meth:`log_samples`)."""
        ts = None if timestamp is None else np.array([float(timestamp)])
        self._send_samples(
            np.array([int(index)], dtype=np.int64),
            np.asarray(q, dtype=float).reshape(1, 6),
            np.array([float(L)]),
            np.array([float(D)]),
            np.array([str(plane)]),
            None if tcp is None else np.asarray(tcp, dtype=float).reshape(1, 3),
            ts,
        )

    # -------------------------------------------------------------------------------------------- selection

    @_safe
    def log_selection(
        self, indices: Iterable[int], curve_ks: Any = None, curve_values: Any = None, tcp_mm: np.ndarray | None = None
    ) -> None:
        """MCS selection: ``world/selection`` (selected TCP points, static, re-logged each call),
        ``selection/curve`` (index value vs k on the ``k`` timeline), ``selection/summary`` (markdown).
        ``tcp_mm`` (N,3) covers all samples; default: the TCPs already logged."""
        sel = np.asarray(list(indices), dtype=np.int64).reshape(-1)
        src = np.asarray(tcp_mm, dtype=float).reshape(-1, 3) if tcp_mm is not None else self._tcp
        ok = (sel >= 0) & (sel < len(src))
        pts = src[sel[ok]]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        self._rec.log(
            "world/selection", rr.Points3D(pts, radii=SELECTED_RADIUS_MM, colors=[(255, 40, 40)]), static=True
        )
        lines = ["# MCS selection", "", f"- **selected**: {sel.size} samples"]
        if curve_ks is not None and curve_values is not None:
            ks = np.asarray(curve_ks, dtype=np.int64).reshape(-1)
            vals = np.asarray(curve_values, dtype=float).reshape(-1)
            if ks.size != vals.size:
                raise ValueError(f"selection curve: {ks.size} k values but {vals.size} index values")
            self._rec.log("selection/curve", rr.SeriesLines(names="selection index"), static=True)
            self._rec.send_columns(
                "selection/curve", indexes=[rr.TimeColumn("k", sequence=ks)], columns=rr.Scalars.columns(scalars=vals)
            )
            if ks.size:
                lines.append(f"- **curve**: k = {ks.min()}…{ks.max()}, final index {vals[-1]:.6g}")
        shown = ", ".join(map(str, sel[:200].tolist())) + (" …" if sel.size > 200 else "")
        lines += ["", "Sample indices (0-based):", "", shown]
        self._rec.log(
            "selection/summary", rr.TextDocument("\n".join(lines) + "\n", media_type=rr.MediaType.MARKDOWN), static=True
        )

    # ------------------------------------------------------------------------------------------- iterations

    def _send_iterations(self, run: str, recs: Sequence[Mapping[str, Any]]) -> None:
        if not recs:
            return
        nit = np.array([int(r.get("nit", i)) for i, r in enumerate(recs)], dtype=np.int64)
        t = [rr.TimeColumn("iteration", sequence=nit)]

        def col(values: list[Any]) -> np.ndarray:
            return np.array([np.nan if v is None else float(v) for v in values], dtype=float)

        self._rec.send_columns(
            f"runs/{run}/cost", indexes=t, columns=rr.Scalars.columns(scalars=col([r.get("cost") for r in recs]))
        )
        self._rec.send_columns(
            f"runs/{run}/step", indexes=t, columns=rr.Scalars.columns(scalars=col([r.get("step") for r in recs]))
        )
        for group in ("block_rms", "extra"):
            keys: list[str] = []
            for r in recs:
                for k in r.get(group) or {}:
                    if k not in keys:
                        keys.append(k)
            sub = "rms" if group == "block_rms" else "extra"
            for k in keys:
                vals = [(r.get(group) or {}).get(k) for r in recs]
                mask = np.array([v is not None for v in vals])
                if not mask.any():
                    continue
                path = f"runs/{run}/{sub}/{_part(k)}"
                if sub == "rms" and path not in self._styled:
                    self._styled.add(path)
                    self._rec.log(path, rr.SeriesLines(names=f"{run}: {RMS_WORDS.get(k, k)} RMS (mm)"), static=True)
                self._rec.send_columns(
                    path,
                    indexes=[rr.TimeColumn("iteration", sequence=nit[mask])],
                    columns=rr.Scalars.columns(scalars=col([v for v in vals if v is not None])),
                )
        self._iterations[run] = self._iterations.get(run, 0) + len(recs)

    @_safe
    def log_iteration(self, run: str, rec: IterationRecord | Mapping[str, Any]) -> None:
        """One solver iteration on the ``iteration`` timeline (sequence = ``rec.nit``): ``runs/<run>/cost``,
        ``runs/<run>/step``, ``runs/<run>/rms/<block>``, ``runs/<run>/extra/<key>``."""
        self._ensure_run(run)
        d = rec.to_dict() if isinstance(rec, IterationRecord) else dict(rec)
        self._send_iterations(run, [d])

    @_safe
    def log_history(self, run: str, history: Sequence[IterationRecord | Mapping[str, Any]]) -> None:
        """A whole history at once (batched), same entities as :meth:`log_iteration`."""
        self._ensure_run(run)
        self._send_iterations(run, [h.to_dict() if isinstance(h, IterationRecord) else dict(h) for h in history])

    def callback(self, run: str) -> Callable[[IterationRecord], None]:
        """A solver ``callback`` that logs each iteration of ``run`` (never asks the solver to stop)."""

        def cb(rec: IterationRecord) -> None:
            self.log_iteration(run, rec)

        return cb

    # ---------------------------------------------------------------------------------------------- results

    def _row_indices(self, rows: Sequence[Any]) -> np.ndarray:
        """Sample index of each result row (RowRef): by its key (sheet:row or row) among the logged samples when
        every row has one, else data row − 1."""
        keys = [f"{x.sheet}:{x.row}" if x.sheet else str(x.row) for x in rows]
        if keys and all(k in self._index_of for k in keys):
            return np.array([self._index_of[k] for k in keys], dtype=np.int64)
        return np.array([x.row for x in rows], dtype=np.int64) - 1

    def _log_calibrated_cell(
        self, run: str, r: CalibrationResult, cal: RobotModel, after: np.ndarray, after_idx: np.ndarray
    ) -> None:
        """The run's cell in its own (calibrated) frame: ``world/calibrated/<run>/tcp`` (TCPs with the calibrated
        model, coloured by the run's cable residual after calibration on a diverging scale), ``.../contact`` (dial
        contact points), ``.../planes/<label>`` (fitted planes, each patch over its contact points) and the colour
        scale ``runs/<run>/legend``."""
        have = np.flatnonzero(np.all(np.isfinite(self._q), axis=1))
        if not have.size:
            return
        T = fk(cal, self._q[have])
        tcp = T[:, :3, 3]
        contact = np.full_like(self._contact, np.nan)
        contact[have] = contact_points(T, self._D[have])
        resid = np.full(len(self._q), np.nan)
        ok = (after_idx >= 0) & (after_idx < len(resid))
        resid[after_idx[ok]] = after[ok]
        colors, scale = residual_colors(resid[have])
        labels = [f"sample {i}: {v:+.3f} mm" if np.isfinite(v) else f"sample {i}: not evaluated"
                  for i, v in zip(have.tolist(), resid[have].tolist(), strict=True)]
        base = f"world/calibrated/{run}"
        self._rec.log(f"{base}/tcp", rr.Points3D(tcp, colors=colors, radii=TCP_RADIUS_MM, labels=labels), static=True)
        plane_colors = np.array([self._color_for(str(lb)) for lb in self._plane_of[have]], dtype=np.uint8)
        self._rec.log(
            f"{base}/contact",
            rr.Points3D(contact[have], colors=plane_colors.reshape(-1, 3), radii=CONTACT_RADIUS_MM),
            static=True,
        )
        for p in r.planes:
            plane = {"normal": list(p.normal), "offset_mm": p.offset_mm}
            pts = self._plane_points(p.label, contact)
            self._log_patch(f"{base}/planes/{_part(p.label)}", plane, pts, plane_caption(p.label, True, run), p.label)
        n_eval = int(np.isfinite(resid[have]).sum())
        where = "held-out test samples" if r.residuals.evaluated_on == "test" else "samples it was fitted on"
        text = (
            f"**Run {run}: TCP coloured by the cable residual after calibration** (measured − modelled cable "
            f"length), on the {where}: {n_eval} of {have.size} samples.\n\n"
            f"- blue rgb{RESIDUAL_NEG}: −{scale:.3f} mm (cable measured shorter than the model)\n"
            f"- light grey rgb{RESIDUAL_MID}: 0 mm\n"
            f"- red rgb{RESIDUAL_POS}: +{scale:.3f} mm (and beyond)\n"
            f"- dark grey rgb{NOT_EVALUATED}: not evaluated in this run\n\n"
            "Planes: as fitted in this run, in the calibrated frame; small points where the dial touched them.\n"
        )
        self._rec.log(f"runs/{run}/legend", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    @_safe
    def log_result(self, run: str, result: Mapping[str, Any]) -> None:
        """A finished run (RESULT.json dict, read as :class:`robocal.result.CalibrationResult`): ``runs/<run>/dh``
        and ``runs/<run>/report`` (markdown), ``runs/<run>/residual/before|after`` (per evaluated sample on the
        ``sample`` timeline: the logged sample of each evaluated row, else data row − 1), the calibrated skeleton
        ``world/calibrated/<run>/robot`` and anchors ``world/calibrated/<run>/anchors``, and (with the samples'
        joint angles known) the run's cell in its calibrated frame (:meth:`_log_calibrated_cell`: TCPs coloured by
        residual, fitted planes through their contact points, the colour scale); the history is logged too if no
        iteration of this run was logged live.
        A dictionary that is not a readable result gets the two documents saying why, and nothing else."""
        self._ensure_run(run)
        md = rr.MediaType.MARKDOWN
        self._rec.log(f"runs/{run}/dh", rr.TextDocument(dh_markdown(run, result), media_type=md), static=True)
        self._rec.log(f"runs/{run}/report", rr.TextDocument(report_markdown(run, result), media_type=md), static=True)
        try:
            r = CalibrationResult.from_json(result, where=f"run {run}")
        except RecordError:
            return
        if r.history and not self._iterations.get(run):
            self._send_iterations(run, [h.to_json() for h in r.history])
        res = r.residuals
        rows = r.test_rows if res.evaluated_on == "test" else r.train_rows
        after = np.array([np.nan], dtype=float)[:0]
        after_idx = np.zeros(0, dtype=np.int64)
        for kind, values in (("before", res.before_mm), ("after", res.after_mm)):
            vals = np.array([np.nan if v is None else v for v in values], dtype=float)
            if not vals.size:
                continue
            # the rows the residuals were evaluated on (train: without the glitches, which the rows keep)
            idx = self._row_indices(rows) if len(rows) == vals.size else np.arange(vals.size, dtype=np.int64)
            if kind == "after":
                after, after_idx = vals, idx
            path = f"runs/{run}/residual/{kind}"
            name = f"{run}: nominal model (mm)" if kind == "before" else f"{run}: calibrated (mm)"
            self._rec.log(path, rr.SeriesPoints(names=name, marker_sizes=2.0), static=True)
            self._rec.send_columns(
                path, indexes=[rr.TimeColumn("sample", sequence=idx)], columns=rr.Scalars.columns(scalars=vals)
            )
        if self._robot is not None:
            with contextlib.suppress(ValueError):
                cal = r.calibrated_robot(f"{self._robot.name} ({run})", self._robot.home_deg)
                self._log_skeleton(f"world/calibrated/{run}/robot", cal, (40, 200, 90))
                self._log_calibrated_cell(run, r, cal, after, after_idx)
        arr = np.array([a.position_mm for a in r.anchors], dtype=float).reshape(-1, 3)
        self._rec.log(f"world/calibrated/{run}/anchors", rr.Points3D(arr, radii=12.0, colors=[(40, 200, 90)]),
                      static=True)

    # ------------------------------------------------------------------------------------------------ replay

    @_safe
    def replay(self) -> None:
        """Re-log everything stored in the session: setup (manifest robot/planes/anchors), samples.csv,
        selection.json, results/*.json (each with its history)."""
        s = self.session
        if s is None:
            return
        manifest = store.read_manifest(s)
        robot = None
        if isinstance(manifest.get("robot"), dict):
            with contextlib.suppress(ValueError):
                robot = RobotModel.from_dict(manifest["robot"], where="manifest.json robot")
        self.log_setup(robot, manifest.get("planes") or [], manifest.get("anchors") or [])
        ds = store.samples_dataset(s)
        if len(ds):
            self.log_samples(ds, indices=ds.row - 1)
        sel = store.load_selection(s)
        if sel:
            indices = sel.get("indices", sel.get("selected"))
            if isinstance(indices, list):
                self.log_selection(
                    indices, sel.get("k", sel.get("curve_ks")), sel.get("values", sel.get("curve_values"))
                )
        for run in store.list_runs(s):
            try:
                result = store.load_result(s, run)
            except (OSError, ValueError) as exc:
                warnings.warn(f"rerun recorder: results/{run}.json skipped: {exc}", RecorderWarning, stacklevel=2)
                continue
            self.log_result(run, result)


_REGISTRY: dict[str, Recorder] = {}
_REGISTRY_GUARD = threading.Lock()


def get_recorder(session: Session, live: bool = False, **kwargs: Any) -> Recorder:
    """The open recorder of ``session`` in this process, or a new one (so a page reload reuses it)."""
    key = str(session.path)
    with _REGISTRY_GUARD:
        rec = _REGISTRY.get(key)
        if rec is not None and rec.enabled:
            return rec
        rec = Recorder(session, live=live, **kwargs)
        if rec.enabled:
            _REGISTRY[key] = rec
        return rec


def try_recorder(session: Session, **kwargs: Any) -> Recorder | None:
    """Like :func:`get_recorder`, but None (and no warning) when another process is recording the session: the
    caller records its part later (:func:`record_later`); any other failure still warns."""
    rec = get_recorder(session, warn_busy=False, **kwargs)
    return None if rec.busy else rec


def record_later(session: Session, wait: float = RECORD_WAIT_S) -> bool:
    """Bring ``recording.rrd`` up to date with the session files once the recorder that holds it has closed:
    waits up to ``wait`` s for it, then rebuilds the recording from the files (every saved run, with its
    history). For a run that could not record live because another process was recording the same session.
    Returns True when done; False (with a :class:`RecorderWarning` naming the command that does it later)
    when the other recorder is still busy or the rebuild failed."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = Recorder(session, replay=True, wait=wait)
        ok = rec.enabled and rec.errors == 0
        rec.close()
    if not ok:
        why = "; ".join(str(w.message) for w in caught) or "unknown reason"
        warnings.warn(
            f"rerun recorder: recording.rrd not updated ({why}); run `robocal sessions view {session.id} --rebuild` "
            "to rebuild it from the session files", RecorderWarning, stacklevel=2
        )
    return ok


def close_all() -> None:
    """Close every open recorder of this process (their .rrd footers written, previous recordings removed);
    registered at exit, so a CLI run that ends without closing its recorder leaves a complete recording."""
    with _REGISTRY_GUARD:
        recs = list(_REGISTRY.values())
    for rec in recs:
        rec.close()


atexit.register(close_all)


def recording_stale(session: Session) -> bool:
    """True when ``recording.rrd`` is missing or older than a session file it is built from (manifest,
    samples.csv, selection.json, results/*.json) — e.g. a run saved while another process held the recorder."""
    try:
        t_rec = session.recording_path.stat().st_mtime_ns
    except FileNotFoundError:
        return True
    sources = [session.manifest_path, session.samples_path, session.selection_path]
    sources += [store.result_path(session, run) for run in store.list_runs(session)]
    for src in sources:
        with contextlib.suppress(OSError):
            if src.stat().st_mtime_ns > t_rec:
                return True
    return False


def rebuild_recording(session: Session) -> Path:
    """Rewrite ``recording.rrd`` from the session files; returns its path."""
    with Recorder(session, replay=True) as rec:
        ok = rec.enabled
    if not ok:
        raise RuntimeError(f"session {session.id!r}: could not rebuild recording.rrd (see warnings)")
    return session.recording_path
