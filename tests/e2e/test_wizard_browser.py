"""End to end in Debian's Chromium: the raw HSR-P workbook walked as a technician walks it (verdict, live plot,
downloads, the next measurement), an uploaded CSV with exports and "exclude and recalibrate", capture from the
simulated rig, the archive in the Rerun viewer.

``make screenshots`` (``$ROBOCAL_SCREENSHOTS``) writes a screenshot of each step to docs/screenshots/; ``make test``
takes none (they assert nothing and each cost two full-page redraws), so it never rewrites tracked files; a failing
test still keeps its screenshot (tests/e2e/conftest.py). Timings (launch → health, step responses,
calibration after the click) are printed (and written as JSON to $ROBOCAL_E2E_TIMINGS if set); the live plot's
refresh rate is asserted (at least LIVE_MIN_HZ on the loaded 2-core machine).
"""

from __future__ import annotations

import json
import os
import re
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.e2e

SCREENSHOTS = Path(os.environ["ROBOCAL_SCREENSHOTS"]) if os.environ.get("ROBOCAL_SCREENSHOTS") else None
Server = Any  # tests/e2e/conftest.py: url, data, proc, ready_s, log
LIVE_MIN_HZ = 1.0  # the live plot redraws every 0.4 s; under load at least once a second

TIMINGS: dict[str, Any] = {}


def _record(key: str, value: Any) -> None:
    TIMINGS[key] = value
    out = os.environ.get("ROBOCAL_E2E_TIMINGS")
    if out:
        Path(out).write_text(json.dumps(TIMINGS, indent=2) + "\n", encoding="utf-8")
    print(f"[timing] {key}: {value}")


def idle(page: Any, quiet_s: float = 0.35, timeout_s: float = 60.0) -> float:
    """Wait until no script run is shown for ``quiet_s`` (the status widget appears while the app runs);
    returns the perf_counter time at which the quiet period began."""
    status = page.locator('[data-testid="stStatusWidget"]')
    deadline = time.monotonic() + timeout_s
    quiet_since: float | None = None
    while time.monotonic() < deadline:
        busy = status.count() > 0 and status.first.is_visible()
        now = time.perf_counter()
        if busy:
            quiet_since = None
        elif quiet_since is None:
            quiet_since = now
        elif now - quiet_since >= quiet_s:
            return quiet_since
        time.sleep(0.05)
    raise AssertionError("the app did not become idle")


def title(page: Any, text: str) -> None:
    page.get_by_role("heading", name=text).first.wait_for(state="visible")


def no_errors(page: Any) -> None:
    """No exception box and no Python traceback anywhere on the page."""
    assert page.locator('[data-testid="stException"]').count() == 0, page.locator('[data-testid="stException"]').first.inner_text()
    # the same test as `... not in page.content()`, in the browser: content() copied the whole page (megabytes with
    # the plotly charts) to Python on every call (~5 s each, most of the walks' time)
    assert not page.evaluate("() => document.documentElement.outerHTML.includes('Traceback (most recent call last)')")


def select_poses(page: Any, k: int) -> float:
    """Step 4: switch MCS on, set k per plane, compute the selection; returns the perf_counter time of the click."""
    page.get_by_text("Select a subset of the configurations").click()
    idle(page)
    box = page.get_by_label("k per plane", exact=True).first
    box.fill(str(k))
    box.press("Enter")
    idle(page)
    t0 = time.perf_counter()
    page.get_by_role("button", name="Compute the selection").click()
    page.get_by_role("button", name=re.compile("Download the poses to measure")).wait_for(timeout=120_000)
    idle(page)
    return t0


