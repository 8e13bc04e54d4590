"""What the Rerun recording of a session looks like: colours and sizes, plane patches, the blueprint.

Pure functions (numpy, rerun's blueprint types); the stream itself is :mod:`sessions.recorder`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from robocal.geometry import tangent_basis

try:
    import rerun.blueprint as rrb
except ImportError:  # pragma: no cover - rerun-sdk is a dependency
    rrb = None  # type: ignore[assignment]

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
CONTACT_RADIUS_MM = 2.0
SELECTED_RADIUS_MM = 9.0
PLANE_HALF_SIZE_MM = 400.0


def palette_color(i: int) -> tuple[int, int, int]:
    return PALETTE[i % len(PALETTE)]


def _unit(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(3)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"plane normal must be a non-zero 3-vector, got {v!r}")
    return a / n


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
    u, v = tangent_basis(n)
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


RESIDUAL_NEG = (59, 76, 192)  # diverging scale (cool-warm): −scale blue, 0 light grey, +scale red
RESIDUAL_MID = (221, 221, 221)
RESIDUAL_POS = (180, 4, 38)
NOT_EVALUATED = (110, 110, 110)  # a sample without a residual in the run (not in its evaluation rows)


def residual_colors(values: Any, scale: float | None = None) -> tuple[np.ndarray, float]:
    """Diverging colours (N,3) uint8 for residuals (N,) mm and the scale (mm) they span.

    −scale → :data:`RESIDUAL_NEG`, 0 → :data:`RESIDUAL_MID`, +scale → :data:`RESIDUAL_POS`, linear in between and
    clipped beyond; NaN → :data:`NOT_EVALUATED`. ``scale`` defaults to the largest finite |value| (so that value
    gets the extreme colour); 0 or no finite value gives scale 0 and every finite value the middle colour.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    ok = np.isfinite(v)
    if scale is None:
        scale = float(np.max(np.abs(v[ok]))) if ok.any() else 0.0
    t = np.clip(np.divide(v, scale, out=np.zeros_like(v), where=ok) if scale > 0 else np.zeros_like(v), -1.0, 1.0)
    mid, neg, pos = (np.asarray(c, dtype=float) for c in (RESIDUAL_MID, RESIDUAL_NEG, RESIDUAL_POS))
    a = np.abs(t)[:, None]
    rgb = np.where((t < 0)[:, None], mid + a * (neg - mid), mid + a * (pos - mid))
    rgb[~ok] = NOT_EVALUATED
    return np.rint(rgb).astype(np.uint8), float(scale)


def contact_points(T: np.ndarray, D: Any) -> np.ndarray:
    """Where the dial touches its plate (N,3) mm: TCP − D·z_tool, from TCP poses T (N,4,4) and readings D (N,) mm.

    These lie on the plane (the fit's plane row is n·(TCP − D·z_tool) = c); the TCP itself stands D·|n·z| off it.
    """
    T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
    d = np.asarray(D, dtype=float).reshape(len(T))
    return np.asarray(T[:, :3, 3] - d[:, None] * T[:, :3, 2])


def place_plane(plane: Mapping[str, Any], points: np.ndarray | None = None) -> tuple[dict[str, Any], bool]:
    """The plane to draw, ``{normal (unit), offset_mm}``, and whether its offset is known.

    A plane with a finite ``offset_mm`` (a fitted one) is kept; a plane given by its orientation only (entered in
    the set-up, before any fit) is put through the centroid of ``points`` (M,3) mm — its plane's dial contact
    points — along the given normal, or through the origin when there are none.
    """
    raw_n = np.asarray(plane["normal"], dtype=float).reshape(3)
    n = _unit(raw_n)
    off = plane.get("offset_mm")
    if isinstance(off, (int, float)) and math.isfinite(float(off)):
        return {"normal": n.tolist(), "offset_mm": float(off) / float(np.linalg.norm(raw_n))}, True
    pts = None if points is None else np.asarray(points, dtype=float).reshape(-1, 3)
    pts = None if pts is None else pts[np.all(np.isfinite(pts), axis=1)]
    c = float(np.mean(pts @ n)) if pts is not None and len(pts) else 0.0
    return {"normal": n.tolist(), "offset_mm": c}, False


