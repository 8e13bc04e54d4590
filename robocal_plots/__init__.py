"""Every figure of robocal, drawn once with plotly: the wizard's and the HTML report's figures, and the paper
benchmark's Figs. 2–5. Pure functions of data (no streamlit); the only place that imports plotly.

Files: :func:`write_html` (self-contained, plotly.js inline: works offline) and :func:`write_pngs` (static
export through kaleido, which needs Chrome or Chromium — Debian's ``chromium``, ``make browser``). PNGs are
written only where a picture file is needed: the benchmark's fig2–fig5.png (docs/figures); the app and the
report show the interactive figures.

The module is over 500 lines because it is the one place figures are drawn (the architecture test keeps plotly
out of every other module): the wizard's and report's figures first, the benchmark's Figs. 2–5 at the end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from plotly.subplots import make_subplots

from robocal.bench import METRICS, datasets_in, methods_in, summarise
from robocal.data import Dataset
from robocal.geometry import tangent_basis
from robocal.metrics import cable_kept_rms
from robocal.problem import fit_plane_svd
from robocal.result import CalibrationResult, RowRef

if TYPE_CHECKING:
    from robocal.bench import BenchmarkRun

# one colour per run or method; grey is reserved for 'before' / nominal
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
           "#000000")
GREY = "#999999"
MARGIN = {"l": 10, "r": 10, "t": 40, "b": 10}


def colour(i: int) -> str:
    """The i-th colour of :data:`PALETTE` (cycled)."""
    return PALETTE[i % len(PALETTE)]


# --------------------------------------------------------------------------------------------- files


def write_html(fig: go.Figure, path: str | Path) -> Path:
    """``fig`` as a self-contained HTML page (plotly.js inline, no network needed to view it)."""
    fig.write_html(path, include_plotlyjs=True, full_html=True)
    return Path(path)


def write_pngs(figs: Sequence[go.Figure], paths: Sequence[str | Path], sizes: Sequence[tuple[int, int]]) -> None:
    """Static PNG export of ``figs`` (width, height in px per figure) in one kaleido session. RuntimeError when
    kaleido finds no Chrome/Chromium."""
    if figs:
        pio.write_images(list(figs), [str(p) for p in paths], format="png", width=[w for w, _ in sizes],
                         height=[h for _, h in sizes])


# --------------------------------------------------------------------------------------------- wizard and report


def _patch(points: np.ndarray, normal_hint: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A rectangle (2×2 grid) on the best-fit plane covering ``points`` (M,3), 10 % margin."""
    if points.shape[0] < 3:
        return None
    c, e1, e2 = _plane_basis(points, normal_hint)
    u, v = (points - c) @ e1, (points - c) @ e2
    du, dv = 0.1 * (np.ptp(u) + 1.0), 0.1 * (np.ptp(v) + 1.0)
    us = np.array([u.min() - du, u.max() + du])
    vs = np.array([v.min() - dv, v.max() + dv])
    grid = c + us[:, None, None] * e1 + vs[None, :, None] * e2
    return grid[..., 0], grid[..., 1], grid[..., 2]


def _readable(fig: go.Figure) -> go.Figure:
    """Axis titles and tick labels get the room they need (plotly.js clips them otherwise: ``automargin``)."""
    fig.update_xaxes(automargin=True)
    fig.update_yaxes(automargin=True)
    return fig


def _scene(points: np.ndarray) -> dict[str, Any]:
    """A 3D scene a technician reads: mm axes with a few ticks, true proportions unless one axis would be squashed
    flat (a plane's points have almost no extent along its normal): then each axis gets at least a third."""
    span = np.ptp(points, axis=0) if len(points) else np.ones(3)
    span = np.maximum(span, 1e-9)
    ratio = 1.3 * np.maximum(span / span.max(), 1.0 / 3.0)  # 1.3: the box fills the figure at this camera
    axis = {"nticks": 5, "tickformat": ".0f", "title_font": {"size": 12}, "tickfont": {"size": 10}}
    return {"xaxis": {"title": {"text": "x (mm)"}, **axis}, "yaxis": {"title": {"text": "y (mm)"}, **axis},
            "zaxis": {"title": {"text": "z (mm)"}, **axis}, "aspectmode": "manual",
            "aspectratio": {"x": float(ratio[0]), "y": float(ratio[1]), "z": float(ratio[2])},
            "camera": {"eye": {"x": 1.15, "y": -1.15, "z": 0.85}}}


