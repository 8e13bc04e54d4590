"""End to end in Debian's Chromium: upload a CSV, walk the wizard, download and check the exports, capture from the
simulated rig, open the archive in the Rerun viewer; a screenshot of each step goes to docs/screenshots/.

Timings (launch → health, step responses, live-plot refresh rate, calibration after the click) are measured and
printed (and written as JSON to $ROBOCAL_E2E_TIMINGS if set); they are reported, not asserted.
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

SCREENSHOTS = Path(__file__).resolve().parents[2] / "docs" / "screenshots"
Server = Any  # tests/e2e/conftest.py: url, data, proc, ready_s, log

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
    assert "Traceback (most recent call last)" not in page.content()


def shot(page: Any, name: str) -> None:
    """Screenshot of the whole page: the app scrolls inside its main area, so the viewport is made tall enough."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    size = page.viewport_size
    h = page.evaluate("() => { const m = document.querySelector('[data-testid=\"stMain\"]');"
                      " return m ? m.scrollHeight : document.body.scrollHeight; }")
    page.set_viewport_size({"width": size["width"], "height": int(min(max(h, size["height"]), 3200))})
    time.sleep(0.8)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"))
    page.set_viewport_size(size)


def click_next(page: Any, step_title: str) -> float:
    """Click the step's Next button; seconds until the next page is drawn and idle."""
    t0 = time.perf_counter()
    page.get_by_role("link", name=re.compile(r"^Next")).click()
    title(page, step_title)
    return idle(page) - t0


def make_csv(path: Path, n_per_plane: int = 30) -> Path:
    from robocal.io import write_csv
    from robocal.sim import make_rig

    ds, _ = make_rig(0).dataset(n_per_plane, seed=5)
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


def test_launch_ready(server: Server) -> None:
    _record("launch_to_health_s", round(server.ready_s, 2))
    with urllib.request.urlopen(server.url + "/_stcore/health", timeout=5) as r:
        assert r.read().strip() == b"ok"
    demo = server.data / "sessions" / "demo-simulated-rig" / "samples.csv"
    assert demo.exists() and demo.read_text().count("\n") == 121  # header + 3 planes × 40 samples


