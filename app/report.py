"""The self-contained HTML calibration report: one file, plotly.js inlined once, works offline."""

from __future__ import annotations

import datetime as _dt
import html
from collections.abc import Mapping
from typing import Any

import pandas as pd
import plotly.graph_objects as go

from . import figures
from .services import dh_frame, metrics_table, test_rmse
from .state import verdict

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2rem auto;max-width:1100px;color:#222}
h1{font-size:1.6rem}h2{font-size:1.2rem;margin-top:2rem;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.85rem;margin:.5rem 0}td,th{border:1px solid #ccc;padding:.25rem .5rem;text-align:right}
th{background:#f4f4f4}td:first-child,th:first-child{text-align:left}
.pass{background:#e6f4ea;border:2px solid #34a853;padding:.8rem;font-weight:600}
.fail{background:#fce8e6;border:2px solid #d93025;padding:.8rem;font-weight:600}
.na{background:#fef7e0;border:2px solid #f9ab00;padding:.8rem}
.meta td{text-align:left}
"""


def _table(df: pd.DataFrame, digits: int = 4) -> str:
    def fmt(v: Any) -> str:
        if v is None or (isinstance(v, float) and v != v):
            return "—"
        if isinstance(v, float):
            return f"{v:.{digits}g}" if abs(v) >= 1e4 or (abs(v) < 1e-3 and v != 0) else f"{v:.{digits}f}"
        return html.escape(str(v))

    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{fmt(v)}</td>" for v in row) + "</tr>" for row in df.itertuples(index=False))
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _fig(fig: go.Figure, first: bool) -> str:
    return str(fig.to_html(full_html=False, include_plotlyjs="inline" if first else False,
                           config={"displaylogo": False, "responsive": True}))


def build_report(result: Mapping[str, Any], *, run: str, session_id: str, operator: str, threshold_mm: float,
                 manifest: Mapping[str, Any] | None = None) -> str:
    """The report as one HTML string (UTF-8), all figures interactive, no network needed to view it."""
    e = html.escape
    t = test_rmse(result)
    ok, sentence = verdict(t, threshold_mm)
    cls = "na" if ok is None else ("pass" if ok else "fail")
    ms = result.get("model_selection") or {}
    meta = pd.DataFrame([
        ("session", session_id), ("operator", operator or "—"), ("robot", result.get("robot")),
        ("run", run), ("method", result.get("method")), ("samples", f"{result.get('n_train')} train, "
                                                                  f"{result.get('n_test')} test"),
        ("anchors", ms.get("anchor")), ("kinematics", ms.get("kinematics")), ("drift order", ms.get("drift_order")),
        ("iterations", f"{result.get('iterations')} ({result.get('message')})"),
        ("time", f"{float(result.get('time_s') or 0):.2f} s"), ("data source", result.get("source")),
        ("robocal", result.get("robocal_version")),
        ("report written", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")),
    ], columns=["", "value"])
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>robocal calibration report — {e(session_id)} / {e(run)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Calibration report: {e(str(result.get('robot', '')))}</h1>",
        f"<div class='{cls}'>{e(sentence)}</div>",
        "<h2>Run</h2>", _table(meta).replace("<table>", "<table class='meta'>"),
        "<h2>Accuracy (cable-length residual)</h2>", _table(metrics_table(result)),
        f"<p>{e(str(result.get('summary', '')))}</p>",
        _fig(figures.residual_figure(result, threshold_mm), True),
    ]
    hist = result.get("history") or []
    if hist:
        parts += ["<h2>Convergence</h2>", _fig(figures.convergence_figure({run: hist}), False)]
    parts += ["<h2>Calibrated DH parameters</h2>",
              "<p>Per joint: calibrated value, change from nominal (delta) and standard deviation (std; "
              "empty where the parameter was fixed). Angles in degrees, lengths in mm.</p>",
              _table(dh_frame(result)), _fig(figures.dh_delta_figure(result), False)]
    ident = result.get("identifiability") or {}
    verdicts = [v for v in ident.get("verdicts", []) if v.get("status") != "identifiable"]
    parts += ["<h2>What the data determine</h2>",
              f"<p>Condition number of the scaled Jacobian: {float(ident.get('condition') or 0):.3g}.</p>"]
    if verdicts:
        parts.append(_table(pd.DataFrame([{"parameter": v["name"], "status": v["status"], "reason": v["reason"]}
                                          for v in verdicts])))
    else:
        parts.append("<p>All parameters are identifiable from these data.</p>")
    fixed = result.get("fixed_parameters") or []
    if fixed:
        parts.append("<p>Kept at nominal: " + e(", ".join(str(d["name"]) for d in fixed)) + ".</p>")
    issues = result.get("data_issues") or []
    if issues:
        n_ex = sum(1 for i in issues if i.get("excluded"))
        parts += ["<h2>Data issues</h2>", f"<p>{len(issues)} issues found on import, {n_ex} rows excluded.</p>",
                  _table(pd.DataFrame(issues[:200]))]
    if result.get("selected_rows"):
        obs = result.get("observability") or {}
        parts += ["<h2>Measurement configuration selection</h2>",
                  f"<p>{len(result['selected_rows'])} configurations selected by {e(str(obs.get('index')))} "
                  f"({e(str(obs.get('method')))}), value {float(obs.get('value') or 0):.4g}.</p>"]
    parts.append("</body></html>")
    return "\n".join(parts)
