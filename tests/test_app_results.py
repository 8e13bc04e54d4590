"""The Results page's services and page: exports a controller can use (URDF, joint offsets, DH CSV, a compensated
program), why no correction is supported and the next measurement planned, the MCS run next to all samples,
fit-time glitches apart from import issues (with the file's lines), one-click exclude-and-recalibrate, re-measure
only with a rig; the plane check; the viewer's idle stop."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest

import sessions as store
from app import advice, export_service, services, viewer_service, worker
from app.state import PlaneSpec, WizardState
from robocal.data import Dataset
from robocal.io import load_dataset_bytes, write_csv
from robocal.kinematics import PRESETS
from robocal.sim import make_rig

MAIN = str(Path(__file__).resolve().parents[1] / "app" / "main.py")


def glitchy_csv(path: Path, n_per_plane: int = 30, n_glitch: int = 4, seed: int = 2) -> tuple[Path, set[int]]:
    """Simulated-rig samples (kinematic errors, no random glitches) with ``n_glitch`` 20 mm cable glitches."""
    clean, _ = make_rig(seed, glitch_rate=0.0).dataset(n_per_plane, seed=3)
    bad = np.zeros(len(clean), dtype=bool)
    bad[np.random.default_rng(1).choice(len(clean), n_glitch, replace=False)] = True
    ds = Dataset.from_arrays(clean.q_deg, clean.L_mm + 20.0 * bad, clean.D_mm, clean.plane, order=clean.order)
    write_csv(ds, path)
    return path, set(ds.row[bad].tolist())


def session_with_run(root: Path, data: bytes, name: str = "sim.csv", method: str = "lm",
                     **kw: Any) -> tuple[store.Session, WizardState, services.LoadedData, dict[str, Any]]:
    st = WizardState(operator="t", robot=PRESETS["HSR-JR680"].to_dict(), planes_confirmed=True, method=method, **kw)
    s, _ = services.create_wizard_session(st, root)
    st, _, _ = services.import_upload(s, name, data)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    w = worker.start_worker(s, loaded.ds, st.robot_model(), services.run_specs(st), st.threshold_mm)
    w.join(180)
    assert w.snapshot().state == "done", w.snapshot().error
    return s, st, loaded, store.load_result(s, w.snapshot().finished[0])


@pytest.fixture(scope="module")
def corrected(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], WizardState, Dataset]:
    """A run that corrects the kinematics (simulated rig, DH errors of ~1 mm)."""
    d = tmp_path_factory.mktemp("corrected")
    ds, _ = make_rig(0).dataset(40, seed=5)
    write_csv(ds, d / "sim.csv")
    import os

    os.environ["ROBOCAL_DATA"] = str(d / "data")
    try:
        _, st, loaded, res = session_with_run(d / "data", (d / "sim.csv").read_bytes())
    finally:
        del os.environ["ROBOCAL_DATA"]
    assert res["model_selection"]["kinematics"] != "nominal"
    return res, st, loaded.ds


# ------------------------------------------------------------------------------------------------ exports
def test_exports_of_a_corrected_run(corrected: tuple[dict[str, Any], WizardState, Dataset]) -> None:
    """Issue 15.4: Results → Export: URDF, joint offsets, DH CSV, and a compensated program."""
    res, st, ds = corrected
    urdf = export_service.export_file(res, st.robot, "lm", "urdf").decode()
    assert urdf.lstrip().startswith("<?xml") and urdf.count("<joint ") >= 6
    offsets = export_service.export_file(res, st.robot, "lm", "joint-offsets").decode()
    assert len([ln for ln in offsets.splitlines() if ln and not ln.startswith("#")]) == 7  # header + 6 joints
    assert "Sign convention" in offsets
    dh = [ln for ln in export_service.export_file(res, st.robot, "lm", "dh-csv").decode().splitlines()
          if ln and not ln.startswith("#")]
    # header, 24 DH rows and the HSR-JR680's one tilt (J2 ∥ J3)
    assert dh[0].startswith("parameter,joint,unit,nominal,calibrated,delta,std,status,exported") and len(dh) == 26
    assert dh[-1].startswith("beta2,2,deg,")
    program = "q1,q2,q3,q4,q5,q6,name\n" + "".join(",".join(f"{v:.4f}" for v in q) + f",p{i}\n"
                                                     for i, q in enumerate(ds.q_deg[:12]))
    out = export_service.compensate_upload(res, st.robot, "lm", program.encode(), "program.csv")
    assert not out.failures and out.corrected is not None
    lines = out.corrected.decode().splitlines()
    assert lines[0].startswith("row,name,q1") and len(lines) == 13
    assert float(out.comp.uncorrected_mm.max()) > 0.1 and float(out.comp.residual_mm.max()) < 1e-3
    # one robot (issue 21.3): every download is the ungated calibrated model the program was compensated on
    for text in (urdf, offsets, "\n".join(dh)):
        assert "gate off" in text
    cal = [float(ln.split(",")[4]) for ln in dh[1:]]
    assert np.allclose([float(ln.split(",")[8]) for ln in dh[1:]], cal, rtol=0, atol=0)  # exported == calibrated
    # the claim is what the calibration predicts for the real robot, the base frame offset named
    assert "predicts the corrected targets within" in out.summary[2]
    assert out.summary[-1].startswith("Base frame offset (not compensated")
    with pytest.raises(ValueError, match=r"^bad\.csv: .*row 2"):
        export_service.compensate_upload(res, st.robot, "lm", b"q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n1,2,x,4,5,6\n",
                                         "bad.csv")


def test_nothing_to_export_from_a_nominal_run(corrected: tuple[dict[str, Any], WizardState, Dataset]) -> None:
    res, st, _ = corrected
    nominal = replace_key(res, "model_selection", kinematics="nominal")
    with pytest.raises(ValueError, match=r"no calibrated kinematics"):
        export_service.export_file(nominal, st.robot, "lm", "urdf")


def replace_key(d: dict[str, Any], key: str, **kw: Any) -> dict[str, Any]:
    out = dict(d)
    out[key] = {**d[key], **kw}
    return out


# ------------------------------------------------------------------------- why, and the next measurement
def test_why_and_next_measurement_on_the_hsrp_layout(hsrp_path: Path) -> None:
    """Issue 13.2 on the project's own data: no correction is supported; the reasons name the causes with numbers
    (one tool orientation per plane, nearly parallel planes, the moved anchor) and the planned measurement has
    poses per plane with varied tool orientation and a predicted accuracy."""
    from robocal.calibrate import CalibrationOptions, calibrate

    ds = load_dataset_bytes(hsrp_path.read_bytes(), "HSR-P.xlsx")
    robot = PRESETS["HSR-JR680"]
    res = calibrate(ds, robot, CalibrationOptions(method="lm", select_k=30))
    assert res["model_selection"]["kinematics"] == "nominal"
    why = advice.why_no_correction(res, ds, robot)
    assert any(w.startswith("One tool orientation per plane") for w in why), why
    assert any(w.startswith("Nearly parallel planes") for w in why), why
    assert any(w.startswith("The drawstring anchor moved") for w in why), why
    assert not any(w.startswith("The drawstring anchor moved")
                   for w in advice.why_no_correction(res, ds, robot, anchor_said=True))
    nm = advice.next_measurement(res, ds, robot)
    assert nm.plan.q_deg.shape == (120, 6) and nm.predicted_rms_mm is not None and nm.predicted_rms_mm < 0.5
    csv = nm.poses_csv().decode().splitlines()
    assert csv[0] == "q1,q2,q3,q4,q5,q6,plane,pose_id" and len(csv) == 121
    assert nm.sentence().startswith("Measure 40 poses on each plane (HSR-P1, HSR-P2, HSR-P3) with the tool tilted")
    from robocal.kinematics import fk_jacobian

    z = fk_jacobian(robot, nm.plan.q_deg[nm.plan.plane == "HSR-P1"])[1]
    assert np.degrees(np.arccos(np.clip(z @ z.mean(axis=0) / np.linalg.norm(z.mean(axis=0)), -1, 1))).max() > 5.0


def test_no_false_reasons_on_a_well_designed_rig(corrected: tuple[dict[str, Any], WizardState, Dataset]) -> None:
    res, st, ds = corrected
    why = advice.why_no_correction(res, ds, st.robot_model())
    assert not any(w.startswith(("One tool orientation", "Nearly parallel", "The drawstring anchor")) for w in why)


# ------------------------------------------------------------------------------ MCS vs all, glitches, lines
def test_selection_cost_compares_the_same_held_out_samples(root: Path, tmp_path: Path) -> None:
    p, _ = glitchy_csv(tmp_path / "g.csv")
    st = WizardState(operator="t", robot=PRESETS["HSR-JR680"].to_dict(), planes_confirmed=True, method="lm",
                     select_enabled=True, select_k=10)
    s, _ = services.create_wizard_session(st, root)
    st, _, _ = services.import_upload(s, "g.csv", p.read_bytes())
    st = services.save_fields(s, select_enabled=True, select_k=10)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    sel = services.compute_selection(loaded.ds, st.robot_model(), st)
    w = worker.start_worker(s, loaded.ds, st.robot_model(), services.run_specs(st), st.threshold_mm, sel)
    w.join(180)
    main = store.load_result(s, "lm-mcs")
    cost = services.selection_cost(s, main)
    assert cost is not None and cost.reference_run == "lm" and cost.n_selected == 30
    ref = store.load_result(s, "lm")
    # the same held-out samples for both runs: those neither run flags as a gross error
    both = {(r.get("sheet", ""), r["row"]) for r in main["test_rows"]} & {(r.get("sheet", ""), r["row"])
                                                                          for r in ref["test_rows"]}
    assert cost.n_test == len(both) and 0 < cost.n_test <= main["n_test"]
    if len(main["test_rows"]) == len(ref["test_rows"]) == cost.n_test:
        assert cost.selected_mm == pytest.approx(main["metrics"]["test"]["rmse_mm"])
        assert cost.all_mm == pytest.approx(ref["metrics"]["test"]["rmse_mm"])
    assert cost.selected_mm < 1.0 and cost.all_mm < 1.0  # the 20 mm glitches do not decide the comparison
    assert cost.sentence().startswith(f"With all {ref['n_train']} training samples (run lm) the error on the "
                                      f"{cost.n_test} held-out samples that neither run flags")
    assert services.selection_cost(s, ref) is None


def test_fit_glitches_apart_from_import_issues_with_lines(root: Path, tmp_path: Path) -> None:
    """Issue 13.4/13.5: the fit's gross reading errors and the import's issues are separate tables, both with the
    line the user's file shows; the glitch poses can be captured again (with a rig)."""
    p, bad_rows = glitchy_csv(tmp_path / "g.csv")
    text = p.read_text().splitlines()
    text.insert(5, text[4])  # a duplicate row: an import issue
    p.write_text("\n".join(text) + "\n")
    s, st, loaded, res = session_with_run(root, p.read_bytes(), "g.csv")
    lines = services.line_map(loaded.ds)
    g = services.fit_glitches(res, lines)
    imp = services.import_issues(res, lines)
    assert g and all(i.part in ("train", "test") for i in g) and all(i.line == i.row + 1 for i in g)
    assert {i.row for i in g} & {r if r < 5 else r + 1 for r in bad_rows}  # the injected glitches (rows shifted)
    assert imp and all(i.part is None for i in imp) and imp[0].kind == "duplicate" and imp[0].line == 6
    poses = services.remeasure_poses(g)
    assert len(poses) == len(g) and poses[0].pose_id == f"remeasure-{g[0].plane}-{g[0].line}"


