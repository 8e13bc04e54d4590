"""The self-contained HTML calibration report: one file, plotly.js inlined once, works offline.

Text and tables come from the shared renderer (:func:`robocal.report.render_html`); this module adds the page
around them and the interactive figures (:mod:`app.figures`) at the end of their sections.
"""

from __future__ import annotations

import datetime as _dt
import html
from collections.abc import Mapping, Sequence
from typing import Any

import plotly.graph_objects as go

from robocal.render import HTML_CSS
from robocal.report import render_html
from robocal.result import CalibrationResult

from . import figures
from .advice import NextMeasurement

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2rem auto;max-width:1100px;color:#222}
h1{font-size:1.6rem}h2{font-size:1.2rem;margin-top:2rem;border-bottom:1px solid #ddd}
"""


def _fig(fig: go.Figure, first: bool) -> str:
    return str(fig.to_html(full_html=False, include_plotlyjs="inline" if first else False,
                           config={"displaylogo": False, "responsive": True}))


def _advice_html(why: Sequence[str], plan: NextMeasurement | None, comparison: str | None) -> list[str]:
    """The wizard's additions to the verdict: the MCS comparison, why no correction is supported, the next
    measurement planned (its poses are the Results page's POSES.csv download)."""
    e = html.escape
    out = []
    if comparison:
        out.append(f"<p>{e(comparison)}</p>")
    if why:
        out.append("<h3>Why no correction is supported</h3><ul>" + "".join(f"<li>{e(w)}</li>" for w in why) + "</ul>")
    if plan is not None:
        out.append(f"<h3>Next measurement, planned</h3><p>{e(plan.sentence())} The {len(plan.plan.q_deg)} poses are "
                   "the POSES.csv download of the wizard's Results page.</p>")
    return out


def build_report(result: Mapping[str, Any] | CalibrationResult, *, run: str, session_id: str, operator: str,
                 threshold_mm: float, manifest: Mapping[str, Any] | None = None, why: Sequence[str] = (),
                 plan: NextMeasurement | None = None, comparison: str | None = None) -> str:
    """The report as one HTML string (UTF-8), all figures interactive, no network needed to view it. ``threshold_mm``:
    the threshold the run was graded against; ``why``, ``plan``, ``comparison``: see :func:`_advice_html`."""
    typed = result if isinstance(result, CalibrationResult) else CalibrationResult.from_json(result, f"run {run}")
    plain = typed.to_json() if isinstance(result, CalibrationResult) else result  # convergence_figure reads the dict
    figs: dict[str, list[str]] = {"verdict": _advice_html(why, plan, comparison),
                                  "accuracy": [_fig(figures.residual_figure(typed, threshold_mm), True)]}
    if typed.corrected:
        figs["dh"] = [_fig(figures.dh_delta_figure(typed), False)]
    if plain.get("history"):
        figs["run"] = ["<h3>Convergence</h3>", _fig(figures.convergence_figure({run: plain["history"]}), False)]
    facts = (("session", session_id), ("operator", operator or "—"),
             ("report written", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")))
    body = render_html(typed, run=run, threshold_mm=threshold_mm, facts=facts, figures=figs)
    title = html.escape(f"Calibration report — {session_id} / {run} (robocal)")
    return "\n".join(["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
                      f"<title>{title}</title><style>{_CSS}{HTML_CSS}</style></head><body>", body, "</body></html>"])