def shot(page: Any, name: str, settle_s: float = 1.0, draw_s: float = 0.0) -> None:
    """Screenshot of the whole page after ``settle_s`` (``make screenshots`` only): the app scrolls inside its main
    area, so the viewport is made tall enough; ``draw_s`` more for a page with a WebGL figure, which this browser
    redraws in software after the resize (seconds). Without screenshots it still settles for ``settle_s`` and waits
    until the app is idle: the walks go on from a settled page either way (without the pause a rerun that had not
    yet shown its status closed the next dropdown under load)."""
    if SCREENSHOTS is None:
        time.sleep(settle_s)
        idle(page)
        return
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    size = page.viewport_size
    h = page.evaluate("() => { const m = document.querySelector('[data-testid=\"stMain\"]');"
                      " return m ? m.scrollHeight : document.body.scrollHeight; }")
    page.set_viewport_size({"width": size["width"], "height": int(min(max(h, size["height"]), 7000))})
    time.sleep(settle_s + draw_s)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"))
    page.set_viewport_size(size)


def click_next(page: Any, step_title: str) -> float:
    """Click the step's Next button; seconds until the next page is drawn and idle."""
    t0 = time.perf_counter()
    page.get_by_role("link", name=re.compile(r"^Next")).click()
    title(page, step_title)
    return idle(page) - t0


def make_csv(path: Path, n_per_plane: int = 30, seed: int = 0, glitches: int = 0) -> Path:
    """Samples of the simulated rig as a CSV; ``glitches`` rows get a 15 mm cable reading error (a snag)."""
    from dataclasses import replace

    import numpy as np

    from robocal.io import write_csv
    from robocal.sim import make_rig

    ds, _ = make_rig(seed, glitch_rate=0.0).dataset(n_per_plane, seed=5)
    if glitches:
        bad = np.random.default_rng(7).choice(len(ds), glitches, replace=False)
        L = ds.L_mm.copy()
        L[bad] += 15.0
        ds = replace(ds, L_mm=L)
    write_csv(ds, path)
    return path


def new_session(page: Any, server: Server, operator: str) -> None:
    page.goto(server.url + "/", wait_until="domcontentloaded")
    title(page, "1 · Session")
    idle(page)
    page.get_by_label("Operator", exact=True).fill(operator)
    page.get_by_role("button", name="Create session").click()
    page.get_by_text("is open").first.wait_for()
    idle(page)


def confirm_planes(page: Any) -> None:
    page.get_by_role("button", name="Confirm planes and settings").click()
    page.get_by_text("plane(s) confirmed").first.wait_for()
    idle(page)


