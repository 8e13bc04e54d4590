"""Every wizard page under streamlit.testing.v1.AppTest: locked without a session, usable with one, read-only when
archived; clear messages for bad input; a reload and a second tab see the same stored state."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from streamlit.testing.v1 import AppTest

import sessions as store
from app import services, worker
from app.state import STEPS
from robocal.io import write_csv
from robocal.kinematics import PRESETS
from robocal.sim import make_rig

MAIN = str(Path(__file__).resolve().parents[1] / "app" / "main.py")


def app(sid: str | None = None, page: str | None = None) -> AppTest:
    at = AppTest.from_file(MAIN, default_timeout=60)
    if sid:
        at.query_params["session"] = sid
    at.run()
    if page:
        at.switch_page(f"steps/{page}.py")
        at.run()
    return at


def ok(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]


def texts(at: AppTest, kind: str) -> list[str]:
    return [str(e.value) for e in getattr(at, kind)]


def button(at: AppTest, label: str) -> Any:
    for b in at.button:
        if b.label == label:
            return b
    raise AssertionError(f"no button {label!r}: {[b.label for b in at.button]}")


def demo_with_run(root: Path) -> store.Session:
    s = services.ensure_demo_session(root)
    st = services.load_state(s)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    w = worker.start_worker(s, loaded.ds, st.robot_model(), [worker.RunSpec("lm", services.build_options(st, "lm"))], st.threshold_mm)
    w.join(60)
    return s


def test_without_a_session_every_later_step_is_locked(root: Path) -> None:
    at = app()
    ok(at)
    for step in STEPS[1:-1]:
        at.switch_page(f"steps/{step}.py")
        at.run()
        ok(at)
        assert any("This step is locked" in t for t in texts(at, "info")), step
    at.switch_page("steps/archive.py")
    at.run()
    ok(at)
    assert "No sessions yet." in texts(at, "info")


@pytest.mark.parametrize("step", STEPS)
def test_every_page_with_the_demo_session(root: Path, step: str) -> None:
    s = demo_with_run(root)
    at = app(s.id, step)
    ok(at)
    assert not at.error, texts(at, "error")
    assert at.title[0].value.endswith({"select": "Select poses"}.get(step, step.capitalize()))
    assert not any("locked" in t for t in texts(at, "info"))


def test_unknown_session_in_the_url_is_a_message(root: Path) -> None:
    at = app("no-such-session")
    ok(at)
    assert any("session 'no-such-session' cannot be opened: no session" in t for t in texts(at, "error"))
    assert "session" not in at.query_params


def test_session_page_create_and_messages(root: Path) -> None:
    at = app()
    button(at, "Create session").click()
    at.run()
    assert "operator: enter the name of the person calibrating" in texts(at, "error")
    at.text_input(key="new.operator").set_value("ann")
    at.radio(key="new.robot_kind").set_value("Robot JSON file")
    button(at, "Create session").click()
    at.run()
    assert "robot: choose a robot JSON file, or pick a preset" in texts(at, "error")
    bad = PRESETS["UR5"].to_dict()
    bad["dh"][0]["a_mm"] = "wide"
    at.file_uploader(key="new.robot_json").set_value(("ur5.json", json.dumps(bad).encode(), "application/json"))
    button(at, "Create session").click()
    at.run()
    assert "ur5.json: dh[0].a_mm must be a finite number, got 'wide'" in texts(at, "error")
    at.file_uploader(key="new.robot_json").set_value(("ur5.json", json.dumps(PRESETS["UR5"].to_dict()).encode(),
                                                       "application/json"))
    button(at, "Create session").click()
    at.run()
    ok(at)
    sid = at.session_state["robocal.sid"]
    assert at.query_params["session"] == [sid] or at.query_params["session"] == sid
    m = store.read_manifest(store.open_session(sid))
    assert m["operator"] == "ann" and m["robot"]["name"] == "UR5"
    assert any("is open" in t for t in texts(at, "success"))


def test_session_page_takes_a_urdf(root: Path) -> None:
    """A URDF uploaded as the robot's file: the session's robot is its DH model with its joint limits; a broken
    one gives the reader's line."""
    urdf = Path(__file__).resolve().parent / "data" / "UR5.urdf"
    at = app()
    at.text_input(key="new.operator").set_value("ann")
    at.radio(key="new.robot_kind").set_value("Robot JSON file")
    at.file_uploader(key="new.robot_json").set_value(("ur5.urdf", urdf.read_bytes()[:2000], "application/xml"))
    button(at, "Create session").click()
    at.run()
    assert any(t.startswith("ur5.urdf: not well-formed XML (line ") for t in texts(at, "error")), texts(at, "error")
    at.file_uploader(key="new.robot_json").set_value(("ur5.urdf", urdf.read_bytes(), "application/xml"))
    button(at, "Create session").click()
    at.run()
    ok(at)
    m = store.read_manifest(store.open_session(at.session_state["robocal.sid"]))
    assert m["robot"]["name"] == "UR5" and m["robot"]["limits_deg"] == [[-360.0, 360.0]] * 6
    assert [j["d_mm"] for j in m["robot"]["dh"]] == pytest.approx([109.159, 0, 0, 109.15, 94.65, 82.3], abs=1e-9)
    assert not any(t.startswith("DH frame 0") for t in texts(at, "caption"))
    # a URDF whose root link is not DH frame 0 (joint 1 moved 100 mm along x, 500 up: d1 takes the height)
    text = urdf.read_text().replace('<joint name="base_link-base_link_inertia" type="fixed">\n    <parent link="base_link"/>\n'
                                    '    <child link="base_link_inertia"/>\n    <origin xyz="0 0 0"',
                                    '<joint name="base_link-base_link_inertia" type="fixed">\n    <parent link="base_link"/>\n'
                                    '    <child link="base_link_inertia"/>\n    <origin xyz="0.1 0 0.5"')
    rd = services.robot_from_upload(text.encode(), "moved.urdf")
    s, _ = services.create_wizard_session(services.WizardState(operator="x", robot=rd))
    at = app(s.id)
    ok(at)
    assert any(t.startswith("DH frame 0 in the robot's base frame: xyz 100.000, 0.000, 0.000 mm")  # z is d1
               for t in texts(at, "caption")), texts(at, "caption")


