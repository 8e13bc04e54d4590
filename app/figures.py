"""Plotly figures of the wizard (pure functions of data; no streamlit), also used in the HTML report."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from robocal.data import Dataset
from robocal.kinematics import RobotModel
from robocal.problem import fit_plane_svd

from .services import tcp_points
from .state import PlaneSpec

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _color(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def _patch(points: np.ndarray, normal_hint: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A rectangle (2×2 grid) on the best-fit plane covering ``points`` (M,3), 10 % margin."""
    if points.shape[0] < 3:
        return None
    n, _ = fit_plane_svd(points, normal_hint)
    c = points.mean(axis=0)
    e1 = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    u, v = (points - c) @ e1, (points - c) @ e2
    du, dv = 0.1 * (np.ptp(u) + 1.0), 0.1 * (np.ptp(v) + 1.0)
    us = np.array([u.min() - du, u.max() + du])
    vs = np.array([v.min() - dv, v.max() + dv])
    grid = c + us[:, None, None] * e1 + vs[None, :, None] * e2
    return grid[..., 0], grid[..., 1], grid[..., 2]


def tcp_figure(ds: Dataset, robot: RobotModel, planes: Sequence[PlaneSpec] = (),
               selected: np.ndarray | None = None, excluded: np.ndarray | None = None,
               height: int = 520) -> go.Figure:
    """Captured TCP points (nominal kinematics) coloured by plane, the planes fitted to the dial contact points,
    excluded samples as grey crosses and selected poses as large rings."""
    fig = go.Figure()
    tcp, contact = tcp_points(ds, robot)
    hint = {p.label: np.array(p.normal()) for p in planes}
    excl = np.zeros(len(ds), dtype=bool) if excluded is None else np.asarray(excluded, dtype=bool)
    for i, lab in enumerate(ds.planes):
        m = (ds.plane == lab) & ~excl
        col = _color(i)
        if m.any():
            fig.add_trace(go.Scatter3d(
                x=tcp[m, 0], y=tcp[m, 1], z=tcp[m, 2], mode="markers", name=f"{lab} ({int(m.sum())})",
                marker={"size": 2.5, "color": col}, hovertext=[f"row {r}" for r in ds.row[m]], hoverinfo="text",
            ))
        pt = _patch(contact[m], hint.get(lab, np.array([0.0, 0.0, 1.0]))) if m.sum() >= 3 else None
        if pt is not None:
            fig.add_trace(go.Surface(x=pt[0], y=pt[1], z=pt[2], showscale=False, opacity=0.25,
                                     colorscale=[[0, col], [1, col]], name=f"plane {lab}", hoverinfo="name",
                                     showlegend=False))
    if excl.any():
        fig.add_trace(go.Scatter3d(x=tcp[excl, 0], y=tcp[excl, 1], z=tcp[excl, 2], mode="markers",
                                   name=f"excluded ({int(excl.sum())})",
                                   marker={"size": 3, "color": "#888888", "symbol": "x"}))
    if selected is not None and len(selected):
        s = np.asarray(selected, dtype=np.int64)
        fig.add_trace(go.Scatter3d(x=tcp[s, 0], y=tcp[s, 1], z=tcp[s, 2], mode="markers",
                                   name=f"selected poses ({s.size})",
                                   marker={"size": 6, "color": "rgba(0,0,0,0)",
                                           "line": {"color": "#000000", "width": 3}, "symbol": "circle-open"}))
    fig.update_layout(height=height, margin={"l": 0, "r": 0, "t": 30, "b": 0},
                      scene={"xaxis_title": "x (mm)", "yaxis_title": "y (mm)", "zaxis_title": "z (mm)",
                             "aspectmode": "data"},
                      legend={"orientation": "h"}, title="TCP points (nominal kinematics) and fitted planes")
    return fig


PHASE_NAMES = {"setup": "set-up fit", "weights": "noise model", "solve": "final solve"}
PHASE_FILL = {"setup": "rgba(31,119,180,0.07)", "weights": "rgba(255,127,14,0.08)", "solve": "rgba(44,160,44,0.08)"}


def _phase_spans(recs: Sequence[Mapping[str, Any]]) -> list[tuple[str, int, int]]:
    """(phase, first step, last step) runs of consecutive records with the same phase."""
    spans: list[tuple[str, int, int]] = []
    for r in recs:
        ph, k = str(r.get("phase") or "solve"), int(r.get("step", r.get("nit", 0)))
        if spans and spans[-1][0] == ph:
            spans[-1] = (ph, spans[-1][1], k)
        else:
            spans.append((ph, k, k))
    return spans