def tcp_figure(ds: Dataset, tcp: np.ndarray, contact: np.ndarray, normals: Mapping[str, np.ndarray] | None = None,
               selected: np.ndarray | None = None, excluded: np.ndarray | None = None,
               height: int = 560) -> go.Figure:
    """TCP points ``tcp`` (N,3) mm coloured by plane, the planes fitted to the dial contact points ``contact``
    (N,3) mm (``normals``: plane label → nominal normal, the orientation hint), excluded samples as grey crosses
    and selected poses (indices) as large rings. Hover: the sample's line in the user's file."""
    fig = go.Figure()
    hint = dict(normals or {})
    excl = np.zeros(len(ds), dtype=bool) if excluded is None else np.asarray(excluded, dtype=bool)
    where = np.array([f"{s} line {n}" if s else f"line {n}" for s, n in zip(ds.sheet.tolist(), ds.line.tolist(),
                                                                           strict=True)], dtype=object)
    for i, lab in enumerate(ds.planes):
        m = (ds.plane == lab) & ~excl
        col = colour(i)
        if m.any():
            fig.add_trace(go.Scatter3d(
                x=tcp[m, 0], y=tcp[m, 1], z=tcp[m, 2], mode="markers", name=f"{lab} ({int(m.sum())})",
                marker={"size": 2.5, "color": col}, hovertext=where[m].tolist(), hoverinfo="text",
            ))
        pt = _patch(contact[m], np.asarray(hint.get(lab, (0.0, 0.0, 1.0)), dtype=float)) if m.sum() >= 3 else None
        if pt is not None:
            fig.add_trace(go.Surface(x=pt[0], y=pt[1], z=pt[2], showscale=False, opacity=0.25,
                                     colorscale=[[0, col], [1, col]], name=f"plane {lab}", hoverinfo="name",
                                     showlegend=False))
    if excl.any():
        fig.add_trace(go.Scatter3d(x=tcp[excl, 0], y=tcp[excl, 1], z=tcp[excl, 2], mode="markers",
                                   name=f"excluded ({int(excl.sum())})", hovertext=where[excl].tolist(),
                                   hoverinfo="text", marker={"size": 3, "color": "#888888", "symbol": "x"}))
    if selected is not None and len(selected):
        s = np.asarray(selected, dtype=np.int64)
        fig.add_trace(go.Scatter3d(x=tcp[s, 0], y=tcp[s, 1], z=tcp[s, 2], mode="markers",
                                   name=f"selected poses ({s.size})", hovertext=where[s].tolist(), hoverinfo="text",
                                   marker={"size": 6, "color": "rgba(0,0,0,0)",
                                           "line": {"color": "#000000", "width": 3}, "symbol": "circle-open"}))
    fig.update_layout(height=height, margin={"l": 0, "r": 0, "t": 70, "b": 0}, scene=_scene(np.vstack([tcp, contact])),
                      legend={"orientation": "h", "y": 1.0, "x": 0.0, "yanchor": "bottom"},
                      title="Tool points (nominal kinematics) and the planes fitted to the dial contact points")
    return fig


def _tint(hex_colour: str, alpha: float) -> str:
    """``#rrggbb`` as ``rgba(r,g,b,alpha)``."""
    r, g, b = (int(hex_colour[j:j + 2], 16) for j in (1, 3, 5))
    return f"rgba({r},{g},{b},{alpha})"


