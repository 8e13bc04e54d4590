"""The typed wizard state: round trip through the manifest, validation messages, step locking, the verdict."""

from __future__ import annotations

from dataclasses import replace

import pytest

from app.state import (
    MIN_SAMPLES,
    PlaneSpec,
    Progress,
    WizardState,
    first_open_step,
    planes_problems,
    settings_problems,
    step_status,
    verdict,
)
from robocal.kinematics import PRESETS


def test_manifest_round_trip_keeps_every_field() -> None:
    st = WizardState(session_id="s1", operator="ann", robot=PRESETS["UR5"].to_dict(), robot_source="preset:UR5",
                     planes=(PlaneSpec("A", 10.0), PlaneSpec("B", 80.0)), planes_confirmed=True, sigma_L_mm=0.05,
                     threshold_mm=0.25, anchor="shared", source="sim", excluded=("3", "S1!7"), select_enabled=True,
                     select_k=12, selector="de", method="lm", compare=("pso",), kinematics="strong", seed=4)
    manifest = {"id": "s1", "status": "captured", "created": "x", **st.manifest_fields()}
    back = WizardState.from_manifest(manifest)
    assert back == replace(st, status="captured")
    assert manifest["planes"][1]["normal"] == pytest.approx([-0.984807753, 0.0, 0.173648178])


def test_bad_wizard_values_fall_back_to_defaults() -> None:
    manifest = {"id": "s", "status": "new", "created": "x", "planes": [{"label": "P1"}],
                "wizard": {"select_k": "many", "sigma_L_mm": float("nan"), "excluded": "not a list", "bogus": 1,
                           "threshold_mm": "0.5"}}
    st = WizardState.from_manifest(manifest)
    d = WizardState()
    assert (st.select_k, st.sigma_L_mm, st.excluded, st.threshold_mm) == (d.select_k, d.sigma_L_mm, (), 0.5)
    assert st.planes == (PlaneSpec("P1", 0.0),)


def test_plane_and_settings_messages() -> None:
    assert planes_problems([]) == ["at least one plane is needed"]
    msgs = planes_problems([PlaneSpec("P1"), PlaneSpec("P1"), PlaneSpec(""), PlaneSpec("a,b"), PlaneSpec("x", 200)])
    assert msgs == [
        "plane 2: label 'P1' is used twice",
        "plane 3: the label is empty",
        "plane 4: label 'a,b' must be at most 40 characters without , ' \" or line breaks",
        "plane 5: tilt must be between 0 and 180 degrees, got 200",
    ]
    bad = replace(WizardState(), sigma_L_mm=0.0, threshold_mm=-1.0, anchor="moved")
    assert settings_problems(bad) == [
        "cable noise σ_L must be in (0, 10] mm, got 0",
        "acceptance threshold must be in (0, 100] mm, got -1",
        "anchor must be one of auto, per-plane, shared, got 'moved'",
    ]


def test_steps_unlock_in_order() -> None:
    st = WizardState()
    s = step_status(st, Progress())
    assert [k for k, v in s.items() if v.unlocked] == ["session", "archive"]
    assert s["planes"].reason == "no session is open: create a new one or resume one in step 1"
    # issue 13.6: with no session every later step names the missing session, not missing samples
    assert {k: v.reason for k, v in s.items() if not v.unlocked} == {
        k: "no session is open: create a new one or resume one in step 1"
        for k in ("planes", "capture", "select", "calibrate", "results")}
    st = replace(st, session_id="x")
    s = step_status(st, Progress())
    assert s["session"].done and s["planes"].unlocked and not s["capture"].unlocked
    assert first_open_step(s) == "planes"
    st = replace(st, planes_confirmed=True)
    s = step_status(st, Progress(n_valid=MIN_SAMPLES - 1))
    assert s["capture"].unlocked and not s["capture"].done and not s["select"].unlocked
    assert s["select"].reason == (f"{MIN_SAMPLES - 1} valid samples in use; at least {MIN_SAMPLES} are needed: "
                                  "capture or upload more (or include excluded ones) in step 3")
    assert step_status(st, Progress())["calibrate"].reason.startswith("no valid samples yet")
    s = step_status(st, Progress(n_valid=18, plane_mismatch=("P3",)))
    assert not s["capture"].done  # samples on planes that are not configured: the reason says so
    assert s["calibrate"].reason == ("the samples on plane P3 are on no configured plane: add the plane in step 2, "
                                     "or exclude those samples in step 3")
    assert "not confirmed" in step_status(replace(st, planes_confirmed=False), Progress(n_valid=50))["capture"].reason
    s = step_status(st, Progress(n_valid=50))
    assert s["select"].done and s["calibrate"].unlocked and not s["results"].unlocked
    assert not step_status(replace(st, select_enabled=True), Progress(n_valid=50))["select"].done
    s = step_status(st, Progress(n_valid=50, n_runs=1))
    assert s["results"].unlocked and s["calibrate"].done and first_open_step(s) == "results"


def test_verdict_sentences() -> None:
    assert verdict(0.25, 0.3) == (True, "PASS: test RMSE 0.250 mm ≤ acceptance threshold 0.300 mm")
    assert verdict(0.31, 0.3) == (False, "FAIL: test RMSE 0.310 mm > acceptance threshold 0.300 mm")
    assert verdict(None, 0.3)[0] is None and verdict(float("nan"), 0.3)[0] is None


def test_broken_robot_locks_everything_after_step_one() -> None:
    st = WizardState(session_id="x", robot={"name": "bad", "dh": []}, planes_confirmed=True)
    s = step_status(st, Progress(n_valid=100, n_runs=1))
    assert not s["session"].done and not s["planes"].unlocked


def test_a_session_calibrated_by_the_cli_keeps_its_plane_tilts_in_the_wizard(tmp_path) -> None:
    """``robocal calibrate --session-dir`` stores the fitted planes (label, normal, offset) as the session's planes;
    the wizard opening that session reads each tilt from the normal instead of setting every plane to 0°."""
    import sessions as store
    from robocal.calibrate import CalibrationOptions, calibrate
    from robocal.sim import make_rig
    from sessions.calibration_io import save_calibration

    rig = make_rig(3, clean=True)
    ds, _ = rig.dataset(30, seed=1)
    res = calibrate(ds, rig.nominal, CalibrationOptions(drift="none", kinematics="nominal"))
    s = store.session_at(tmp_path / "cli-session", create=True, robot=rig.nominal)
    save_calibration(s, None, "lm", res)
    planes = WizardState.from_manifest(store.read_manifest(s)).planes
    assert [p.label for p in planes] == ["P1", "P2", "P3"]
    assert [p.tilt_deg for p in planes] == pytest.approx([0.0, 45.0, 90.0], abs=2.0)
