"""A Rerun recording of a calibration session (``recording.rrd`` in the session folder).

One ``rr.RecordingStream`` per session (never the global stream), application id ``robocal``, recording id =
session id, with a file sink and optionally a live gRPC server sink bound to 127.0.0.1. Entity paths are listed
in docs/rerun-entities.md. Every public method swallows its own errors (a :class:`RecorderWarning` is issued):
recording must never break a capture or a calibration.

Re-opening a session rebuilds ``recording.rrd`` from the session files (manifest, samples.csv, selection.json,
results/*.json) — the files are the source of truth; the previous recording is kept as ``recording.prev.rrd``
until the new recorder closes cleanly.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import math
import os
import threading
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np

from robocal.data import Dataset
from robocal.kinematics import RobotModel, fk, frames
from robocal.solvers.base import IterationRecord

from . import store
from .store import Session

try:
    import rerun as rr
    import rerun.blueprint as rrb
except ImportError:  # pragma: no cover - rerun-sdk is a dependency
    rr = None  # type: ignore[assignment]
    rrb = None  # type: ignore[assignment]

APPLICATION_ID = "robocal"
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
TCP_RADIUS_MM = 4.0
SELECTED_RADIUS_MM = 9.0
PLANE_HALF_SIZE_MM = 400.0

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


def _color(i: int) -> tuple[int, int, int]:
    return PALETTE[i % len(PALETTE)]


def _unit(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(3)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"plane normal must be a non-zero 3-vector, got {v!r}")
    return a / n


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def plane_patch(
    plane: Mapping[str, Any],
    points: np.ndarray | None = None,
    half_size: float = PLANE_HALF_SIZE_MM,
    center_hint: Any = None,
) -> np.ndarray:
    """Four corners (4,3) mm of a square-ish patch of plane ``{normal, offset_mm}`` (n̂·x = offset/|n|).

    With ``points`` (M,3) the patch covers their projection plus a margin; else it is centred on the projection
    of ``center_hint`` (default the origin) with half-size ``half_size``.
    """
    raw_n = np.asarray(plane["normal"], dtype=float).reshape(3)
    n = _unit(raw_n)
    d = float(plane.get("offset_mm", 0.0)) / float(np.linalg.norm(raw_n))
    u, v = _basis(n)
    if points is not None and len(points):
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        pu, pv = pts @ u, pts @ v
        margin = max(0.1 * max(np.ptp(pu), np.ptp(pv)), 50.0)
        u0, u1 = pu.min() - margin, pu.max() + margin
        v0, v1 = pv.min() - margin, pv.max() + margin
    else:
        c = np.zeros(3) if center_hint is None else np.asarray(center_hint, dtype=float).reshape(3)
        cu, cv = c @ u, c @ v
        u0, u1, v0, v1 = cu - half_size, cu + half_size, cv - half_size, cv + half_size
    base = d * n
    return np.array([base + a * u + b * v for a, b in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))])


def _floats(values: Any) -> np.ndarray | None:
    """Per-sample scalars from a list of numbers (or of vectors → their norms); None if not understood."""
    if values is None:
        return None
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.ndim == 1:
        return arr
    if arr.ndim == 2:
        norms: np.ndarray = np.linalg.norm(arr, axis=1)
        return norms
    return None


def _md_escape(s: Any) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def _fmt(v: Any, nd: int = 4) -> str:
    if isinstance(v, bool) or v is None:
        return "—" if v is None else str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.{nd}f}" if math.isfinite(float(v)) else "—"
    return _md_escape(v)


def dh_markdown(run: str, result: Mapping[str, Any], nominal: RobotModel | None = None) -> str:
    """The calibrated DH table of ``result['dh']`` as markdown (with Δ to the nominal model when known)."""
    lines = [f"# Calibrated DH — run `{run}`", ""]
    dh = result.get("dh")
    keys = ("alpha_deg", "a_mm", "d_mm", "theta_offset_deg")
    if not isinstance(dh, list) or not dh:
        lines.append("_No DH table in this result._")
        return "\n".join(lines) + "\n"
    if nominal is not None:
        nom = np.stack([nominal.alpha_deg, nominal.a_mm, nominal.d_mm, nominal.theta_offset_deg], axis=1)
        lines += [
            "| joint | α (deg) | Δα | a (mm) | Δa | d (mm) | Δd | θ offset (deg) | Δθ |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
    else:
        nom = None
        lines += ["| joint | α (deg) | a (mm) | d (mm) | θ offset (deg) |", "|---:|---:|---:|---:|---:|"]
    for i, row in enumerate(dh):
        row = row if isinstance(row, Mapping) else {}
        cells = [str(i + 1)]
        for j, k in enumerate(keys):
            val = row.get(k)
            cells.append(_fmt(val))
            if nom is not None:
                ok = isinstance(val, (int, float)) and not isinstance(val, bool) and i < nom.shape[0]
                cells.append(f"{float(val) - nom[i, j]:+.4f}" if ok else "—")  # type: ignore[arg-type]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report_markdown(run: str, result: Mapping[str, Any]) -> str:
    """Run summary and identifiability report of a RESULT.json dict as markdown (unknown keys listed)."""
    out = [f"# Run `{run}`", ""]
    for key, label in (
        ("method", "method"),
        ("iterations", "iterations"),
        ("time_s", "time (s)"),
        ("status", "status"),
        ("message", "message"),
    ):
        if key in result:
            out.append(f"- **{label}**: {_fmt(result[key])}")
    metrics = result.get("metrics")
    if isinstance(metrics, Mapping) and metrics:
        out += ["", "## Metrics (mm)", "", "| set | RMSE | mean | max |", "|---|---:|---:|---:|"]
        for name, m in metrics.items():
            if isinstance(m, Mapping):
                out.append(
                    f"| {_md_escape(name)} | {_fmt(m.get('rmse_mm'))} | {_fmt(m.get('mean_mm'))} | "
                    f"{_fmt(m.get('max_mm'))} |"
                )
    out += ["", "## Identifiability", ""]
    fixed = result.get("fixed_parameters")
    if isinstance(fixed, list) and fixed:
        out += ["Fixed (not identifiable from these data):", "", "| parameter | reason |", "|---|---|"]
        for f in fixed:
            if isinstance(f, Mapping):
                out.append(f"| {_md_escape(f.get('name', '?'))} | {_md_escape(f.get('reason', ''))} |")
            else:
                out.append(f"| {_md_escape(f)} | |")
    else:
        out.append("No parameter was fixed.")
    ident = result.get("identifiability")
    if isinstance(ident, Mapping):
        out += [""] + [f"- **{_md_escape(k)}**: {_fmt(v)}" for k, v in ident.items() if not isinstance(v, (list, dict))]
    anchors = result.get("anchors")
    if isinstance(anchors, list) and anchors:
        out += ["", "## Anchors", "", "| planes | position (mm) | cable offset (mm) |", "|---|---|---:|"]
        for a in anchors:
            if isinstance(a, Mapping):
                pos = a.get("position_mm")
                pos_s = ", ".join(_fmt(x, 3) for x in pos) if isinstance(pos, list) else _fmt(pos)
                planes = a.get("planes")
                planes_s = ", ".join(map(str, planes)) if isinstance(planes, list) else _fmt(planes)
                out.append(f"| {_md_escape(planes_s)} | {pos_s} | {_fmt(a.get('cable_offset_mm'), 3)} |")
    planes = result.get("planes")
    if isinstance(planes, list) and planes:
        out += ["", "## Planes", "", "| label | normal | offset (mm) |", "|---|---|---:|"]
        for p in planes:
            if isinstance(p, Mapping):
                nrm = p.get("normal")
                nrm_s = ", ".join(_fmt(x, 5) for x in nrm) if isinstance(nrm, list) else _fmt(nrm)
                out.append(f"| {_md_escape(p.get('label', '?'))} | {nrm_s} | {_fmt(p.get('offset_mm'), 3)} |")
    issues = result.get("data_issues")
    if isinstance(issues, list) and issues:
        n_ex = sum(1 for i in issues if isinstance(i, Mapping) and i.get("excluded"))
        out += [
            "",
            f"## Data issues ({len(issues)}, {n_ex} excluded)",
            "",
            "| row | column | message | excluded |",
            "|---:|---|---|---|",
        ]
        for i in issues[:50]:
            if isinstance(i, Mapping):
                out.append(
                    f"| {_fmt(i.get('row'))} | {_md_escape(i.get('column', ''))} | "
                    f"{_md_escape(i.get('message', ''))} | {_fmt(i.get('excluded'))} |"
                )
        if len(issues) > 50:
            out.append(f"| … | | {len(issues) - 50} more | |")
    known = {
        "dh",
        "anchors",
        "planes",
        "fixed_parameters",
        "metrics",
        "iterations",
        "time_s",
        "data_issues",
        "method",
        "history",
        "residuals",
        "identifiability",
        "status",
        "message",
    }
    other = sorted(k for k in result if k not in known)
    if other:
        out += ["", "Other keys: " + ", ".join(f"`{_md_escape(k)}`" for k in other)]
    return "\n".join(out) + "\n"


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
    ) -> None:
        self.session = session
        self.enabled = False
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
        self._plane_of = np.full(0, "", dtype=object)  # (M,) plane label of sample index i
        self._runs: list[str] = []
        self._iterations: dict[str, int] = {}
        try:
            self._open(live, path, live_port, connect)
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
            warnings.warn(f"rerun recorder disabled: {type(exc).__name__}: {exc}", RecorderWarning, stacklevel=2)

    # ------------------------------------------------------------------------------------------ lifecycle

    def _open(self, live: bool, path: str | Path | None, live_port: int | None, connect: str | None) -> None:
        if rr is None:
            raise RuntimeError("rerun-sdk is not installed")
        if self.session is not None:
            self.path = self.session.recording_path
            lock_path = self.session.path / ".recording.lock"
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise RuntimeError(
                    f"session {self.session.id!r} is already being recorded by another recorder"
                ) from None
            self._lock_fd = fd
            recording_id = self.session.id
        elif path is not None:
            self.path = Path(path)
            recording_id = self.path.stem
        else:
            raise ValueError("Recorder needs a session or a path")
        if self.path.exists():
            self._prev = self.path.with_name(self.path.stem + ".prev.rrd")
            os.replace(self.path, self._prev)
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
        """The layout: 3D cell (samples up to the time cursor) | pose at cursor; L, D, residual and selection
        curves; solver cost / block RMS / step; markdown documents (session, selection, DH and report per run)."""
        all_upto = [
            rrb.VisibleTimeRange(
                "sample", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
            )
        ]
        runs = self._runs
        docs = [
            rrb.TextDocumentView(name="Session", origin="/session/info"),
            rrb.TextDocumentView(name="Selection", origin="/selection/summary"),
        ]
        for r in runs:
            docs += [
                rrb.TextDocumentView(name=f"{r}: DH", origin=f"/runs/{r}/dh"),
                rrb.TextDocumentView(name=f"{r}: report", origin=f"/runs/{r}/report"),
            ]
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Tabs(
                    rrb.Spatial3DView(
                        name="Cell: samples up to cursor",
                        origin="/world",
                        contents=["+ /world/**", "- /world/robot/pose"],
                        time_ranges=all_upto,
                    ),
                    rrb.Spatial3DView(
                        name="Pose at cursor",
                        origin="/world",
                        contents=["+ /world/**", "- /world/cables", "- /world/calibrated/**"],
                    ),
                ),
                rrb.Vertical(
                    rrb.Tabs(
                        rrb.TimeSeriesView(name="Cable length L", origin="/samples/L"),
                        rrb.TimeSeriesView(name="Dial D", origin="/samples/D"),
                        rrb.TimeSeriesView(name="Residuals", contents=[f"+ /runs/{r}/residual/**" for r in runs]),
                        rrb.TimeSeriesView(name="Selection curve", origin="/selection/curve"),
                    ),
                    rrb.Tabs(
                        rrb.TimeSeriesView(name="Cost", contents=[f"+ /runs/{r}/cost" for r in runs]),
                        rrb.TimeSeriesView(name="Block RMS", contents=[f"+ /runs/{r}/rms/**" for r in runs]),
                        rrb.TimeSeriesView(name="Step", contents=[f"+ /runs/{r}/step" for r in runs]),
                    ),
                    rrb.Tabs(*docs),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=False,
        )

    def _send_blueprint(self) -> None:
        self._rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)

    def _ensure_run(self, run: str) -> str:
        store.validate_id(run, "run name")
        if run not in self._runs:
            self._runs.append(run)
            for kind in ("cost", "step"):
                self._rec.log(f"runs/{run}/{kind}", rr.SeriesLines(names=f"{run} {kind}"), static=True)
            self._send_blueprint()
        return run

    # ------------------------------------------------------------------------------------------------ setup

    def _color_for(self, plane: str) -> tuple[int, int, int]:
        if plane not in self._plane_color:
            self._plane_color[plane] = _color(len(self._plane_color))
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

    def _log_planes(self, prefix: str = "world/planes") -> None:
        for i, p in enumerate(self._planes):
            label = str(p.get("label", f"plane{i + 1}"))
            pts = self._tcp[(self._plane_of == label) & np.all(np.isfinite(self._tcp), axis=1)]
            hint = self._anchor_for(label)
            corners = plane_patch(p, pts if len(pts) else None, center_hint=hint)
            r, g, b = self._color_for(label)
            self._rec.log(
                f"{prefix}/{_part(label)}",
                rr.Mesh3D(
                    vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]], albedo_factor=[r, g, b, 70]
                ),
                rr.LineStrips3D([np.vstack([corners, corners[:1]])], colors=[(r, g, b)], radii=1.5, labels=[label]),
                static=True,
            )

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
        lines = ["# Session", ""]
        manifest: dict[str, Any] = {}
        if self.session is not None:
            with contextlib.suppress(Exception):
                manifest = store.read_manifest(self.session)
            lines.append(f"- **id**: `{self.session.id}`")
        for key in ("created", "operator", "status"):
            if manifest.get(key):
                lines.append(f"- **{key}**: {_md_escape(manifest[key])}")
        if self._robot is not None:
            lines.append(f"- **robot**: {_md_escape(self._robot.name)}")
        if self._planes:
            lines.append("- **planes**: " + ", ".join(_md_escape(p.get("label", "?")) for p in self._planes))
        devices = manifest.get("devices")
        if devices:
            lines.append(f"- **devices**: `{_md_escape(devices)}`")
        return "\n".join(lines) + "\n"

    # ---------------------------------------------------------------------------------------------- samples

    def _remember(self, idx: np.ndarray, tcp: np.ndarray, planes: np.ndarray) -> None:
        top = int(idx.max()) + 1 if idx.size else 0
        if top > len(self._tcp):
            size = max(top, 2 * len(self._tcp))
            grown = np.full((size, 3), np.nan)
            grown[: len(self._tcp)] = self._tcp
            labels = np.full(size, "", dtype=object)
            labels[: len(self._plane_of)] = self._plane_of
            self._tcp, self._plane_of = grown, labels
        self._tcp[idx] = tcp
        self._plane_of[idx] = planes.astype(str)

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
        if tcp is None and self._robot is not None:
            tcp = fk(self._robot, q)[:, :3, 3]
        if tcp is None:
            return
        tcp = np.asarray(tcp, dtype=float).reshape(n, 3)
        plane = plane.astype(str)
        self._remember(idx, tcp, plane)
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

    @_safe
    def log_result(self, run: str, result: Mapping[str, Any]) -> None:
        """A finished run (RESULT.json dict): ``runs/<run>/dh`` and ``runs/<run>/report`` (markdown),
        ``runs/<run>/residual/before|after`` (per sample on the ``sample`` timeline), the calibrated skeleton
        ``world/calibrated/<run>/robot`` and anchors ``world/calibrated/<run>/anchors``; the history is logged too
        if no iteration of this run was logged live. Unknown keys are ignored."""
        self._ensure_run(run)
        md = rr.MediaType.MARKDOWN
        self._rec.log(
            f"runs/{run}/dh", rr.TextDocument(dh_markdown(run, result, self._robot), media_type=md), static=True
        )
        self._rec.log(f"runs/{run}/report", rr.TextDocument(report_markdown(run, result), media_type=md), static=True)
        history = result.get("history")
        if isinstance(history, list) and history and not self._iterations.get(run):
            self._send_iterations(run, [h for h in history if isinstance(h, Mapping)])
        residuals = result.get("residuals")
        if isinstance(residuals, Mapping):
            idx_src = residuals.get("index", residuals.get("sample"))
            rows = residuals.get("rows", residuals.get("row"))
            for kind in ("before", "after"):
                vals = _floats(residuals.get(kind))
                if vals is None or vals.size == 0:
                    continue
                if idx_src is not None:
                    idx = np.asarray(idx_src, dtype=np.int64).reshape(-1)
                elif rows is not None:
                    idx = np.asarray(rows, dtype=np.int64).reshape(-1) - 1
                else:
                    idx = np.arange(vals.size, dtype=np.int64)
                if idx.size != vals.size:
                    raise ValueError(f"residuals.{kind}: {vals.size} values for {idx.size} sample indices")
                path = f"runs/{run}/residual/{kind}"
                self._rec.log(path, rr.SeriesPoints(names=f"{run} {kind}", marker_sizes=2.0), static=True)
                self._rec.send_columns(
                    path, indexes=[rr.TimeColumn("sample", sequence=idx)], columns=rr.Scalars.columns(scalars=vals)
                )
        dh = result.get("dh")
        if isinstance(dh, list) and len(dh) == 6 and self._robot is not None:
            with contextlib.suppress(ValueError, TypeError):
                cal = RobotModel.from_dict(
                    {"name": f"{self._robot.name} ({run})", "dh": dh, "home_deg": self._robot.home_deg.tolist()},
                    where=f"results/{run}.json",
                )
                self._log_skeleton(f"world/calibrated/{run}/robot", cal, (40, 200, 90))
        anchors = result.get("anchors")
        if isinstance(anchors, list) and anchors:
            pos = [a.get("position_mm") for a in anchors if isinstance(a, Mapping)]
            arr = np.asarray([p for p in pos if isinstance(p, list) and len(p) == 3], dtype=float).reshape(-1, 3)
            if arr.size:
                self._rec.log(
                    f"world/calibrated/{run}/anchors", rr.Points3D(arr, radii=12.0, colors=[(40, 200, 90)]), static=True
                )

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


def rebuild_recording(session: Session) -> Path:
    """Rewrite ``recording.rrd`` from the session files; returns its path."""
    with Recorder(session, replay=True) as rec:
        ok = rec.enabled
    if not ok:
        raise RuntimeError(f"session {session.id!r}: could not rebuild recording.rrd (see warnings)")
    return session.recording_path
