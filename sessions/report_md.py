"""Markdown documents of the Rerun recording: the calibrated DH table and the run report of a RESULT.json dict
(``runs/<run>/dh``, ``runs/<run>/report``) — both from the shared renderer (:mod:`robocal.report`) — and the
session's info page. Pure functions, no rerun import.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from robocal.render import Document, md_escape, to_markdown
from robocal.report import document
from robocal.result import CalibrationResult, RecordError


def _typed(run: str, result: Mapping[str, Any]) -> CalibrationResult | str:
    """The typed result, or why it cannot be read (one line)."""
    try:
        return CalibrationResult.from_json(result, where=f"run {run}")
    except RecordError as exc:
        return str(exc)


def dh_markdown(run: str, result: Mapping[str, Any]) -> str:
    """The calibrated DH table of a RESULT.json dict as markdown (nominal, calibrated, change, 1σ per parameter:
    the ``dh`` section of :func:`robocal.report.document`)."""
    r = _typed(run, result)
    title = f"Calibrated DH — run `{run}`"
    if isinstance(r, str):
        return f"# {title}\n\n_No DH table in this result ({md_escape(r)})._\n"
    sec = document(r, run=run).section("dh")
    assert sec is not None
    return to_markdown(Document(title, (sec,)))


def report_markdown(run: str, result: Mapping[str, Any]) -> str:
    """The run report of a RESULT.json dict as markdown (:func:`robocal.report.document`, every section but the
    DH table, which :func:`dh_markdown` shows); a result that cannot be read says why."""
    r = _typed(run, result)
    if isinstance(r, str):
        return f"# Run `{run}`\n\n_This result cannot be shown: {md_escape(r)}._\n"
    doc = document(r, run=run)
    return to_markdown(Document(doc.title, tuple(s for s in doc.sections if s.key != "dh")))


def session_markdown(
    session_id: str | None, manifest: Mapping[str, Any], robot_name: str | None, plane_labels: Sequence[Any]
) -> str:
    """The ``session/info`` document: id, created, operator, status, robot, planes, devices."""
    lines = ["# Session", ""]
    if session_id is not None:
        lines.append(f"- **id**: `{session_id}`")
    for key in ("created", "operator", "status"):
        if manifest.get(key):
            lines.append(f"- **{key}**: {md_escape(manifest[key])}")
    if robot_name is not None:
        lines.append(f"- **robot**: {md_escape(robot_name)}")
    if plane_labels:
        lines.append("- **planes**: " + ", ".join(md_escape(lb) for lb in plane_labels))
    devices = manifest.get("devices")
    if devices:
        lines.append(f"- **devices**: `{md_escape(devices)}`")
    return "\n".join(lines) + "\n"