def _plane_basis(points: np.ndarray, normal_hint: np.ndarray,
                 principal: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre (3,), e1 (3,), e2 (3,)): the centre of ``points`` (M,3) and two orthogonal unit directions in their
    best-fit plane, e1 × e2 along its normal (sign towards ``normal_hint``). ``principal``: e1 along the points'
    largest extent (else a direction fixed by the normal)."""
    n, _ = fit_plane_svd(points, normal_hint)
    c = points.mean(axis=0)
    if not principal:
        return (c, *tangent_basis(n, first="y"))
    e1 = np.linalg.svd(points - c, full_matrices=False)[2][0]
    e1 = e1 / np.linalg.norm(e1)
    return c, e1, np.cross(n, e1)


def plane_map_figure(ds: Dataset, contact: np.ndarray, normals: Mapping[str, np.ndarray] | None = None,
                     selected: np.ndarray | None = None, height: int = 420) -> go.Figure:
    """Each plane seen face-on: where the dial touched it (``contact`` (N,3) mm, in the plane's own coordinates:
    mm from the centre of its samples along their longest extent in the fitted plane, and across it), the samples
    as shaded square cells (how many fell in each) in the plane's colour and the ``selected`` poses (indices) as
    rings (hover: the sample's line). Flat and light to draw: a 3D view needs WebGL (seconds in a browser without
    a GPU), and 2,400 SVG dots took about a second more than the cells in the loaded test browser."""
    hint = dict(normals or {})
    labels = list(ds.planes)
    sel = np.zeros(len(ds), dtype=bool)
    if selected is not None and len(selected):
        sel[np.asarray(selected, dtype=np.int64)] = True
    fig = make_subplots(rows=1, cols=max(len(labels), 1), horizontal_spacing=0.06,
                        subplot_titles=[f"{lab}: {int(np.sum(sel & (ds.plane == lab)))} of "
                                        f"{int(np.sum(ds.plane == lab))} poses" for lab in labels] or None)
    for i, lab in enumerate(labels):
        m = np.flatnonzero(ds.plane == lab)
        pts = contact[m]
        if len(m) >= 3:
            c, e1, e2 = _plane_basis(pts, np.asarray(hint.get(lab, (0.0, 0.0, 1.0)), dtype=float), principal=True)
            u, v = (pts - c) @ e1, (pts - c) @ e2
        else:
            u, v = pts[:, 0] - pts[:, 0].mean(), pts[:, 1] - pts[:, 1].mean()
        cell = max(float(np.ptp(u)) if len(u) else 1.0, 1e-6) / 40  # square cells (the axes have one scale)
        fig.add_trace(go.Histogram2d(x=u, y=v, name=f"{lab}: samples ({len(m)})", showscale=False, showlegend=True,
                                     xbins={"size": cell}, ybins={"size": cell}, zmin=0,
                                     colorscale=[[0, "rgba(255,255,255,0)"], [1e-9, _tint(colour(i), 0.25)],
                                                 [1, _tint(colour(i), 0.85)]],
                                     hovertemplate="%{z} sample(s) here<extra></extra>"),
                      row=1, col=i + 1)
        s = sel[m]
        if s.any():
            sheets, lines = ds.sheet[m[s]].astype(str), ds.line[m[s]].astype(str)
            where = np.char.add(np.where(sheets == "", "", np.char.add(sheets, " ")), np.char.add("line ", lines))
            fig.add_trace(go.Scatter(x=u[s], y=v[s], mode="markers", name="selected poses",
                                     legendgroup="selected", showlegend=i == 0, hovertext=where, hoverinfo="text",
                                     marker={"size": 8, "color": "#000000", "symbol": "circle-open",
                                             "line": {"width": 1.5}}),
                          row=1, col=i + 1)
        ax = "" if i == 0 else str(i + 1)
        fig.update_yaxes(scaleanchor=f"x{ax}", scaleratio=1.0, row=1, col=i + 1)
    fig.update_xaxes(title_text="mm along the plane", tickformat=".0f")
    fig.update_yaxes(tickformat=".0f")
    fig.update_yaxes(title_text="mm across", row=1, col=1)
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 70, "b": 10},
                      legend={"orientation": "h", "y": -0.22, "x": 0.0, "yanchor": "top", "xanchor": "left"},
                      title="Selected poses on each plane, seen face-on (where the dial touched it)")
    return _readable(fig)


def _curve(x: Sequence[float], y: Sequence[float], name: str, col: str, **kw: Any) -> go.Scatter:
    """A lines+markers curve per iteration or per k (convergence, training curves, index curves)."""
    return go.Scatter(x=list(x), y=list(y), mode="lines+markers", name=name, line={"color": col},
                      marker={"size": 4}, **kw)


PHASE_NAMES = {"setup": "set-up fit", "weights": "noise model", "solve": "final solve"}
PHASE_FILL = {"setup": "rgba(31,119,180,0.08)", "weights": "rgba(255,127,14,0.09)", "solve": "rgba(44,160,44,0.09)"}


def _step(r: Mapping[str, Any]) -> int:
    """A record's step across all phases (the wizard's ``step``, else RESULT.json history's ``nit``)."""
    return int(r.get("step", r.get("nit", 0)))


