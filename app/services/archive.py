"""The archive page and the demo session."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import sessions as store
from robocal import report as rpt

from ..demo import DEMO_ID
from ..state import (
    PlaneSpec,
    WizardState,
    graded_threshold,
)
from .results import typed_result
from .session import load_state, session_choices

# -------------------------------------------------------------------------------------------------- archive
_SUMMARY_CACHE: dict[tuple[str, int], dict[str, Any]] = {}


def _run_summary(session: store.Session, run: str) -> dict[str, Any] | None:
    p = session.results_dir / f"{run}.json"
    try:
        key = (str(p), p.stat().st_mtime_ns)
    except OSError:
        return None
    hit = _SUMMARY_CACHE.get(key)
    if hit is None:
        try:
            r = typed_result(store.load_result(session, run), run)
        except (OSError, ValueError):
            return None
        hit = {"run": run, "method": r.method, "test_rmse_mm": r.test_rmse_mm, "before_rmse_mm": r.before_rmse_mm,
               "threshold_mm": r.acceptance.threshold_mm if r.acceptance is not None else None,
               "setup_problem": rpt.outcome(r).kind == rpt.SETUP}
        _SUMMARY_CACHE[key] = hit
    return hit


def archive_rows(root: str | Path | None = None) -> list[dict[str, Any]]:
    """One row per session: id, status, created, operator, robot, data, runs, best test RMSE, acceptance."""
    rows = []
    for e in session_choices(root):
        row: dict[str, Any] = {"id": e["id"], "status": e.get("status"), "created": e.get("created"),
                               "operator": e.get("operator"), "robot": e.get("robot"), "data": None, "runs": "",
                               "best test RMSE (mm)": None, "acceptance": "—", "error": e.get("error")}
        if e.get("error"):
            rows.append(row)
            continue
        session = store.Session(e["id"], Path(e["path"]))
        try:
            state = load_state(session)
        except (OSError, ValueError) as exc:
            row["error"] = str(exc)
            rows.append(row)
            continue
        row["data"] = f"upload {state.upload_file}" if state.source == "upload" and state.upload_file else \
            f"{e.get('n_samples') or 0} captured samples"
        sums = [s for s in (_run_summary(session, r) for r in e.get("runs", [])) if s is not None]
        row["runs"] = ", ".join(str(s["run"]) for s in sums)
        scored = [s for s in sums if s["test_rmse_mm"] is not None]
        if scored:
            best = min(scored, key=lambda s: float(s["test_rmse_mm"]))
            thr = graded_threshold({"acceptance": {"threshold_mm": best["threshold_mm"]}}, state.threshold_mm)
            ok, _ = rpt.acceptance(float(best["test_rmse_mm"]), thr)
            row["best test RMSE (mm)"] = round(float(best["test_rmse_mm"]), 4)
            row["acceptance"] = "NOT ACCEPTED (set-up problem)" if ok and best["setup_problem"] else \
                "PASS" if ok else "FAIL"
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------------------------------- demo


def ensure_demo_session(root: str | Path | None = None, n_per_plane: int = 40) -> store.Session:
    """A session with samples captured on the simulated rig (seed 0), planes confirmed: the wizard can go
    straight to selection and calibration. Idempotent: a demo interrupted while being written is completed
    (pose ids), a complete one is left as it is."""
    from robocal.sim import make_rig

    rig = make_rig(0)
    try:
        session = store.open_session(DEMO_ID, root)
    except FileNotFoundError:
        planes = tuple(PlaneSpec(p.label, p.tilt_deg) for p in rig.planes)
        state = WizardState(operator="demo", robot=rig.nominal.to_dict(), source="sim", planes_confirmed=True,
                            planes=planes)
        try:
            session = store.create_session(root, session_id=DEMO_ID, operator=state.operator, robot=rig.nominal,
                                           planes=[p.to_dict() for p in planes], notes="simulated demo data (seed 0)")
        except FileExistsError:  # created concurrently
            session = store.open_session(DEMO_ID, root)
        else:
            store.update_manifest(session, wizard=state.wizard_dict())
    status = store.read_manifest(session)["status"]
    if status not in ("new", "capturing"):
        return session
    done = store.done_pose_ids(session)
    ds, _ = rig.dataset(n_per_plane, seed=1)
    t0 = 1_700_000_000.0
    for i in range(len(ds)):
        pid = f"demo-{i + 1:04d}"
        if pid not in done:
            store.append_sample(session, ds.q_deg[i], float(ds.L_mm[i]), float(ds.D_mm[i]), str(ds.plane[i]),
                                timestamp=t0 + i, source="simulated rig (seed 0)", pose_id=pid)
    store.mark_captured(session)
    return session