def convergence_figure(records: Mapping[str, Sequence[Mapping[str, Any]]], height: int = 380) -> go.Figure:
    """Weighted misfit (log) and training cable RMS (mm) per step, one line per run. A step is one solver
    iteration of any phase of the run (set-up fit, noise model, final solve: shaded and labelled for the first
    run), numbered across the phases. Records: the worker's (``step``, ``phase``, ``cost``, ``cable_rms_mm``) or
    RESULT.json ``history`` entries (``nit``, ``cost``, ``block_rms``)."""
    fig = make_subplots(rows=1, cols=2, horizontal_spacing=0.1,
                        subplot_titles=("weighted misfit (log scale)", "cable-length error on the training samples, "
                                        "RMS (mm)"))
    shaded = False
    for i, (run, recs) in enumerate(records.items()):
        if not recs:
            continue
        it = [int(r.get("step", r.get("nit", 0))) for r in recs]
        cost = [max(float(r["cost"]), 1e-300) for r in recs]
        rms = [float(r["cable_rms_mm"]) if "cable_rms_mm" in r else
               float((r.get("block_rms") or {}).get("cable", np.nan)) for r in recs]
        col = _color(i)
        fig.add_trace(go.Scatter(x=it, y=cost, mode="lines+markers", name=run, line={"color": col},
                                 marker={"size": 4}, hovertemplate="step %{x}: %{y:.4g}<extra>" + run + "</extra>"),
                      row=1, col=1)
        fig.add_trace(go.Scatter(x=it, y=rms, mode="lines+markers", name=run, line={"color": col},
                                 marker={"size": 4}, showlegend=False,
                                 hovertemplate="step %{x}: %{y:.4f} mm<extra>" + run + "</extra>"), row=1, col=2)
        if not shaded and any("phase" in r for r in recs):
            shaded = True
            for ph, a, b in _phase_spans(recs):
                for c in (1, 2):
                    fig.add_vrect(x0=a - 0.5, x1=b + 0.5, fillcolor=PHASE_FILL.get(ph, "rgba(0,0,0,0.04)"),
                                  line_width=0, layer="below", row=1, col=c,
                                  annotation_text=PHASE_NAMES.get(ph, ph) if c == 1 else None,
                                  annotation_position="top left", annotation_font_size=11)
    fig.update_yaxes(type="log", row=1, col=1)
    fig.update_yaxes(title_text="mm", row=1, col=2)
    fig.update_xaxes(title_text="step (all phases of the run)")
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 50, "b": 10}, uirevision="convergence",
                      legend={"orientation": "h", "y": -0.2})
    return fig


def residual_figure(result: Mapping[str, Any], threshold_mm: float | None = None, height: int = 380) -> go.Figure:
    """Paper Fig. 5: cable-length residual per evaluation sample, before (nominal) and after calibration."""
    res = result.get("residuals") or {}
    before = np.asarray(res.get("before_mm") or [], dtype=float)
    after = np.asarray(res.get("after_mm") or [], dtype=float)
    where = res.get("evaluated_on", "test")
    rows = result.get("test_rows") if where == "test" else result.get("train_rows")
    labels = [f"{r.get('sheet', '')}!{r['row']}".lstrip("!") for r in rows] if isinstance(rows, list) and \
        len(rows) == after.size else [str(i + 1) for i in range(after.size)]
    x = np.arange(1, after.size + 1)
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=x, y=before, mode="lines", name="before (nominal kinematics)",
                             line={"color": "#d62728", "width": 1}, hovertext=labels))
    fig.add_trace(go.Scatter(x=x, y=after, mode="lines", name=f"after ({result.get('method', '')})",
                             line={"color": "#1f77b4", "width": 1}, hovertext=labels))
    if threshold_mm:
        for s in (1, -1):
            fig.add_hline(y=s * threshold_mm, line={"dash": "dash", "color": "#555555", "width": 1})
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 40, "b": 10},
                      title=f"cable-length error per {where} sample (mm)", xaxis_title=f"{where} sample",
                      yaxis_title="predicted − measured L (mm)", legend={"orientation": "h"})
    return fig


def index_curve_figure(k: Sequence[int], values: Sequence[float], index: str, k_selected: int | None = None,
                       height: int = 320) -> go.Figure:
    """Observability index of the best subset vs k (paper Fig. 2a)."""
    fig = go.Figure(go.Scatter(x=list(k), y=list(values), mode="lines+markers", name=index))
    if k_selected is not None:
        fig.add_vline(x=k_selected, line={"dash": "dot", "color": "#d62728"},
                      annotation_text=f"k = {k_selected}", annotation_position="top left")
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 40, "b": 10},
                      title=f"{index} of the best k configurations per plane", xaxis_title="k (per plane)",
                      yaxis_title=index)
    return fig


def dh_delta_figure(result: Mapping[str, Any], height: int = 320) -> go.Figure:
    """Calibrated minus nominal DH per parameter (with ±1σ error bars where known)."""
    rows = result.get("dh_table") or []
    names, vals, errs = [], [], []
    for key, unit in (("alpha", "deg"), ("a", "mm"), ("d", "mm"), ("theta_offset", "deg")):
        for r in rows:
            names.append(f"{key.split('_')[0]}{r['joint']} ({unit})")
            vals.append(r.get(f"delta_{key}_{unit}", 0.0))
            s = r.get(f"std_{key}_{unit}")
            errs.append(s if isinstance(s, (int, float)) else 0.0)
    fig = go.Figure(go.Bar(x=names, y=vals, error_y={"type": "data", "array": errs, "visible": True}))
    fig.update_layout(height=height, margin={"l": 10, "r": 10, "t": 40, "b": 10},
                      title="calibrated − nominal DH (±1σ)", yaxis_title="deg or mm")
    return fig