def phase_spans(records: Sequence[Mapping[str, Any]]) -> list[tuple[str, int, int]]:
    """(phase, first step, last step) of each run of consecutive records with the same phase."""
    spans: list[tuple[str, int, int]] = []
    for r in records:
        ph, k = str(r.get("phase") or "solve"), _step(r)
        if spans and spans[-1][0] == ph:
            spans[-1] = (ph, spans[-1][1], k)
        else:
            spans.append((ph, k, k))
    return spans


def convergence_series(recs: Sequence[Mapping[str, Any]]) -> tuple[list[int], list[float], list[float]]:
    """(step, weighted misfit, training cable RMS mm) of one run's records (see :func:`convergence_figure`)."""
    it = [_step(r) for r in recs]
    cost = [max(float(r["cost"]), 1e-300) for r in recs]
    rms = [float(r["cable_rms_mm"]) if "cable_rms_mm" in r else cable_kept_rms(r.get("block_rms")) for r in recs]
    return it, cost, rms


def _bands(records: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[tuple[str, int, int, bool]]:
    """The shaded phase bands (phase, first step, last step, labelled) of the first run that has phases."""
    first = next((v for v in records.values() if v and any("phase" in r for r in v)), None)
    if first is None:
        return []
    spans = phase_spans(first)
    # a label needs about a fifth of the axis (every run's steps, not only the shaded run's) before the next band
    # starts, else it runs into the next label; the last band's label may run on to the end of the axis
    start = min(spans[0][1], *(_step(v[0]) for v in records.values() if v))
    end = max(spans[-1][2], *(_step(v[-1]) for v in records.values() if v))
    extent = max(end - start + 1, 1)
    return [(ph, a, b, (b - a + 1) >= 0.2 * extent or (i == len(spans) - 1 and end - a + 1 >= 0.1 * extent))
            for i, (ph, a, b) in enumerate(spans)]


def convergence_layout(records: Mapping[str, Sequence[Mapping[str, Any]]]) -> tuple[Any, ...]:
    """What :func:`convergence_figure` draws besides the numbers: the runs with records, the phases shaded and
    which of them are labelled. Equal layouts: :func:`update_convergence_figure` can refresh the figure in place."""
    return tuple(k for k, v in records.items() if v), tuple((ph, wide) for ph, _, _, wide in _bands(records))


def update_convergence_figure(fig: go.Figure, records: Mapping[str, Sequence[Mapping[str, Any]]]) -> None:
    """Put the records' numbers (and the phase bands' extent) into a figure :func:`convergence_figure` drew for the
    same layout (:func:`convergence_layout`) — about 20 times cheaper than drawing it again (a live plot redraws
    often)."""
    i = 0
    for recs in records.values():
        if not recs:
            continue
        it, cost, rms = convergence_series(recs)
        fig.data[i].update(x=it, y=cost)
        fig.data[i + 1].update(x=it, y=rms)
        i += 2
    shapes = fig.layout.shapes
    for j, (_, a, b, _) in enumerate(_bands(records)):
        for k in (2 * j, 2 * j + 1):
            shapes[k].update(x0=a - 0.5, x1=b + 0.5)


def convergence_figure(records: Mapping[str, Sequence[Mapping[str, Any]]], height: int = 380) -> go.Figure:
    """Weighted misfit (log) and training cable RMS (mm) per step, one line per run. A step is one solver
    iteration of any phase of the run (set-up fit, noise model, final solve — shaded and labelled for the first
    run that has phases), numbered across the phases. Records: the wizard's live records (``step``, ``phase``,
    ``cost``, ``cable_rms_mm``) or RESULT.json ``history`` entries (``nit``, ``cost``, ``block_rms``: the final
    solve only)."""
    fig = make_subplots(rows=1, cols=2, horizontal_spacing=0.1,
                        subplot_titles=("weighted misfit (log scale)",
                                        "training cable-length RMS, gross errors left out (mm)"))
    shaded = False
    for i, (run, recs) in enumerate(records.items()):
        if not recs:
            continue
        it, cost, rms = convergence_series(recs)
        fig.add_trace(_curve(it, cost, run, colour(i), hovertemplate="step %{x}: %{y:.4g}<extra>" + run + "</extra>"),
                      row=1, col=1)
        fig.add_trace(_curve(it, rms, run, colour(i), showlegend=False,
                             hovertemplate="step %{x}: %{y:.4f} mm<extra>" + run + "</extra>"), row=1, col=2)
        if not shaded and any("phase" in r for r in recs):
            shaded = True
            for ph, a, b, wide in _bands(records):
                fill = PHASE_FILL.get(ph, "rgba(0,0,0,0.04)")
                fig.add_vrect(x0=a - 0.5, x1=b + 0.5, fillcolor=fill, line_width=0, layer="below", row=1, col=1,
                              **({"annotation_text": PHASE_NAMES.get(ph, ph), "annotation_position": "top left",
                                  "annotation_font_size": 11} if wide else {}))
                fig.add_vrect(x0=a - 0.5, x1=b + 0.5, fillcolor=fill, line_width=0, layer="below", row=1, col=2)
    fig.update_yaxes(type="log", tickformat=".2~s", row=1, col=1)
    fig.update_yaxes(title_text="mm", row=1, col=2)
    steps = "step (all phases of the run)" if shaded else "iteration of the final solve"
    fig.update_xaxes(title_text=steps)
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 50, "b": 10}, uirevision="convergence",
                      legend={"orientation": "h", "y": -0.25})
    return _readable(fig)