def plane_caption(label: str, fitted: bool, run: str | None = None) -> str:
    """The label drawn on a plane patch."""
    if run is not None:
        return f"{label} (fitted, run {run})"
    return label if fitted else f"{label} (nominal orientation, not yet fitted)"


# view names (a technician reads them; tests check them)
VIEW_CELL = "Robot cell 3D (mm)"
VIEW_LEGEND = "Colour scale"
VIEW_COST = "Cost"
VIEW_RMS = "RMS per block (mm)"
VIEW_POSE = "Robot pose at the time cursor"
VIEW_L = "Cable length L (mm)"
VIEW_D = "Dial reading D (mm)"
VIEW_RESIDUAL = "Cable residual per sample (mm)"
VIEW_SELECTION = "Selection index vs number of poses"


def cell_contents(runs: Sequence[str]) -> list[str]:
    """What the main 3D view shows: before any run the samples (TCP and dial contact points coloured by plane),
    the set-up planes, anchors and cables; after a run, the latest run's calibrated TCPs coloured by cable
    residual, its dial contact points, fitted planes, anchors and calibrated arm, with the nominal arm."""
    if not runs:
        return ["+ /world/**", "- /world/robot/pose"]
    final = runs[-1]
    return ["+ /world/robot/nominal/**", "+ /world/selection", f"+ /world/calibrated/{final}/**"]


def blueprint(runs: Sequence[str]) -> Any:
    """The layout a technician reads: left the 3D cell (see :func:`cell_contents`) over its colour scale; right
    the cost and the RMS per block of every run (iteration timeline), then tabs with the sample series (L, D,
    residuals, selection curve), the pose at the cursor and the documents (session, selection, DH table and
    report per run)."""
    all_upto = [
        rrb.VisibleTimeRange(
            "sample", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
        )
    ]
    legend = f"/runs/{runs[-1]}/legend" if runs else "/session/legend"
    secondary: list[Any] = [
        rrb.TimeSeriesView(name=VIEW_L, origin="/samples/L"),
        rrb.TimeSeriesView(name=VIEW_D, origin="/samples/D"),
        rrb.TimeSeriesView(name=VIEW_RESIDUAL, contents=[f"+ /runs/{r}/residual/**" for r in runs]),
        rrb.TimeSeriesView(name=VIEW_SELECTION, origin="/selection/curve"),
        rrb.Spatial3DView(
            name=VIEW_POSE,
            origin="/world",
            contents=["+ /world/robot/**", "+ /world/tcp", "+ /world/planes/**", "+ /world/anchors"],
        ),
        rrb.TextDocumentView(name="Session", origin="/session/info"),
        rrb.TextDocumentView(name="Selection", origin="/selection/summary"),
    ]
    for r in runs:
        secondary += [
            rrb.TextDocumentView(name=f"{r}: DH table", origin=f"/runs/{r}/dh"),
            rrb.TextDocumentView(name=f"{r}: report", origin=f"/runs/{r}/report"),
        ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name=VIEW_CELL, origin="/world", contents=cell_contents(runs), time_ranges=all_upto),
                rrb.TextDocumentView(name=VIEW_LEGEND, origin=legend),
                row_shares=[5, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name=VIEW_COST, contents=[f"+ /runs/{r}/cost" for r in runs]),
                rrb.TimeSeriesView(name=VIEW_RMS, contents=[f"+ /runs/{r}/rms/**" for r in runs]),
                rrb.Tabs(*secondary),
                row_shares=[1, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        # after a run the cost and RMS series (logged per solver iteration) are what to read first; the 3D cell of a
        # run is static, so it shows on that timeline too
        *([rrb.TimePanel(timeline="iteration")] if runs else []),
        collapse_panels=False,
    )


def view_names(bp: Any) -> list[str]:
    """The names of every view of a blueprint built here, depth first (for tests and docs)."""
    out: list[str] = []

    def walk(node: Any) -> None:
        if hasattr(node, "contents") and isinstance(getattr(node, "contents", None), (list, tuple)):
            for c in node.contents:
                walk(c)
        if type(node).__name__.endswith("View") and getattr(node, "name", None) is not None:
            out.append(str(node.name))

    walk(bp.root_container)
    return out
