"""App targets (issue 13.8): MCS 100 per plane on HSR-P ≤ 2 s in the app, calibration click-to-done ≤ 3 s; plus the
step responses and the live plot's redraw rate. Writes docs/benchmarks-app.md.

Two measurements of the same paths:

* in the app's process, without a browser: ``app.services.compute_selection`` (what "Compute the selection" runs:
  the model choice, then ``robocal.mcs.select``) on the raw HSR-P workbook, the model cache emptied before each
  repeat; then the calibration as "Run calibration" starts it (``app.worker`` with ``services.run_specs``: the MCS
  run and the all-samples run of issue 13.3), once right after the selection (its model choice reused) and once
  with the cache emptied (the choice made in the run). Median of ``--repeat`` repeats.
* in Debian's Chromium (Playwright): the e2e HSR-P walk (click → shown / click → finished, as a user waits) and the
  demo comparison (live plot redraw rate). ``--no-browser`` skips it.

    .venv/bin/python benchmarks/bench_app.py [--repeat 3] [--no-browser]

The machine is shared (2 cores, other agents): the load average is written next to the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from robocal.threads import blas_thread_env, limit_blas_threads

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-app.md"
HSRP = REPO.parent / "shared" / "data" / "HSR-P.xlsx"


def in_process(repeat: int) -> dict[str, Any]:
    """Selection and calibration through the app's services and worker (no streamlit, no browser)."""
    limit_blas_threads(1)
    from app import model_cache, services, worker
    from app.state import WizardState, default_planes
    from robocal.io import load_dataset_bytes

    with tempfile.TemporaryDirectory() as d:
        os.environ["ROBOCAL_DATA"] = d
        ds = load_dataset_bytes(HSRP.read_bytes(), "HSR-P.xlsx")
        planes = tuple(services.PlaneSpec(lab, p.tilt_deg) for lab, p in zip(ds.planes, default_planes(), strict=True))
        st = WizardState(operator="bench", planes=planes, planes_confirmed=True, select_enabled=True, select_k=100)
        session, st = services.create_wizard_session(st)
        st = services.import_upload(session, "HSR-P.xlsx", HSRP.read_bytes())[0]
        st = services.save_fields(session, select_enabled=True, select_k=100)
        loaded = services.load_session_data(session, st)
        assert loaded is not None
        act = services.active_dataset(loaded, st.excluded)
        robot = st.robot_model()
        sel_s, choice_s, main_s, all_s, cold_main_s, cold_all_s, warm_s = [], [], [], [], [], [], []
        for _ in range(repeat):
            # as the Select page does it: the model choice prefetched while the operator reads the page
            model_cache.clear()
            services.prefetch_model_choice(act, robot, st)
            model_cache.get(act, robot, services.build_options(st, "lm", select=True), timeout=600)
            t0 = time.perf_counter()
            services.compute_selection(act, robot, st)
            warm_s.append(time.perf_counter() - t0)
            model_cache.clear()
            t0 = time.perf_counter()
            sel = services.compute_selection(act, robot, st)
            sel_s.append(time.perf_counter() - t0)
            choice_s.append(sel["time_s"]["model_choice"])
            services.save_selection(session, sel)
            for cold, main, total in ((False, main_s, all_s), (True, cold_main_s, cold_all_s)):
                if cold:
                    model_cache.clear()
                w = worker.start_worker(session, act, robot, services.run_specs(st), st.threshold_mm, sel)
                w.join(600)
                snap = w.snapshot()
                assert snap.state == "done", snap.error
                assert snap.main_done_s is not None
                main.append(snap.main_done_s)
                total.append(snap.elapsed_s)
    med = statistics.median
    return {"select_s": med(sel_s), "select_choice_s": med(choice_s), "select_all": sel_s, "warm_s": med(warm_s),
            "cal_main_s": med(main_s), "cal_all_s": med(all_s), "cal_main_all": main_s,
            "cold_main_s": med(cold_main_s), "cold_all_s": med(cold_all_s), "repeat": repeat}


