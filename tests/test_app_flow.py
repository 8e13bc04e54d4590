"""The whole path through the wizard under AppTest: new session → planes → upload → select → calibrate → results →
archive, with no exception on any page; then the same for the HSR-P workbook (skipped when absent)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from streamlit.testing.v1 import AppTest

import sessions as store
from app import services, worker
from robocal.io import write_csv
from robocal.sim import make_rig

MAIN = str(Path(__file__).resolve().parents[1] / "app" / "main.py")


def ok(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]


def click(at: AppTest, label: str) -> None:
    for b in at.button:
        if b.label == label:
            b.click()
            at.run()
            ok(at)
            return
    raise AssertionError(f"no button {label!r}: {[b.label for b in at.button]}")


def goto(at: AppTest, step: str) -> None:
    at.switch_page(f"steps/{step}.py")
    at.run()
    ok(at)
    assert not any("locked" in str(i.value) for i in at.info), step


def wait_for_worker(at: AppTest, timeout: float = 120.0) -> worker.CalibrationWorker:
    sid = at.session_state["robocal.sid"]
    w = worker.get_worker(store.open_session(sid))
    assert w is not None
    w.join(timeout)
    assert not w.running
    at.run()
    ok(at)
    return w


def start(operator: str) -> AppTest:
    at = AppTest.from_file(MAIN, default_timeout=120)
    at.run()
    at.text_input(key="new.operator").set_value(operator)
    click(at, "Create session")
    goto(at, "planes")
    click(at, "Confirm planes and settings")
    goto(at, "capture")
    return at


def downloads(at: AppTest) -> list[str]:
    return [d.proto.label for d in at.get("download_button")]


def test_upload_select_calibrate_export(root: Path, tmp_path: Path) -> None:
    ds, _ = make_rig(2).dataset(25, seed=4)
    csv = tmp_path / "rig2.csv"
    write_csv(ds, csv)
    at = start("flow")
    at.file_uploader(key="capture.upload").set_value(("rig2.csv", csv.read_bytes(), "text/csv"))
    at.run()
    ok(at)
    assert {m.label: m.value for m in at.metric}["used"] == "75"
    goto(at, "select")
    n_train = len(services.training_positions(ds, services.build_options(services.WizardState(), "lm")))
    assert any(f"All 75 samples are used; {n_train} of them for training" in i.value for i in at.info), \
        [i.value for i in at.info]  # the core's split, not an estimate of it
    at.toggle(key="w.select_enabled").set_value(True)
    at.run()
    at.number_input(key="w.select_k").set_value(10)
    at.run()
    click(at, "Compute the selection")
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["poses selected"] == "30 (10 per plane)"
    assert "Download the poses to measure (POSES.csv)" in downloads(at)
    goto(at, "calibrate")
    first = services.methods()[0]
    other = "lm" if first != "lm" else "ls"
    at.multiselect(key="w.compare").set_value([other])
    at.run()
    click(at, "Run calibration")
    w = wait_for_worker(at)
    snap = w.snapshot()
    assert snap.state == "done" and snap.finished == [f"{first}-mcs", first, f"{other}-mcs"], snap.error
    assert [snap.roles[r] for r in snap.finished] == ["main", "all samples", "compare"]
    assert all(len(v) >= 2 for v in snap.records.values())  # live records of every run
    assert any(str(s.value).startswith("Calibration finished in") for s in at.success)
    goto(at, "results")
    verdicts = [str(e.value) for e in (*at.success, *at.error) if "test RMSE" in str(e.value)]
    assert verdicts and verdicts[0].startswith(("PASS: test RMSE", "FAIL: test RMSE"))
    sid = at.session_state["robocal.sid"]
    s = store.open_session(sid)
    run = at.selectbox(key="results.run").value
    res = store.load_result(s, run)
    if res["model_selection"]["kinematics"] == "nominal":  # nothing to export; the robot file says it is unchanged
        assert downloads(at) == ["RESULT.json", "Robot JSON (unchanged)", "Predictions CSV", "HTML report"]
    else:
        assert downloads(at) == ["URDF (ROS, simulators)", "Joint zero offsets (CSV)", "DH table (CSV)",
                                 "RESULT.json", "Calibrated robot JSON", "Predictions CSV", "HTML report"]
    assert len(res["selected_rows"]) == 30 and res["n_test"] == 15
    assert json.loads(services.result_json_bytes(res))["metrics"] == res["metrics"]
    goto(at, "archive")
    rows = {r["id"]: r for r in services.archive_rows()}
    assert rows[sid]["runs"] and rows[sid]["acceptance"] in ("PASS", "FAIL")
    click(at, "Prepare the recording (.rrd)")
    assert "Download recording.rrd" in downloads(at)
    click(at, "Prepare the session archive (.zip)")
    assert "Download session.zip" in downloads(at)


def test_hsrp_workbook_through_the_wizard(root: Path, hsrp_path: Path) -> None:
    at = start("hsrp")
    # a hang fails the run below: AppTest's default_timeout (120 s) bounds every script run
    at.file_uploader(key="capture.upload").set_value(("HSR-P.xlsx", hsrp_path.read_bytes(),
                                                      "application/vnd.openxmlformats-officedocument.spreadsheetml.sheet"))
    at.run()
    ok(at)
    metrics: dict[str, Any] = {m.label: m.value for m in at.metric}
    assert int(metrics["valid samples"]) >= 2390 and any("The file's planes" in str(i.value) for i in at.info)
    st = services.load_state(store.open_session(at.session_state["robocal.sid"]))
    assert st.plane_labels() == ("HSR-P1", "HSR-P2", "HSR-P3") and st.upload_file == "HSR-P.xlsx"
    goto(at, "calibrate")
    click(at, "Run calibration")
    w = wait_for_worker(at, 300)
    snap = w.snapshot()
    assert snap.state == "done", snap.error
    goto(at, "results")
    res = store.load_result(store.open_session(at.session_state["robocal.sid"]), snap.finished[0])
    assert res["n_train"] + res["n_test"] == int(metrics["used"]) and res["robot"] == "HSR-JR680"
    assert res["data_issues"]
