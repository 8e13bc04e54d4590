"""Results: stored runs as typed results, tables, downloads, the glitches with their lines, what the selection cost."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

import sessions as store
from robocal import report as rpt
from robocal.data import Dataset
from robocal.kinematics import RobotModel
from robocal.render import Table
from robocal.result import CalibrationResult, DataIssueRecord
from sessions.store import jsonable

from ..state import (
    MIN_SAMPLES,
    graded_threshold,
)


# -------------------------------------------------------------------------------------------------- results
def list_results(session: store.Session) -> list[str]:
    return store.list_runs(session)


def load_result(session: store.Session, run: str) -> dict[str, Any]:
    return store.load_result(session, run)


def typed_result(result: Mapping[str, Any] | CalibrationResult, run: str = "RESULT") -> CalibrationResult:
    """The typed result (:class:`robocal.result.CalibrationResult`); ValueError naming ``results/<run>.json`` and
    the key when the dictionary is not a readable RESULT.json."""
    if isinstance(result, CalibrationResult):
        return result
    return CalibrationResult.from_json(result, where=f"results/{run}.json")


def table_frame(table: Table) -> pd.DataFrame:
    """A renderer table as a DataFrame (headers with units, cells as formatted text: no None)."""
    return pd.DataFrame(list(table.rows), columns=table.headers)


def metrics_table(result: Mapping[str, Any] | CalibrationResult) -> pd.DataFrame:
    """Cable-length error before and after (mm) — :func:`robocal.report.metrics_table`."""
    return table_frame(rpt.metrics_table(typed_result(result)))


def dh_frame(result: Mapping[str, Any] | CalibrationResult) -> pd.DataFrame:
    """The DH parameters: nominal, calibrated, change, 1σ, status (deg, mm) — :func:`robocal.report.dh_table`."""
    return table_frame(rpt.dh_table(typed_result(result)))


def load_typed_results(session: store.Session) -> tuple[list[tuple[str, CalibrationResult]], dict[str, str]]:
    """The session's readable runs (oldest first) and, per unreadable run, why (one line)."""
    runs: list[tuple[str, CalibrationResult]] = []
    bad: dict[str, str] = {}
    for run in store.list_runs(session):
        try:
            runs.append((run, typed_result(store.load_result(session, run), run)))
        except (OSError, ValueError) as exc:
            bad[run] = str(exc)
    return runs, bad


def runs_table(session: store.Session, threshold_mm: float,
               runs: Sequence[tuple[str, CalibrationResult]] | None = None) -> pd.DataFrame:
    """One row per readable run (``runs``: already loaded ones): method, outcome, before/held-out RMSE, acceptance
    (as graded when the run finished, against the threshold shown), kinematics, solver, time —
    :func:`robocal.report.runs_table`."""
    runs = load_typed_results(session)[0] if runs is None else runs
    frames = []
    for name, r in runs:
        thr = graded_threshold(r, threshold_mm)
        df = table_frame(rpt.runs_table([(name, r)], thr))
        df.insert(list(df.columns).index("acceptance") + 1, "threshold (mm)", f"{thr:.3f}")
        frames.append(df)
    if not frames:
        return table_frame(rpt.runs_table([], threshold_mm))
    return pd.concat(frames, ignore_index=True)


def result_json_bytes(result: Mapping[str, Any]) -> bytes:
    return (json.dumps(jsonable(result), indent=2, allow_nan=False) + "\n").encode("utf-8")


def calibrated_robot(result: Mapping[str, Any] | CalibrationResult, nominal: RobotModel, run: str) -> RobotModel:
    return typed_result(result, run).calibrated_robot(f"{nominal.name} calibrated ({run})", nominal.home_deg)


def robot_json_bytes(result: Mapping[str, Any] | CalibrationResult, nominal: RobotModel, run: str) -> bytes:
    return (json.dumps(calibrated_robot(result, nominal, run).to_dict(), indent=2) + "\n").encode("utf-8")


def predictions_csv_bytes(result: Mapping[str, Any] | CalibrationResult, ds: Dataset) -> bytes:
    """Per sample: measured and predicted L and D with the calibrated model, residuals, and train/test role."""
    from robocal.predict import predict_rows

    typed = typed_result(result)
    df = predict_rows(typed.to_json() if isinstance(result, CalibrationResult) else dict(result), ds)
    role = np.full(len(ds), "unused", dtype=object)
    keyset = {(r.sheet or "", r.row): "train" for r in typed.train_rows}
    keyset.update({(r.sheet or "", r.row): "test" for r in typed.test_rows})
    for i, (sh, rw) in enumerate(zip(ds.sheet.tolist(), ds.row.tolist(), strict=True)):
        role[i] = keyset.get((str(sh), int(rw)), "unused")
    df["role"] = role
    return df.to_csv(index=False).encode("utf-8")


def min_samples_message(n: int) -> str:
    return f"{n} valid samples; at least {MIN_SAMPLES} are needed to calibrate (20 % are held out for the test)"



def glitch_table(glitches: Sequence[Mapping[str, Any] | DataIssueRecord]) -> pd.DataFrame:
    """The gross reading errors after the fit (``data_issues`` entries of kind glitch): where, plane, cable error,
    how far off, the pose — :func:`robocal.report.glitch_table`."""
    issues = [g if isinstance(g, DataIssueRecord) else DataIssueRecord.from_json(g, f"data_issues[{i}]")
              for i, g in enumerate(glitches)]
    return table_frame(rpt.glitch_table(issues))