def in_browser() -> tuple[int, dict[str, Any]]:
    with tempfile.TemporaryDirectory() as d:
        tfile = Path(d) / "timings.json"
        env = dict(os.environ, **blas_thread_env(1), ROBOCAL_E2E_TIMINGS=str(tfile))
        rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/e2e",
                              "-k", "launch_ready or hsrp_walk or live_plot_rate"], cwd=REPO, env=env)
        return rc, (json.loads(tfile.read_text()) if tfile.exists() else {})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args(argv)
    if not HSRP.exists():
        print(f"bench_app: {HSRP} not found (the public HSR-P workbook); nothing measured", file=sys.stderr)
        return 2
    load0 = os.getloadavg()
    p = in_process(args.repeat)
    rc, t = (0, {}) if args.no_browser else in_browser()
    load1 = os.getloadavg()
    hs = t.get("hsrp_step_response_s") or {}
    cal = t.get("hsrp_mcs_calibration") or {}
    sel = t.get("hsrp_selection") or {}
    demo = t.get("sim900_sa_pso_pf") or {}

    def s(v: Any, unit: str = " s") -> str:
        return "not measured" if v is None else f"{v:.2f}{unit}" if isinstance(v, (int, float)) else str(v)

    rows = [
        ("MCS 100 per plane on HSR-P, in the app's process: model choice + selection", "≤ 2 s",
         f"{s(p['select_s'])} (model choice {s(p['select_choice_s'])}; repeats {', '.join(f'{v:.2f}' for v in p['select_all'])})"),
        ("… the same click with the model choice prefetched while the page is read (the app's path)", "≤ 2 s",
         s(p["warm_s"])),
        ("… in the browser: click “Compute the selection” → result shown", "≤ 2 s",
         f"{s(hs.get('MCS 100/plane click→shown'))} (server {s(sel.get('server_s'))}, of which waiting for the "
         f"model choice {s(sel.get('model_choice_s'))})"),
        ("Calibration after the selection, in the app's process: click → MCS run saved", "≤ 3 s",
         f"{s(p['cal_main_s'])} (repeats {', '.join(f'{v:.2f}' for v in p['cal_main_all'])})"),
        ("… and the all-samples comparison run saved too (issue 13.3)", "—", s(p["cal_all_s"])),
        ("Calibration without a prior selection (model choice in the run): MCS run saved / all saved", "—",
         f"{s(p['cold_main_s'])} / {s(p['cold_all_s'])}"),
        ("… in the browser: click “Run calibration” → “Calibration finished” shown (both runs)", "≤ 3 s",
         f"{s(cal.get('browser_s'))} (server {s(cal.get('server_s'))})"),
        ("Live plot redraws while solving (900 samples: SA, PSO, PF)", "≥ 1 Hz",
         f"{s(demo.get('rate_hz'), ' Hz')} (job {s(demo.get('server_s'))})"),
        ("App ready (health ok) after launch", "≤ 10 s", s(t.get("launch_to_health_s"))),
        ("HSR-P walk, each step (click → page drawn)", "≤ 1 s",
         ", ".join(f"{k} {v}" for k, v in hs.items()) or "not measured"),
    ]
    lines = [
        "## App (benchmarks/bench_app.py)", "",
        f"Command: `.venv/bin/python benchmarks/bench_app.py --repeat {args.repeat}`"
        + ("" if args.no_browser else f"; browser run exit code {rc}") + ".",
        "",
        f"Machine: 2 cores, load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end (above 1: other "
        "jobs shared the cores, the numbers are upper bounds). One BLAS thread per process, as `make run` sets it.",
        "",
        "What is timed: the selection = the model choice by cross-validation (once; the calibration reuses it) and "
        "`robocal.mcs.select`; the calibration = `robocal.calibrate.calibrate` for the MCS run (reusing the preview's "
        "selection: `calibrate(selection=...)`, checked against its training samples and settings, "
        "`selection_reused` in RESULT.json) and for the all-samples run, written to the session.",
        "",
        "| target | goal | measured |", "|---|---|---|",
        *[f"| {a} | {b} | {c} |" for a, b, c in rows],
        "",
        "Where the time goes: cold, the selection's time is mostly the model choice (robocal.modelchoice on the "
        "1,919 training samples of HSR-P: per-plane anchors, drift and kinematic candidates); `robocal.mcs.select` "
        "is the rest (the exchange about half, the greedy index-vs-k curve to 2k per plane, whose first k rounds "
        "start the exchange, the other half). The app makes the model choice before the click, in the background: "
        "from the moment an uploaded file's samples are shown (step 3), else when the Select page opens; the browser "
        "walk clicks 5–10 s after the upload, so the click finds it made unless other jobs slow it down "
        "(then the click waits for the rest). “server” is the click's computation in the app (selection.json); the rest "
        "of click → shown is Streamlit's rerun and the browser drawing the page (metrics, the index curve, each plane "
        "face-on with the selected poses, the table): 1–2 s while other jobs keep the load at 4–7. "
        "The 3D view (WebGL: 4–7 s to draw in this browser without a GPU) is drawn only on request. The calibration "
        "in the served app "
        "is slower than in the app's process because the live plot, Streamlit and Chromium share the two cores "
        "with the solver (the live figure is refreshed in place, not drawn anew: that halved it).",
    ]
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