def residual_figure(result: CalibrationResult, threshold_mm: float | None = None, height: int = 400,
                    lines: Mapping[tuple[str, int], int] | None = None) -> go.Figure:
    """Paper Fig. 5 of one calibration: cable-length error per evaluation sample, after (solid) and before
    (nominal kinematics, dashed, drawn on top so that it shows where the two coincide). ``lines``: (sheet, data
    row) → the line the user's file shows, for the hover text."""
    res = result.residuals
    before = np.asarray(res.before_mm, dtype=float)
    after = np.asarray(res.after_mm, dtype=float)
    where = res.evaluated_on
    rows = result.test_rows if where == "test" else result.train_rows

    def label(r: RowRef) -> str:
        sheet, row = r.sheet or "", r.row
        n = (lines or {}).get((sheet, row))
        at = f"line {n}" if n is not None else f"data row {row}"
        return f"{sheet} {at}" if sheet else at

    labels = [label(r) for r in rows] if len(rows) == after.size else [str(i + 1) for i in range(after.size)]
    x = np.arange(1, after.size + 1)
    same = before.size == after.size and before.size > 0 and bool(np.allclose(before, after, atol=1e-9))
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=x, y=after, mode="lines", name=f"after ({result.method})",
                             line={"color": "#1f77b4", "width": 1.5}, hovertext=labels))
    fig.add_trace(go.Scatter(x=x, y=before, mode="lines", name="before (nominal kinematics)" +
                             (" — the same: nothing was changed" if same else ""),
                             line={"color": "#d62728", "width": 1, "dash": "dot"}, hovertext=labels))
    if threshold_mm:
        for s in (1, -1):
            fig.add_hline(y=s * threshold_mm, line={"dash": "dash", "color": "#555555", "width": 1})
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 40, "b": 10},
                      title=f"Cable-length error per {'held-out' if where == 'test' else 'training'} sample (mm)",
                      xaxis_title=f"{'held-out' if where == 'test' else 'training'} sample (in file order)",
                      yaxis_title="predicted − measured L (mm)", legend={"orientation": "h", "y": -0.2})
    return _readable(fig)


def accuracy_map_figure(tcp: np.ndarray, sigma: np.ndarray, plane: Sequence[str], height: int = 520) -> go.Figure:
    """The predicted accuracy over the measured poses: calibrated TCP positions (N,3) mm coloured by their
    predicted 1σ position error |σ| (N,3 per axis → norm, mm)."""
    s = np.linalg.norm(np.asarray(sigma, dtype=float), axis=1)
    text = [f"{p}: ±{v:.3f} mm (1σ)" for p, v in zip(plane, s, strict=True)]
    fig = go.Figure(go.Scatter3d(
        x=tcp[:, 0], y=tcp[:, 1], z=tcp[:, 2], mode="markers", hovertext=text, hoverinfo="text",
        marker={"size": 3, "color": s, "colorscale": "Viridis", "cmin": 0.0, "showscale": True,
                "colorbar": {"title": {"text": "1σ (mm)"}, "thickness": 14}}))
    fig.update_layout(height=height, margin={"l": 0, "r": 0, "t": 40, "b": 0}, scene=_scene(tcp),
                      title="Predicted tool-point error (1σ) at the measured poses")
    return fig