# ------------------------------------------------------------------------------------------ results page
def line_map(ds: Dataset) -> dict[tuple[str, int], int]:
    """(sheet, 1-based data row) → the line the user's spreadsheet or editor shows (header counted)."""
    return {(str(s), int(r)): int(n) for s, r, n in zip(ds.sheet.tolist(), ds.row.tolist(), ds.line.tolist(),
                                                        strict=True)}


def with_lines(issues: Sequence[Mapping[str, Any]], lines: Mapping[tuple[str, int], int]) -> list[dict[str, Any]]:
    """``data_issues`` entries with ``line`` filled in from the session's data where the result has none (the
    results written before calibrate() recorded ``line`` carry only the data row)."""
    out = []
    for i in issues:
        d = dict(i)
        if d.get("line") is None and int(d.get("row") or 0) > 0:
            n = lines.get((str(d.get("sheet") or ""), int(d["row"])))
            if n is not None:
                d["line"] = n
        out.append(d)
    return out


def _with_line(issue: DataIssueRecord, lines: Mapping[tuple[str, int], int]) -> DataIssueRecord:
    """:func:`with_lines` of one typed issue."""
    if issue.line is None and issue.row > 0:
        n = lines.get((issue.sheet or "", issue.row))
        if n is not None:
            return replace(issue, line=n)
    return issue


def fit_glitches(result: Mapping[str, Any] | CalibrationResult,
                 lines: Mapping[tuple[str, int], int]) -> list[DataIssueRecord]:
    """The gross reading errors found after the fit (kind glitch with a part), with the file's lines."""
    return [_with_line(i, lines) for i in typed_result(result).glitches]


def import_issues(result: Mapping[str, Any] | CalibrationResult,
                  lines: Mapping[tuple[str, int], int]) -> list[DataIssueRecord]:
    """What import and plane screening found (every issue but the fit-time glitches), with the file's lines."""
    return [_with_line(i, lines) for i in typed_result(result).import_issues]


def remeasure_poses(glitches: Sequence[DataIssueRecord]) -> list[Any]:
    """The poses of fit-time glitches as poses to capture again (drivers' Pose; ids ``remeasure-<plane>-<line>``)."""
    from drivers import Pose

    out = []
    for g in glitches:
        if g.q_deg is None or not g.plane:
            continue
        at = g.line if g.line is not None else g.row
        pid = re.sub(r"[^A-Za-z0-9_.-]", "_", f"remeasure-{g.plane}-{g.sheet + '-' if g.sheet else ''}{at}")
        out.append(Pose(pid, str(g.plane), tuple(float(v) for v in g.q_deg)))
    return out


@dataclass(frozen=True)
class SelectionCost:
    """An MCS run next to the same method on all samples: the cable RMSE of both (mm) on the same held-out samples
    — those neither run flags as a gross reading error (each run's ``metrics.test`` leaves out the glitches *it*
    flags, so those two numbers would not compare; ``test_all`` keeps the glitches, which then decide it) — and the
    difference."""

    reference_run: str
    n_selected: int
    n_all: int
    n_test: int
    selected_mm: float
    all_mm: float

    @property
    def cost_mm(self) -> float:
        """> 0: the selection cost accuracy; < 0: it gained."""
        return self.selected_mm - self.all_mm

    def sentence(self) -> str:
        head = (f"With all {self.n_all} training samples (run {self.reference_run}) the error on the {self.n_test} "
                f"held-out samples that neither run flags as a gross error is {self.all_mm:.3f} mm; with the "
                f"{self.n_selected} selected poses it is {self.selected_mm:.3f} mm")
        if abs(self.cost_mm) < 0.0005:
            return head + ": the selection cost nothing here."
        if self.cost_mm > 0:
            return head + f": the selection cost {self.cost_mm:.3f} mm here."
        return head + f": the selection gained {-self.cost_mm:.3f} mm here."


def selection_cost(session: store.Session, result: Mapping[str, Any] | CalibrationResult) -> SelectionCost | None:
    """For an MCS run with an all-samples reference run (``all_samples_run``): the comparison; else None."""
    mine = typed_result(result)
    ref = mine.all_samples_run
    if ref is None or ref not in store.list_runs(session):
        return None
    try:
        other = typed_result(store.load_result(session, ref), ref)
    except (OSError, ValueError):
        return None

    def held_out(r: CalibrationResult) -> dict[tuple[str, int], float]:
        if r.residuals.evaluated_on != "test" or len(r.test_rows) != len(r.residuals.after_mm):
            return {}
        return {(t.sheet or "", t.row): float(v) for t, v in zip(r.test_rows, r.residuals.after_mm, strict=True)
                if v is not None and np.isfinite(v)}

    a, b = held_out(mine), held_out(other)
    common = sorted(set(a) & set(b))
    if not common:
        return None
    rms_a = float(np.sqrt(np.mean([a[k] ** 2 for k in common])))
    rms_b = float(np.sqrt(np.mean([b[k] ** 2 for k in common])))
    return SelectionCost(ref, mine.n_train, other.n_train, len(common), rms_a, rms_b)


def run_label(session: store.Session, run: str) -> str:
    """``ampc-mcs-2 · AMPC (M8) · kinematics corrected`` for the run picker (the name alone if unreadable)."""
    try:
        r = typed_result(store.load_result(session, run), run)
    except (OSError, ValueError):
        return f"{run} · damaged"
    return f"{run} · {rpt.method_label(r.method)} · {rpt.outcome(r).label}"