def test_upload_walk_export(page: Any, server: Server, tmp_path: Path) -> None:
    steps: dict[str, float] = {}
    new_session(page, server, "e2e operator")
    shot(page, "1-session")
    steps["session→planes"] = click_next(page, "2 · Planes")
    confirm_planes(page)
    shot(page, "2-planes")
    steps["planes→capture"] = click_next(page, "3 · Capture")
    upload = page.locator('[data-testid="stFileUploaderDropzoneInput"]').first
    # a bad upload gives a clear message, never a traceback
    bad = tmp_path / "bad.csv"
    bad.write_text("q1,q2,q3\n1,2,3\n", encoding="utf-8")
    upload.set_input_files(str(bad))
    page.get_by_text("bad.csv cannot be used").first.wait_for()
    assert "missing" in page.get_by_text("bad.csv cannot be used").first.inner_text().lower()
    no_errors(page)
    t0 = time.perf_counter()
    upload.set_input_files(str(make_csv(tmp_path / "sim.csv")))
    page.get_by_text("Data of this session: sim.csv").first.wait_for()
    idle(page)
    steps["upload 90 samples"] = time.perf_counter() - t0
    assert page.get_by_text("No samples yet").count() == 0
    no_errors(page)
    shot(page, "3-capture-upload")
    steps["capture→select"] = click_next(page, "4 · Select poses")
    page.get_by_text("Select a subset of the configurations").click()
    idle(page)
    k = page.get_by_label("k per plane", exact=True).first
    k.fill("10")
    k.press("Enter")
    idle(page)
    page.get_by_role("button", name="Compute the selection").click()
    page.get_by_role("button", name=re.compile("Download the poses to measure")).wait_for()
    idle(page)
    with page.expect_download() as dl:
        page.get_by_role("button", name=re.compile("Download the poses to measure")).click()
    poses = Path(dl.value.path()).read_text(encoding="utf-8").splitlines()
    assert poses[0] == "q1,q2,q3,q4,q5,q6,plane,pose_id" and len(poses) == 1 + 30  # 10 per plane × 3
    no_errors(page)
    shot(page, "4-select")
    steps["select→calibrate"] = click_next(page, "5 · Calibrate")
    done_s, server_s, _ = run_and_count_refreshes(page)
    _record("calibration_90_samples_mcs_click_to_done_s", {"browser": round(done_s, 2), "server": server_s})
    idle(page)
    no_errors(page)
    shot(page, "5-calibrate")
    steps["calibrate→results"] = click_next(page, "6 · Results")
    verdict = page.get_by_text(re.compile(r"^(PASS|FAIL): test RMSE")).first
    verdict.wait_for()
    with page.expect_download() as dl:
        page.get_by_role("button", name="RESULT.json").click()
    res = json.loads(Path(dl.value.path()).read_text(encoding="utf-8"))
    for key in ("dh", "dh_table", "metrics", "identifiability", "summary", "selected_rows", "residuals"):
        assert key in res, key
    assert len(res["selected_rows"]) == 30 and res["method"] in ("ampc", "lm")
    with page.expect_download() as dl:
        page.get_by_role("button", name="Calibrated robot JSON").click()
    robot = json.loads(Path(dl.value.path()).read_text(encoding="utf-8"))
    assert len(robot["dh"]) == 6 and "calibrated" in robot["name"]
    with page.expect_download() as dl:
        page.get_by_role("button", name="Predictions CSV").click()
    csv_lines = Path(dl.value.path()).read_text(encoding="utf-8").splitlines()
    assert csv_lines[0].startswith("row,plane,q1") and "L_pred" in csv_lines[0] and len(csv_lines) == 91
    with page.expect_download() as dl:
        page.get_by_role("button", name="HTML report").click()
    html = Path(dl.value.path()).read_text(encoding="utf-8")
    assert "Calibration report" in html and re.search(r"<script[^>]*\ssrc=", html) is None  # nothing external
    assert html.count("Plotly.newPlot") >= 2 and len(html) > 1_000_000  # plotly.js inlined once
    no_errors(page)
    shot(page, "6-results")
    steps["results→archive"] = click_next(page, "7 · Archive")
    page.get_by_role("button", name="Open in the Rerun viewer").click()
    frame = page.locator("iframe").first
    frame.wait_for(timeout=60_000)
    src = frame.get_attribute("src") or ""
    assert src.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(src.split("?")[0], timeout=10) as r:
        assert b"Rerun" in r.read()
    time.sleep(2.0)  # let the viewer draw
    no_errors(page)
    shot(page, "7-archive-rerun")
    page.get_by_role("button", name="Prepare the recording (.rrd)").click()
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download recording.rrd").click()
    assert Path(dl.value.path()).read_bytes()[:3] == b"RRF"
    page.get_by_role("button", name="Prepare the session archive (.zip)").click()
    with page.expect_download() as dl:
        page.get_by_role("button", name="Download session.zip").click()
    import zipfile

    with zipfile.ZipFile(dl.value.path()) as zf:
        names = zf.namelist()
    assert any(n.endswith("/manifest.json") for n in names) and any(n.endswith("/upload/sim.csv") for n in names)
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


LIVE_JS = """() => { const t = document.body.textContent; const m = t.match(/live update #(\\d+) · /);
  const f = t.match(/Finished .* in ([0-9.]+) s after the click \\(job (\\d+)\\)/);
  return [m ? parseInt(m[1]) : -1, f ? parseInt(f[2]) : -1, f ? parseFloat(f[1]) : -1]; }"""


def run_and_count_refreshes(page: Any, timeout_s: float = 300.0) -> tuple[float, float, float | None]:
    """Click "Run calibration"; poll the live-update counter with plain JS (the page keeps changing).
    Returns (seconds until this job's "Finished" is shown, the job's own click-to-done time from the server,
    refreshes per second while running, or None if the run was too short to tell)."""
    before, job_before, _ = page.evaluate(LIVE_JS)
    t0 = time.perf_counter()
    page.get_by_role("button", name="Run calibration").click()
    seen: list[tuple[float, int]] = []
    while time.perf_counter() - t0 < timeout_s:
        n, job, server_s = page.evaluate(LIVE_JS)
        if n not in (-1, before) and (not seen or seen[-1][1] != n):
            seen.append((time.perf_counter(), n))
        if job not in (-1, job_before):
            break
        time.sleep(0.1)
    else:
        raise AssertionError("the calibration did not finish in time")
    done = time.perf_counter() - t0
    run = seen[1:-1]  # drop the first full-page redraw and the last one
    rate = None
    if len(run) >= 3 and run[-1][1] > run[0][1] and run[-1][0] - run[0][0] >= 1.0:
        rate = (run[-1][1] - run[0][1]) / (run[-1][0] - run[0][0])
    return done, server_s, rate