def correction_figure(rows: Sequence[int], dq_deg: np.ndarray, uncorrected_mm: Sequence[float],
                      residual_mm: Sequence[float], height: int = 380) -> go.Figure:
    """A compensated program: per target (row of the file), the joint corrections dq1..dq6 (deg) and the tool-point
    miss before (the taught joints on the calibrated robot) and after the correction (mm)."""
    fig = make_subplots(rows=1, cols=2, horizontal_spacing=0.1,
                        subplot_titles=("joint corrections (deg)", "tool-point miss of the intended pose (mm)"))
    x = list(rows)
    for j in range(dq_deg.shape[1]):
        fig.add_trace(go.Scatter(x=x, y=dq_deg[:, j], mode="lines+markers", name=f"q{j + 1}",
                                 line={"color": colour(j), "width": 1}, marker={"size": 4}), row=1, col=1)
    floor = 1e-6  # a log axis: a miss below a nanometre is drawn at 1e-6 mm
    fig.add_trace(go.Scatter(x=x, y=np.maximum(np.asarray(uncorrected_mm, dtype=float), floor), mode="markers",
                             name="taught joints", marker={"color": GREY, "size": 5}), row=1, col=2)
    fig.add_trace(go.Scatter(x=x, y=np.maximum(np.asarray(residual_mm, dtype=float), floor), mode="markers",
                             name="corrected joints", marker={"color": colour(2), "size": 5}), row=1, col=2)
    fig.update_xaxes(title_text="target (row of the file)")
    fig.update_yaxes(title_text="mm", type="log", exponentformat="power", row=1, col=2)  # not "1µ" mm
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 50, "b": 10}, legend={"orientation": "h", "y": -0.25})
    return _readable(fig)


def index_curve_figure(k: Sequence[int], values: Sequence[float], index: str, k_selected: int | None = None,
                       height: int = 320) -> go.Figure:
    """Observability index of the best subset vs k (paper Fig. 2a)."""
    fig = go.Figure(_curve(k, values, index, colour(0)))
    if k_selected is not None:
        fig.add_vline(x=k_selected, line={"dash": "dot", "color": "#d62728"},
                      annotation_text=f"k = {k_selected}", annotation_position="top left")
    fig.update_layout(height=height, margin=MARGIN,
                      title=f"{index} of the best k configurations per plane", xaxis_title="k (per plane)",
                      yaxis_title=index)
    fig.update_yaxes(exponentformat="power")  # O6 ~ 1e-7: "200n" would read as a unit
    return _readable(fig)


def dh_delta_figure(result: CalibrationResult, height: int = 320) -> go.Figure:
    """Calibrated minus nominal DH per parameter (with ±1σ error bars where known)."""
    names, vals, errs = [], [], []
    for kind, unit, sym in (("alpha", "deg", "α"), ("a", "mm", "a"), ("d", "mm", "d"), ("theta", "deg", "θ")):
        for r in result.dh_table:
            names.append(f"{sym}{r.joint} ({unit})")
            vals.append(r.delta(kind))
            s = r.std(kind)
            errs.append(0.0 if s is None else s)
    for r in result.dh_table:  # Hayati's tilts, where the model has one
        if r.beta_deg is not None and (r.beta_deg != 0.0 or r.std_beta_deg is not None):
            names.append(f"β{r.joint} (deg)")
            vals.append(r.delta_beta_deg or 0.0)
            errs.append(r.std_beta_deg or 0.0)
    fig = go.Figure(go.Bar(x=names, y=vals, error_y={"type": "data", "array": errs, "visible": True}))
    fig.update_layout(height=height, margin=MARGIN, title="Change of each DH parameter: calibrated − nominal (±1σ)"
                      + (" — β: joint axis tilt" if any(n.startswith("β") for n in names) else ""),
                      yaxis_title="deg or mm")
    return _readable(fig)


# --------------------------------------------------------------------------------------------- benchmark (Figs. 2–5)


def _bars(methods: Sequence[str], mean: Sequence[float], std: Sequence[float], colours: Sequence[str],
          name: str) -> go.Bar:
    return go.Bar(x=list(methods), y=list(mean), error_y={"type": "data", "array": list(std)},
                  marker_color=list(colours), name=name, showlegend=False)


def _method_colour(run: BenchmarkRun, method: str) -> str:
    """One colour per method in every benchmark figure (grey for 'Before')."""
    return GREY if method == "Before" else colour(methods_in(run.records).index(method))


def _dataset(run: BenchmarkRun) -> str:
    d: str = run.details.get("dataset") or datasets_in(run.records)[-1]
    return d


