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


def blueprint(runs: Sequence[str]) -> Any:
    """The layout: 3D cell (samples up to the time cursor) | pose at cursor; L, D, residual and selection
    curves; solver cost / block RMS / step; markdown documents (session, selection, DH and report per run)."""
    all_upto = [
        rrb.VisibleTimeRange(
            "sample", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
        )
    ]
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