def test_planes_page_validates_then_unlocks_capture(root: Path) -> None:
    s, _ = services.create_wizard_session(services.WizardState(operator="x", robot=PRESETS["HSR-JR680"].to_dict()))
    at = app(s.id, "planes")
    at.number_input(key="planes.n").set_value(2)
    at.run()
    at.text_input(key="planes.label.1").set_value("P1")
    button(at, "Confirm planes and settings").click()
    at.run()
    assert "plane 2: label 'P1' is used twice" in texts(at, "error")
    assert not services.load_state(s).planes_confirmed
    at.text_input(key="planes.label.1").set_value("wall")
    at.number_input(key="planes.tilt.1").set_value(90.0)
    at.number_input(key="planes.threshold").set_value(0.25)
    at.radio(key="planes.anchor").set_value("shared")
    button(at, "Confirm planes and settings").click()
    at.run()
    ok(at)
    st = services.load_state(s)
    assert st.planes_confirmed and st.plane_labels() == ("P1", "wall") and st.threshold_mm == 0.25
    assert st.anchor == "shared" and st.planes[1].tilt_deg == 90.0
    at.switch_page("steps/capture.py")
    at.run()
    ok(at)
    assert not any("locked" in t for t in texts(at, "info"))


def test_capture_page_bad_and_good_uploads(root: Path, tmp_path: Path) -> None:
    s, _ = services.create_wizard_session(services.WizardState(operator="x", robot=PRESETS["HSR-JR680"].to_dict(),
                                                               planes_confirmed=True))
    at = app(s.id, "capture")
    ok(at)
    at.file_uploader(key="capture.upload").set_value(("broken.xlsx", b"PK\x03\x04 not really", "application/zip"))
    at.run()
    ok(at)
    errs = texts(at, "error")
    assert any(e.startswith("broken.xlsx cannot be used: ") for e in errs), errs
    assert not any(e.count("broken.xlsx") > 1 for e in errs), errs  # the file is named once
    assert not any("Traceback" in e for e in errs)
    ds, _ = make_rig(0).dataset(10, seed=9)
    p = tmp_path / "good.csv"
    write_csv(ds.subset([*range(30), 4]), p)  # the last row duplicates row 5: flagged, kept
    at.file_uploader(key="capture.upload").set_value(("good.csv", p.read_bytes(), "text/csv"))
    at.run()
    ok(at)
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["valid samples"] == "31" and metrics["used"] == "31"
    button(at, "Exclude all 1 flagged rows").click()
    at.run()
    ok(at)
    assert {m.label: m.value for m in at.metric}["used"] == "30"
    assert services.load_state(s).excluded == ("31",)
    button(at, "Include all rows").click()
    at.run()
    assert services.load_state(s).excluded == ()