def choose(page: Any, label: str, option: str, tries: int = 12) -> None:
    """Pick the option matching ``option`` in the selectbox ``label``; the dropdown is opened again when it shows
    no such option within 5 s (under load a late rerun closed it: seen in parallel runs), and the options shown
    are named if it never does. The box is scrolled into view before the click: clicked from far down the page
    (Results after the exports) the dropdown closed again while the page scrolled, every time."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    want = page.get_by_role("option", name=re.compile(option)).first
    shown: list[str] = []
    for _ in range(tries):
        idle(page)
        box = page.get_by_label(label, exact=True).first
        box.scroll_into_view_if_needed()
        box.click()
        try:
            want.wait_for(state="visible", timeout=5_000)
        except PlaywrightTimeout:
            shown = page.get_by_role("option").all_inner_texts()
            page.keyboard.press("Escape")
            continue
        want.click()
        idle(page)
        # a selectbox shows the choice before the walk goes on (under load RESULT.json of the old run was downloaded
        # once); a multiselect keeps its dropdown open and is not checked
        if page.locator('[data-testid="stSelectbox"]').filter(has=box).count() == 0:
            return
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not re.search(option, box.input_value()):
            time.sleep(0.1)
        if re.search(option, box.input_value()):
            idle(page)
            return
        shown = [f"the box shows {box.input_value()!r}"]
    raise AssertionError(f"{label!r}: no option matching {option!r} after {tries} tries (last shown: {shown})")


def download(page: Any, name: str | re.Pattern[str]) -> Path:
    with page.expect_download() as dl:
        page.get_by_role("button", name=name).first.click()
    return Path(dl.value.path())


# The live view: the points the convergence plot has drawn (all traces of the calibrate page's plotly chart) and
# the finish message, read with plain JS (the page keeps changing while the job runs).
LIVE_JS = """() => {
  const gd = document.querySelector('[data-testid="stPlotlyChart"] .js-plotly-plot');
  let pts = -1;
  if (gd && gd.data) { pts = 0; for (const t of gd.data) { pts += (t.x || []).length; } }
  const m = document.body.textContent.match(/Calibration finished in ([0-9.]+) s: (.*?) The results are in step 6/);
  return [pts, m ? m[0] : "", m ? parseFloat(m[1]) : -1]; }"""


def run_calibration(page: Any, timeout_s: float = 300.0) -> dict[str, Any]:
    """Click "Run calibration" and follow the live plot until this job's finish message appears. Returns the
    seconds in the browser, the server's click-to-done, the finish message, the plot's drawn points when done and
    its redraw rate while running (changes of the drawn points per second; None when the job was too short)."""
    _, before, _ = page.evaluate(LIVE_JS)
    t0 = time.perf_counter()
    page.get_by_role("button", name="Run calibration").click()
    seen: list[tuple[float, int]] = []
    while time.perf_counter() - t0 < timeout_s:
        pts, msg, server_s = page.evaluate(LIVE_JS)
        if pts > 0 and (not seen or seen[-1][1] != pts):
            seen.append((time.perf_counter(), pts))
        if msg and msg != before:
            break
        time.sleep(0.05)
    else:
        raise AssertionError("the calibration did not finish in time")
    done = time.perf_counter() - t0
    idle(page)
    pts, msg, server_s = page.evaluate(LIVE_JS)
    run = seen[:-1]
    rate = None
    if len(run) >= 3 and run[-1][0] - run[0][0] >= 1.0:
        rate = (len(run) - 1) / (run[-1][0] - run[0][0])
    return {"browser_s": round(done, 2), "server_s": server_s, "message": msg, "points": pts, "rate_hz": rate,
            "updates": len(seen)}


def test_launch_ready(server: Server) -> None:
    _record("launch_to_health_s", round(server.ready_s, 2))
    with urllib.request.urlopen(server.url + "/_stcore/health", timeout=5) as r:
        assert r.read().strip() == b"ok"
    demo = server.data / "sessions" / "demo-simulated-rig" / "samples.csv"
    assert demo.exists() and demo.read_text().count("\n") == 121  # header + 3 planes × 40 samples


def test_hsrp_walk(page: Any, server: Server, hsrp_path: Path, tmp_path: Path) -> None:
    """Issue 13, "Done when": the raw HSR-P workbook with the defaults and MCS 100 per plane, as a new user walks it.
    Asserts the verdict, the live plot's drawn points, the RESULT.json it downloads, the next measurement and that
    no page shows an exception."""
    steps: dict[str, float] = {}
    new_session(page, server, "hsrp technician")
    no_errors(page)
    shot(page, "1-session")
    steps["session→planes"] = click_next(page, "2 · Planes")
    confirm_planes(page)
    no_errors(page)
    shot(page, "2-planes")
    steps["planes→capture"] = click_next(page, "3 · Capture")
    t0 = time.perf_counter()
    page.locator('[data-testid="stFileUploaderDropzoneInput"]').first.set_input_files(str(hsrp_path))
    page.get_by_text("Data of this session: HSR-P.xlsx").first.wait_for(timeout=120_000)
    idle(page)
    steps["upload HSR-P.xlsx"] = time.perf_counter() - t0
    page.get_by_text("The file's planes").first.wait_for()
    assert page.get_by_text("label or orientation wrong").count() == 0  # issue 13.5: no false warning
    page.get_by_text("The planes' orientation fitted to the data differs").first.wait_for()
    page.get_by_role("button", name="Use the fitted tilts").click()
    page.get_by_text("Plane tilts set from the data").first.wait_for()
    idle(page)
    assert page.get_by_text("The planes' orientation fitted to the data differs").count() == 0
    no_errors(page)
    shot(page, "3-capture-hsrp")
    steps["capture→select"] = click_next(page, "4 · Select poses")
    t0 = select_poses(page, 100)
    steps["MCS 100/plane click→shown"] = time.perf_counter() - t0
    assert page.get_by_text("300 (100 per plane)").count() == 1
    took = re.search(r"Computed in ([0-9.]+) s\.", page.locator('[data-testid="stMain"]').inner_text())
    assert took, "the selection's computing time is not shown"
    _record("hsrp_selection", {"browser_s": round(steps["MCS 100/plane click→shown"], 2),
                               "server_s": float(took.group(1))})  # the click's computation, in the app
    no_errors(page)
    shot(page, "4-select-hsrp")
    steps["select→calibrate"] = click_next(page, "5 · Calibrate")
    live = run_calibration(page)
    _record("hsrp_mcs_calibration", live)
    assert live["points"] > 0, "the live plot drew nothing"  # issue 13.1
    assert "ampc-mcs" in live["message"] and " ampc " in live["message"] + " "  # the MCS run and all samples
    it = re.search(r"ampc-mcs: (\d+) iterations in the final (?:solve|fit \([^)]*\)) \((\d+) steps in all\)",
                   page.locator('[data-testid="stMain"]').inner_text())
    assert it, "the iteration count is not shown"
    no_errors(page)
    shot(page, "5-calibrate-hsrp")
    steps["calibrate→results"] = click_next(page, "6 · Results")
    # the verdict: one of the three plain outcomes, and the acceptance test as graded
    verdict = page.get_by_text(re.compile(r"^(Kinematics corrected|No correction supported|Set-up problem)")).first
    verdict.wait_for()
    text = verdict.inner_text()
    graded = page.get_by_text(re.compile(r"^(PASS|FAIL|NOT ACCEPTED): ")).first
    graded.wait_for()
    res = json.loads(download(page, "RESULT.json").read_text(encoding="utf-8"))
    # a set-up problem is never accepted, whatever the RMSE (independent walk: a PASS under a set-up problem)
    assert graded.inner_text().startswith("NOT ACCEPTED") == (text.startswith("Set-up problem")
                                                             and res["acceptance"]["test_rmse_mm"] <= 0.3)
    assert res["acceptance"]["passed"] == graded.inner_text().startswith("PASS")
    assert res["method"] == "ampc" and len(res["selected_rows"]) == 300 and res["n_test"] > 0
    assert int(it.group(1)) == res["iterations"]  # the count shown is the result's
    assert res["acceptance"]["threshold_mm"] == 0.3 and res["all_samples_run"] == "ampc"
    assert res["selection_check"]["same"] is True  # the calibration fitted the poses the preview selected
    assert res["selection_reused"] is True  # ... reusing the preview's selection, not selecting again (13.8)
    kin = res["model_selection"]["kinematics"]
    assert text.startswith("Kinematics corrected") == (kin != "nominal")
    if kin == "nominal":  # why, in words, and the next measurement planned (issue 13.2)
        page.get_by_text("Why no correction is supported, and what to measure next").first.wait_for()
        page.get_by_text(re.compile(r"^One tool orientation per plane")).first.wait_for()
        plan = download(page, re.compile("Download the planned poses")).read_text(encoding="utf-8").splitlines()
        assert plan[0] == "q1,q2,q3,q4,q5,q6,plane,pose_id" and len(plan) == 1 + 3 * 40
        assert page.get_by_role("button", name="Robot JSON (unchanged)").count() == 1
        assert page.get_by_role("button", name="Calibrated robot JSON").count() == 0
    page.get_by_text(re.compile(r"^With all \d+ training samples \(run ampc\)")).first.wait_for()  # issue 13.3
    assert page.get_by_text("re-measure these poses now").count() == 0  # an upload: no rig (issue 13.4)
    html = download(page, "HTML report").read_text(encoding="utf-8")
    assert "Calibration of HSR-JR680" in html and re.search(r"<script[^>]*\ssrc=", html) is None
    assert text.split(" — ")[0].split(" (")[0].lower() in html.lower()
    no_errors(page)
    shot(page, "6-results-hsrp")
    steps["results→archive"] = click_next(page, "7 · Archive")
    no_errors(page)
    _record("hsrp_step_response_s", {k: round(v, 2) for k, v in steps.items()})


def test_upload_walk_export(page: Any, server: Server, tmp_path: Path) -> None:
    """An uploaded CSV of the simulated rig (kinematic errors, a few glitches): bad uploads are refused in one line;
    MCS; the calibration; Results with exports, a compensated program and exclude-and-recalibrate; the archive."""
    steps: dict[str, float] = {}
    new_session(page, server, "e2e operator")
    click_next(page, "2 · Planes")
    confirm_planes(page)
    steps["planes→capture"] = click_next(page, "3 · Capture")
    upload = page.locator('[data-testid="stFileUploaderDropzoneInput"]').first
    bad = tmp_path / "bad.csv"
    bad.write_text("q1,q2,q3\n1,2,3\n", encoding="utf-8")
    upload.set_input_files(str(bad))
    page.get_by_text("bad.csv cannot be used").first.wait_for()
    assert "missing" in page.get_by_text("bad.csv cannot be used").first.inner_text().lower()
    no_errors(page)
    t0 = time.perf_counter()
    upload.set_input_files(str(make_csv(tmp_path / "sim.csv", n_per_plane=40, seed=3, glitches=4)))
    page.get_by_text("Data of this session: sim.csv").first.wait_for()
    idle(page)
    steps["upload 120 samples"] = time.perf_counter() - t0
    assert page.get_by_text("No samples yet").count() == 0
    no_errors(page)
    shot(page, "3-capture-upload", draw_s=5.0)
    steps["capture→select"] = click_next(page, "4 · Select poses")
    select_poses(page, 20)
    poses = download(page, re.compile("Download the poses to measure")).read_text(encoding="utf-8").splitlines()
    assert poses[0] == "q1,q2,q3,q4,q5,q6,plane,pose_id" and len(poses) == 1 + 60  # 20 per plane × 3
    no_errors(page)
    shot(page, "4-select")
    steps["select→calibrate"] = click_next(page, "5 · Calibrate")
    live = run_calibration(page)
    _record("sim120_mcs_calibration", live)
    assert live["points"] > 0
    no_errors(page)
    shot(page, "5-calibrate")
    steps["calibrate→results"] = click_next(page, "6 · Results")
    page.get_by_text(re.compile(r"^(PASS|FAIL|NOT ACCEPTED): ")).first.wait_for()
    res = json.loads(download(page, "RESULT.json").read_text(encoding="utf-8"))
    for key in ("dh", "dh_table", "metrics", "identifiability", "summary", "selected_rows", "residuals", "accuracy"):
        assert key in res, key
    assert len(res["selected_rows"]) == 60 and res["method"] in ("ampc", "lm")
    csv_lines = download(page, "Predictions CSV").read_text(encoding="utf-8").splitlines()
    assert csv_lines[0].startswith("row,line,plane,q1") and "L_pred" in csv_lines[0] and len(csv_lines) == 121
    html = download(page, "HTML report").read_text(encoding="utf-8")
    assert "Calibration of" in html and re.search(r"<script[^>]*\ssrc=", html) is None
    assert html.count("Plotly.newPlot") >= 2 and len(html) > 1_000_000  # plotly.js inlined once
    if res["model_selection"]["kinematics"] != "nominal":  # Results → Export (issue 15.4)
        robot = json.loads(download(page, "Calibrated robot JSON").read_text(encoding="utf-8"))
        assert len(robot["dh"]) == 6 and "calibrated" in robot["name"]
        urdf = download(page, "URDF (ROS, simulators)").read_text(encoding="utf-8")
        assert urdf.lstrip().startswith("<?xml") and "<robot" in urdf
        offsets = download(page, "Joint zero offsets (CSV)").read_text(encoding="utf-8")
        assert "joint" in offsets.lower()
        page.get_by_text("Compensate a program (corrected joint targets)").click()
        targets = tmp_path / "program.csv"
        targets.write_text("q1,q2,q3,q4,q5,q6\n" + "".join(",".join(p.split(",")[:6]) + "\n" for p in poses[1:11]),
                           encoding="utf-8")  # a program: ten of the measured poses as joint targets
        page.locator('[data-testid="stFileUploaderDropzoneInput"]').last.set_input_files(str(targets))
        page.get_by_text(re.compile(r"^10 targets corrected")).first.wait_for()
        corrected = download(page, "Download the corrected program (CSV)").read_text(encoding="utf-8").splitlines()
        assert corrected[0].startswith("row,q1,") and len(corrected) == 11
    no_errors(page)
    shot(page, "6-results")
    # the MCS run never fitted the glitches (no candidates); the all-samples run did and flags them: one click
    # excludes the flagged samples and recalibrates (issues 11.2, 13.4); Results then shows the new run
    choose(page, "Calibration run", r"^ampc · ")
    ref = json.loads(download(page, "RESULT.json").read_text(encoding="utf-8"))
    assert ref["reference_for"] == "ampc-mcs"
    assert [g for g in ref["data_issues"] if g.get("kind") == "glitch" and g.get("part") == "train"]
    page.get_by_text("Gross reading errors").first.wait_for()
    no_errors(page)
    shot(page, "6-results-glitches")
    page.get_by_role("button", name="Exclude the flagged samples and recalibrate").click()
    title(page, "5 · Calibrate")
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not page.evaluate(LIVE_JS)[1]:
        time.sleep(0.2)
    idle(page)
    click_next(page, "6 · Results")
    page.get_by_text(re.compile(r"were left out of this fit")).first.wait_for()
    assert page.get_by_role("button", name="Exclude the flagged samples and recalibrate").count() == 0
    no_errors(page)
    steps["results→archive"] = click_next(page, "7 · Archive")
    page.get_by_role("button", name="Prepare the recording (.rrd)").click()
    assert download(page, "Download recording.rrd").read_bytes()[:3] == b"RRF"
    page.get_by_role("button", name="Prepare the session archive (.zip)").click()
    import zipfile

    with zipfile.ZipFile(download(page, "Download session.zip")) as zf:
        names = zf.namelist()
    assert any(n.endswith("/manifest.json") for n in names) and any(n.endswith("/upload/sim.csv") for n in names)
    # the viewer last: its WebGL canvas keeps the (software-rendered) browser busy while it is shown
    page.get_by_role("button", name="Open in the Rerun viewer").click()
    frame = page.locator("iframe").first
    frame.wait_for(timeout=60_000)
    src = frame.get_attribute("src") or ""
    assert src.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(src.split("?")[0], timeout=10) as r:
        assert b"Rerun" in r.read()
    no_errors(page)
    if SCREENSHOTS is not None:  # the last step: nothing goes on from it, so no settling without a screenshot
        shot(page, "7-archive-rerun", settle_s=4.0, draw_s=20.0)  # the viewer's cold start: 10–30 s here
    _record("step_response_s", {k: round(v, 2) for k, v in steps.items()})


def test_simulated_rig_capture(page: Any, server: Server) -> None:
    new_session(page, server, "rig operator")
    click_next(page, "2 · Planes")
    confirm_planes(page)
    click_next(page, "3 · Capture")
    page.get_by_text("Simulated rig", exact=True).click()
    idle(page)
    page.get_by_role("button", name="Start the simulated rig").click()
    page.get_by_text("Connected: simulated rig").first.wait_for()
    page.get_by_text(re.compile("settled")).first.wait_for()
    n = page.get_by_label("Poses to plan and capture", exact=True)
    n.fill("15")
    n.press("Enter")
    time.sleep(0.5)
    page.get_by_role("button", name="Capture planned poses").click()
    page.get_by_text(re.compile(r"15 captured now, 0 before, 0 failed of 15 planned poses")).first.wait_for(timeout=90_000)
    deadline = time.monotonic() + 30
    while page.get_by_text("No samples yet").count() and time.monotonic() < deadline:
        time.sleep(0.3)
    choose(page, "Plane touched", r"^P3$")  # the robot stands at the last planned pose, on plane P3
    page.get_by_role("button", name="Capture sample").click()
    page.get_by_text(re.compile(r"Captured P3-manual")).first.wait_for()
    time.sleep(1.0)
    no_errors(page)
    shot(page, "3-capture-simulated-rig")
    page.get_by_role("button", name="Disconnect").click()
    idle(page)
    samples = sorted((server.data / "sessions").glob("*/samples.csv"))
    counts = {p.parent.name: p.read_text().count("\n") - 1 for p in samples}
    assert 16 in counts.values(), counts


def test_demo_session_resume(page: Any, server: Server) -> None:
    """Resume the demo session from step 1; its calibrate page opens on it from a link (the comparison of methods
    and a reload during runs: test_live_plot_rate)."""
    page.goto(server.url + "/", wait_until="domcontentloaded")
    title(page, "1 · Session")
    idle(page)
    page.get_by_role("tab", name="Resume a session").click()
    choose(page, "Session", r"^demo-simulated-rig")
    page.get_by_role("button", name="Open session").click()
    page.get_by_text("Session demo-simulated-rig is open").first.wait_for()
    idle(page)
    no_errors(page)
    page.goto(server.url + "/calibrate?session=demo-simulated-rig", wait_until="domcontentloaded")
    title(page, "5 · Calibrate")
    idle(page)
    assert page.get_by_text("demo-simulated-rig").count() > 0
    page.get_by_role("button", name="Run calibration").wait_for()
    no_errors(page)


def test_live_plot_rate(page: Any, server: Server, tmp_path: Path) -> None:
    """A longer job (900 simulated samples; SA, then PSO and PF compared): the live plot redraws at least LIVE_MIN_HZ
    while the solvers run (issue 12.7: the live-plot test asserts a rate); a reload keeps the session and its runs."""
    new_session(page, server, "live plot")
    click_next(page, "2 · Planes")
    confirm_planes(page)
    click_next(page, "3 · Capture")
    page.locator('[data-testid="stFileUploaderDropzoneInput"]').first.set_input_files(
        str(make_csv(tmp_path / "sim900.csv", n_per_plane=300)))
    page.get_by_text("Data of this session: sim900.csv").first.wait_for()
    idle(page)
    click_next(page, "4 · Select poses")
    click_next(page, "5 · Calibrate")
    choose(page, "Method", r"^SA")
    for m in ("PSO", "PF"):
        choose(page, "Compare with", rf"^{m}")
    page.keyboard.press("Escape")
    idle(page)
    live = run_calibration(page)
    _record("sim900_sa_pso_pf", live)
    assert live["rate_hz"] is not None, f"the job was too short to measure the refresh rate: {live}"
    assert live["rate_hz"] >= LIVE_MIN_HZ, live
    no_errors(page)
    shot(page, "5-calibrate-compare")
    sid = re.search(r"[?&]session=([\w-]+)", page.url)
    assert sid, page.url
    page.reload(wait_until="domcontentloaded")
    title(page, "5 · Calibrate")
    idle(page)
    assert page.get_by_text(sid.group(1)).count() > 0  # the session survives a reload (query parameter)
    page.get_by_text(re.compile(r"^sa$")).first.wait_for()  # the runs table lists the finished runs
    no_errors(page)
