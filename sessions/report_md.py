"""Markdown renderings of a session's results, as shown in the Rerun recording (``runs/<run>/dh``,
``runs/<run>/report``): the calibrated DH table and the run report of a RESULT.json dict.

Kept apart from the recording (:mod:`sessions.recorder`) so that one shared result renderer can replace it;
pure functions of plain dicts, no rerun import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from robocal.kinematics import RobotModel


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


def session_markdown(
    session_id: str | None, manifest: Mapping[str, Any], robot_name: str | None, plane_labels: Sequence[Any]
) -> str:
    """The ``session/info`` document: id, created, operator, status, robot, planes, devices."""
    lines = ["# Session", ""]
    if session_id is not None:
        lines.append(f"- **id**: `{session_id}`")
    for key in ("created", "operator", "status"):
        if manifest.get(key):
            lines.append(f"- **{key}**: {_md_escape(manifest[key])}")
    if robot_name is not None:
        lines.append(f"- **robot**: {_md_escape(robot_name)}")
    if plane_labels:
        lines.append("- **planes**: " + ", ".join(_md_escape(lb) for lb in plane_labels))
    devices = manifest.get("devices")
    if devices:
        lines.append(f"- **devices**: `{_md_escape(devices)}`")
    return "\n".join(lines) + "\n"