def fig2(data: Sequence[Mapping[str, Any]]) -> go.Figure:
    """Fig. 2: (a) O6 of the best k configurations per plane, (b) the DE convergence with the exchange optimum."""
    titles = ("(a) O6 of the best k configurations (exchange)", f"(b) DE convergence, k = {data[0]['k']} per plane")
    fig = make_subplots(rows=1, cols=2, subplot_titles=titles)
    for i, d in enumerate(data):
        c = colour(i)
        label = f"D'{i + 1} ({d['plane']})"
        n_gen = len(d["de_history"])
        fig.add_trace(_curve(d["ks"], d["o6"], label, c, legendgroup=label), 1, 1)
        fig.add_trace(go.Scatter(x=list(range(1, n_gen + 1)), y=d["de_history"], mode="lines", name=f"{label} DE",
                                 line={"color": c}, legendgroup=label), 1, 2)
        fig.add_trace(go.Scatter(x=[1, n_gen], y=[d["exchange_value"]] * 2, mode="lines",
                                 name=f"{label} exchange", line={"color": c, "dash": "dot"}, legendgroup=label), 1, 2)
    fig.update_yaxes(type="log", title_text="O6", exponentformat="power")
    fig.update_xaxes(title_text="number of configurations k", row=1, col=1)
    fig.update_xaxes(title_text="DE generation (dotted: exchange optimum)", row=1, col=2)
    fig.update_layout(title="Fig. 2 — measurement configuration selection on the training configurations of "
                            f"D'1–{len(data)} (repeat 0)", height=450)
    return fig


def fig3(run: BenchmarkRun) -> go.Figure:
    """Fig. 3: held-out RMSE, mean |error| and MAX of Before and every method (mean ± std over repeats)."""
    d = _dataset(run)
    s = summarise(run.records)
    methods = [m for m in ["Before", *methods_in(run.records)] if (d, m) in s]
    colours = [_method_colour(run, m) for m in methods]
    fig = make_subplots(rows=1, cols=3, subplot_titles=("(a) RMSE", "(b) Mean |error| (paper: 'STD')",
                                                        "(c) Maximum error"))
    for j, f in enumerate(METRICS):
        fig.add_trace(_bars(methods, [s[(d, m)][f][0] for m in methods], [s[(d, m)][f][1] for m in methods],
                            colours, f.replace("_mm", "")), 1, j + 1)
    n_rep = len({r["repeat"] for r in run.records})
    fig.update_yaxes(title_text="mm")
    fig.update_xaxes(tickangle=-45)
    fig.update_layout(title=f"Fig. 3 — held-out calibration accuracy on {d} (all held-out rows; mean ± std over "
                            f"{n_rep} repeats)", height=450)
    return fig


def fig4(run: BenchmarkRun) -> go.Figure:
    """Fig. 4: (a) training curves (cable RMS per iteration, figure repeat), (b) time per fit."""
    d = _dataset(run)
    fits = run.details.get("fits", {})
    s = summarise(run.records)
    methods = [m for m in methods_in(run.records) if (d, m) in s]
    rep = run.details.get("repeat", 0)
    fig = make_subplots(rows=1, cols=2, subplot_titles=(
        f"(a) training curves: cable RMS on the training data ({d}, repeat {rep})",
        f"(b) time per fit ({d}, mean ± std over repeats)"))
    for m in methods:
        hist = [h for h in fits.get(m, {}).get("history", []) if h.get("cable_rms_mm") is not None]
        if hist:
            fig.add_trace(_curve([h["nit"] for h in hist], [h["cable_rms_mm"] for h in hist], m,
                                 _method_colour(run, m)), 1, 1)
    fig.add_trace(_bars(methods, [s[(d, m)]["time_s"][0] for m in methods], [s[(d, m)]["time_s"][1] for m in methods],
                        [_method_colour(run, m) for m in methods], "time per fit"), 1, 2)
    fig.update_xaxes(title_text="iteration", row=1, col=1)
    fig.update_xaxes(tickangle=-45, row=1, col=2)
    fig.update_yaxes(title_text="cable RMS / mm", row=1, col=1)
    fig.update_yaxes(title_text="s", row=1, col=2)
    fig.update_layout(title=f"Fig. 4 — training curves and time per fit on {d}", height=460)
    return fig