def test_capture_page_says_which_rows_were_not_read(root: Path, tmp_path: Path) -> None:
    """Independent walk: a row with text in a joint column was dropped with only a count to show for it; a
    file-level warning began with a stray ': '. Both now name the file (and the line and column)."""
    s, _ = services.create_wizard_session(services.WizardState(operator="x", robot=PRESETS["HSR-JR680"].to_dict(),
                                                               planes_confirmed=True))
    ds, _ = make_rig(0).dataset(10, seed=9)
    p = tmp_path / "good.csv"
    write_csv(ds, p)
    lines = p.read_text().splitlines()
    cells = lines[7].split(",")
    cells[2] = "abc"
    lines[7] = ",".join(cells)
    body = "\n".join(lines).replace(",", ";").replace(".", ",").encode()  # semicolons, decimal commas
    at = app(s.id, "capture")
    at.file_uploader(key="capture.upload").set_value(("bad.csv", body, "text/csv"))
    at.run()
    ok(at)
    warns = texts(at, "warning")
    assert any(w.startswith("1 row(s) of bad.csv could not be read") and "line 8" in w and "q3" in w for w in warns), warns
    assert not any(w.startswith(":") for w in warns), warns


def test_archived_session_is_read_only(root: Path) -> None:
    s = demo_with_run(root)
    store.archive_session(s)
    for step in ("planes", "capture", "calibrate", "results"):
        at = app(s.id, step)
        ok(at)
        assert any("archived: it is read-only" in t for t in texts(at, "warning")), step
    at = app(s.id, "calibrate")
    assert button(at, "Run calibration").disabled
    at = app(s.id, "planes")
    assert button(at, "Confirm planes and settings").disabled
    at = app(s.id, "capture")
    assert at.radio(key="w.source").disabled


def test_reload_and_second_tab_share_the_stored_state(root: Path) -> None:
    s = services.ensure_demo_session(root)
    tab1 = app(s.id, "calibrate")
    tab2 = app(s.id, "select")
    tab1.radio(key="w.kinematics").set_value("strong")
    tab1.run()
    tab2.toggle(key="w.select_enabled").set_value(True)
    tab2.run()
    tab2.number_input(key="w.select_k").set_value(9)
    tab2.run()
    ok(tab1), ok(tab2)
    st = services.load_state(s)
    assert st.kinematics == "strong" and st.select_enabled and st.select_k == 9  # no lost update
    reload = app(s.id, "calibrate")  # a reload: fresh session_state, same URL
    ok(reload)
    assert reload.radio(key="w.kinematics").value == "strong"
    tab1.switch_page("steps/select.py")
    tab1.run()
    assert tab1.number_input(key="w.select_k").value == 9  # the other tab's change is shown


def test_resume_from_the_archive_goes_to_the_first_open_step(root: Path) -> None:
    s = services.ensure_demo_session(root)
    at = app(None, "archive")
    ok(at)
    at.selectbox(key="archive.id").set_value(s.id)
    at.run()
    button(at, "Resume this session").click()
    at.run()
    ok(at)
    assert at.session_state["robocal.sid"] == s.id
    assert at.title[0].value == "5 · Calibrate"  # planes confirmed, samples captured, no selection asked for