def test_results_page_exclude_and_recalibrate_in_one_click(root: Path, tmp_path: Path) -> None:
    """Issue 11.2 / 13.4: an uploaded file with glitches offers "exclude the flagged samples and recalibrate" (one
    click starts the run with exclude_outliers) and no "re-measure now" (no rig is connected)."""
    p, _ = glitchy_csv(tmp_path / "g.csv")
    s, st, loaded, res = session_with_run(root, p.read_bytes(), "g.csv")
    at = AppTest.from_file(MAIN, default_timeout=120)
    at.query_params["session"] = s.id
    at.run()
    at.switch_page("steps/results.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    labels = [b.label for b in at.button]
    assert "Exclude the flagged samples and recalibrate" in labels
    assert not any("Re-measure" in b for b in labels)
    assert any("to re-measure them, connect the rig in step 3" in str(c.value) for c in at.caption)
    assert not any("re-measure these poses now" in str(w.value).lower() for w in at.warning)
    # how the fit treats them, in numbers that match the table (not "no weight" for down-weighted rows)
    n_train = sum(1 for i in res["data_issues"] if i.get("kind") == "glitch" and i.get("part") == "train")
    gross = next(str(w.value) for w in at.warning if "far off the fitted model" in str(w.value))
    assert f"the robust fit gives the {n_train} training one(s) little or no weight" in gross.lower()
    assert "nothing was dropped silently" in gross
    next(b for b in at.button if b.label == "Exclude the flagged samples and recalibrate").click()
    at.run()
    w = worker.get_worker(s)
    assert w is not None
    w.join(180)
    snap = w.snapshot()
    assert snap.state == "done" and snap.finished == ["lm-2"]
    again = store.load_result(s, "lm-2")
    assert again["exclusion"]["excluded"] >= 1 and any(i.get("excluded") for i in again["data_issues"]
                                                        if i.get("kind") == "glitch")


# ---------------------------------------------------------------------------------------------- plane check
def test_plane_check_offers_fitted_tilts_and_warns_only_on_a_conflict() -> None:
    """Issue 13.6: a plane whose tilt differs from the one typed in step 2 is offered its fitted tilt (no
    warning); samples that are not on one plane (a wrong label) are the conflict that warns."""
    rig = make_rig(0)
    ds, _ = rig.dataset(30, seed=1)
    typed = (PlaneSpec("P1", 0.0), PlaneSpec("P2", 10.0), PlaneSpec("P3", 90.0))
    check = services.plane_check(ds, rig.nominal, typed)
    assert check.conflicts == () and check.fitted is not None
    assert [p.label for p in check.fitted] == ["P1", "P2", "P3"] and abs(check.fitted[1].tilt_deg - 45.0) < 2.0
    assert "the data say" in check.table.loc[1, "check"] and check.table.loc[0, "check"] == "ok"
    mixed = Dataset.from_arrays(ds.q_deg, ds.L_mm, ds.D_mm, np.where(np.arange(len(ds)) % 7 == 0, "P1", ds.plane))
    bad = services.plane_check(mixed, rig.nominal, (PlaneSpec("P1", 0.0), PlaneSpec("P2", 45.0), PlaneSpec("P3", 90.0)))
    assert len(bad.conflicts) == 1 and bad.conflicts[0].startswith("plane P1: the contact points are")
    assert check.table.notna().all().all() and bad.table.notna().all().all()


# ------------------------------------------------------------------------------------------------- viewer
class FakeProc:
    def __init__(self) -> None:
        self.stopped = False

    def poll(self) -> int | None:
        return 0 if self.stopped else None


def test_viewer_is_stopped_when_idle(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 13.9: the Rerun viewer kept ~0.6 core busy after the browser closed. It is stopped IDLE_S after the
    page that shows it stopped touching it."""
    stopped: list[FakeProc] = []

    def fake_stop(proc: FakeProc, timeout: float = 5.0) -> int:
        proc.stopped = True
        stopped.append(proc)
        return 0

    import sessions.viewer

    monkeypatch.setattr(sessions.viewer, "stop_viewer", fake_stop)
    proc = FakeProc()
    viewer_service._CURRENT.update(proc=proc, url="http://127.0.0.1:1/", session="x", touched=time.monotonic())
    try:
        assert viewer_service.current() == ("x", "http://127.0.0.1:1/")
        now = time.monotonic()
        assert not viewer_service.stop_if_idle(now=now + viewer_service.IDLE_S - 1)
        assert viewer_service.touch()
        assert not viewer_service.stop_if_idle(now=time.monotonic() + viewer_service.IDLE_S / 2)
        assert viewer_service.stop_if_idle(now=time.monotonic() + viewer_service.IDLE_S + 1)
        assert stopped == [proc] and viewer_service.current() is None and not viewer_service.touch()
    finally:
        viewer_service._CURRENT.clear()


def test_poses_csv_upload_for_the_capture_step(tmp_path: Path) -> None:
    from app import rig_service

    ok = rig_service.poses_from_upload(b"q1,q2,q3,q4,q5,q6,plane,pose_id\n1,2,3,4,5,6,P1,a\n", "plan.csv")
    assert [(p.pose_id, p.plane, p.q_deg) for p in ok] == [("a", "P1", (1.0, 2.0, 3.0, 4.0, 5.0, 6.0))]
    with pytest.raises(ValueError, match=r"^plan\.csv: .*'q6'"):
        rig_service.poses_from_upload(b"q1,q2,q3,q4,q5,plane\n1,2,3,4,5,P1\n", "plan.csv")


def test_live_figure_updated_in_place_equals_a_new_drawing() -> None:
    """The live plot refreshes the figure drawn before while its layout (runs, phases) is the same."""
    from app import figures

    def recs(n: int) -> dict[str, list[dict[str, Any]]]:
        return {"a": [{"step": i + 1, "phase": "setup" if i < 2 else "weights" if i < 40 else "solve",
                       "cost": 100.0 / (i + 1), "cable_rms_mm": 0.1 + 1.0 / (i + 1)} for i in range(n)],
                "b": [{"step": i + 1, "phase": "setup" if i < 5 else "weights", "cost": 50.0 / (i + 1),
                       "cable_rms_mm": 0.2} for i in range(max(n - 30, 0))]}

    old, new = recs(45), recs(60)
    assert figures.convergence_layout(old) == figures.convergence_layout(new)
    assert figures.convergence_layout(recs(30)) != figures.convergence_layout(new)  # "solve" not there yet
    fig = figures.convergence_figure(old)
    figures.update_convergence_figure(fig, new)
    fresh = figures.convergence_figure(new)
    assert [list(t.x) for t in fig.data] == [list(t.x) for t in fresh.data]
    assert [list(t.y) for t in fig.data] == [list(t.y) for t in fresh.data]
    assert [(s.x0, s.x1) for s in fig.layout.shapes] == [(s.x0, s.x1) for s in fresh.layout.shapes]


def test_phase_labels_do_not_run_into_each_other() -> None:
    """A phase band too narrow on the whole axis (all runs' steps) gets no label: SA's 20-step noise model on a
    141-step axis (PSO ran longer) printed "noise model" over "final solve"; the last band may run on."""
    from robocal_plots import _bands

    def run(setup: int, weights: int, solve: int) -> list[dict[str, Any]]:
        ph = ["setup"] * setup + ["weights"] * weights + ["solve"] * solve
        return [{"step": i + 1, "phase": p, "cost": 1.0} for i, p in enumerate(ph)]

    wide = {ph: w for ph, _, _, w in _bands({"sa": run(0, 21, 80), "pso": run(0, 21, 120)})}
    assert wide == {"weights": False, "solve": True}
    wide = {ph: w for ph, _, _, w in _bands({"ampc": run(12, 24, 5)})}
    assert wide == {"setup": True, "weights": True, "solve": True}