def choose(page: Any, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).first.click()
    page.get_by_role("option", name=re.compile(option)).first.click()
    idle(page)


def test_demo_live_plot_and_reload(page: Any, server: Server) -> None:
    """Resume the demo session, compare slower solvers with the live plot; a reload keeps the session."""
    page.goto(server.url + "/", wait_until="domcontentloaded")
    title(page, "1 · Session")
    idle(page)
    page.get_by_role("tab", name="Resume a session").click()
    choose(page, "Session", r"^demo-simulated-rig")
    page.get_by_role("button", name="Open session").click()
    page.get_by_text("Session demo-simulated-rig is open").first.wait_for()
    idle(page)
    page.goto(server.url + "/calibrate?session=demo-simulated-rig", wait_until="domcontentloaded")
    title(page, "5 · Calibrate")
    idle(page)
    choose(page, "Method", r"^SA")
    for m in ("PSO", "PF"):
        choose(page, "Compare with", rf"^{m}")
    page.keyboard.press("Escape")
    idle(page)
    done_s, server_s, _ = run_and_count_refreshes(page)
    _record("demo_sa_pso_pf_click_to_done_s", {"browser": round(done_s, 2), "server": server_s})
    idle(page)
    no_errors(page)
    shot(page, "5-calibrate-compare")
    page.reload(wait_until="domcontentloaded")
    title(page, "5 · Calibrate")
    idle(page)
    assert page.get_by_text("demo-simulated-rig").count() > 0  # the session survives a reload (query parameter)
    page.get_by_text(re.compile(r"^sa$")).first.wait_for()  # the runs table lists the finished runs
    no_errors(page)


def test_live_plot_refresh_rate(page: Any, server: Server, tmp_path: Path) -> None:
    """A longer job (900 simulated samples, SA then PSO and PF) to measure how often the live plot updates."""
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
    done_s, server_s, rate = run_and_count_refreshes(page)
    _record("sim900_sa_pso_pf_click_to_done_s", {"browser": round(done_s, 2), "server": server_s})
    assert rate is not None, "the job was too short to measure the refresh rate"
    _record("live_plot_refresh_hz", round(rate, 2))
    no_errors(page)


def test_hsrp_through_the_ui(page: Any, server: Server, hsrp_path: Path) -> None:
    new_session(page, server, "hsrp operator")
    click_next(page, "2 · Planes")
    confirm_planes(page)
    click_next(page, "3 · Capture")
    t0 = time.perf_counter()
    page.locator('[data-testid="stFileUploaderDropzoneInput"]').first.set_input_files(str(hsrp_path))
    page.get_by_text("Data of this session: HSR-P.xlsx").first.wait_for(timeout=120_000)
    idle(page)
    _record("hsrp_upload_s", round(time.perf_counter() - t0, 2))
    page.get_by_text("The file's planes").first.wait_for()
    no_errors(page)
    shot(page, "3-capture-hsrp")
    t_next = click_next(page, "4 · Select poses")
    click_next(page, "5 · Calibrate")
    done_s, server_s, _ = run_and_count_refreshes(page)
    _record("hsrp_ampc_click_to_done_s", {"browser": round(done_s, 2), "server": server_s})
    _record("hsrp_ampc_finished", page.get_by_text(re.compile(r"^Finished .* model choice")).first.inner_text())
    _record("hsrp_capture_to_select_s", round(t_next, 2))
    idle(page)
    choose(page, "Method", r"^LM")
    done_s, server_s, rate = run_and_count_refreshes(page)
    _record("hsrp_lm_click_to_done_s", {"browser": round(done_s, 2), "server": server_s})
    _record("hsrp_lm_finished", page.get_by_text(re.compile(r"^Finished .* model choice")).first.inner_text())
    if rate is not None:
        _record("live_plot_refresh_hz_hsrp_lm", round(rate, 2))
    idle(page)
    click_next(page, "6 · Results")
    page.get_by_text(re.compile(r"^(PASS|FAIL): test RMSE")).first.wait_for()
    no_errors(page)
    shot(page, "6-results-hsrp")