def fig5(run: BenchmarkRun) -> go.Figure:
    """Fig. 5: |cable error| of every held-out row before and after calibration, one panel per method, dotted
    means; rows the calibration flagged as gross glitches are marked ×."""
    d = _dataset(run)
    fits = run.details.get("fits", {})
    methods = [m for m in methods_in(run.records) if "after" in fits.get(m, {})]
    before = np.abs(np.asarray((run.details.get("before") or {}).get("residual_mm", []), dtype=float))
    labels = run.details.get("test_labels")
    x = np.arange(1, before.size + 1)
    x_ends = [1, max(before.size, 1)]
    mean_before = float(before.mean()) if before.size else float("nan")
    titles = []
    for m in methods:
        a = np.abs(np.asarray(fits[m]["after"]["residual_mm"], dtype=float))
        titles.append(f"{m}: mean {a.mean():.3f} mm (before {mean_before:.3f})")
    ncols = min(3, max(len(methods), 1))
    nrows = math.ceil(max(len(methods), 1) / ncols)
    fig = make_subplots(rows=nrows, cols=ncols, subplot_titles=titles or ["(no fits)"], shared_yaxes=True,
                        vertical_spacing=0.3 / nrows)
    flagged_shown = False
    for i, m in enumerate(methods):
        c, row, col = _method_colour(run, m), i // ncols + 1, i % ncols + 1
        after = np.abs(np.asarray(fits[m]["after"]["residual_mm"], dtype=float))
        flagged = np.asarray(fits[m]["after"]["flagged"], dtype=bool)
        fig.add_trace(go.Scatter(x=x, y=before, mode="lines+markers", name="before", hovertext=labels,
                                 line={"color": GREY, "width": 0.8}, marker={"size": 2}, legendgroup="before",
                                 showlegend=i == 0), row, col)
        fig.add_trace(go.Scatter(x=x, y=after, mode="lines+markers", name=m, hovertext=labels,
                                 line={"color": c, "width": 1.2}, marker={"size": 2.5}), row, col)
        if flagged.any():
            fig.add_trace(go.Scatter(x=x[flagged], y=after[flagged], mode="markers", name="flagged glitch",
                                     marker={"symbol": "x", "size": 8, "color": "#000000"}, legendgroup="flagged",
                                     showlegend=not flagged_shown), row, col)
            flagged_shown = True
        for v, cc in ((mean_before, GREY), (float(after.mean()), c)):
            fig.add_trace(go.Scatter(x=x_ends, y=[v, v], mode="lines", line={"color": cc, "dash": "dot", "width": 1},
                                     showlegend=False, hoverinfo="skip"), row, col)
    fig.update_xaxes(title_text="held-out sample", row=nrows)
    fig.update_yaxes(title_text="|cable error| / mm", col=1)
    fig.update_layout(title=f"Fig. 5 — per-sample held-out error before and after calibration on {d} (repeat "
                            f"{run.details.get('repeat', 0)}); dotted: means", height=300 * nrows + 100)
    return fig


def benchmark_figures(run: BenchmarkRun) -> dict[str, tuple[go.Figure, tuple[int, int]]]:
    """name → (figure, PNG size in px) for Figs. 2–5 (Fig. 2 only if its data were computed)."""
    figs: dict[str, tuple[go.Figure, tuple[int, int]]] = {}
    if run.details.get("fig2"):
        figs["fig2"] = (fig2(run.details["fig2"]), (1200, 450))
    figs["fig3"] = (fig3(run), (1300, 450))
    figs["fig4"] = (fig4(run), (1250, 460))
    f5 = fig5(run)
    figs["fig5"] = (f5, (1350, int(f5.layout.height)))
    return figs


def write_benchmark_figures(run: BenchmarkRun, out_dir: Path) -> tuple[dict[str, Path], list[str]]:
    """Figs. 2–5 into ``out_dir`` as ``figN.html`` (interactive) and ``figN.png`` (for documents); returns the
    paths and notes (one line if the PNG export failed — no Chrome/Chromium for kaleido — the HTML is written)."""
    figs = benchmark_figures(run)
    paths = {f"{name}.html": write_html(fig, out_dir / f"{name}.html") for name, (fig, _) in figs.items()}
    pngs = {f"{name}.png": out_dir / f"{name}.png" for name in figs}
    try:
        write_pngs([f for f, _ in figs.values()], list(pngs.values()), [size for _, size in figs.values()])
    except (RuntimeError, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return paths, [f"PNG export skipped ({first}); kaleido needs Chrome or Chromium (Debian: apt-get install "
                       f"chromium, or `make browser`); the HTML figures are written"]
    paths.update(pngs)
    return paths, []
