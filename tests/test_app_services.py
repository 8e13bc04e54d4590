"""app/services, app/worker, app/report, app/viewer_service without streamlit: uploads, exclusions, selection,
the calibration worker (live records, stop), exports, the archive, the demo session."""

from __future__ import annotations

import io
import json
import threading
import time
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import sessions as store
from app import report, services, viewer_service, worker
from app.state import PlaneSpec, WizardState
from drivers.joints import read_poses
from robocal.data import Dataset
from robocal.io import DataFormatError, write_csv
from robocal.kinematics import PRESETS, RobotModel
from robocal.result import CalibrationResult
from robocal.sim import make_rig


def new_session(root: Path, **kw: object) -> store.Session:
    st = WizardState(operator="tester", robot=PRESETS["HSR-JR680"].to_dict(), planes_confirmed=True)
    session, _ = services.create_wizard_session(replace(st, **kw), root)  # type: ignore[arg-type]
    return session


# ------------------------------------------------------------------------------------------------ uploads
BAD_UPLOADS = [
    ("notes.pdf", b"%PDF-1.4", "notes.pdf: unsupported file type; expected a CSV"),
    ("empty.csv", b"", "empty.csv: file is empty"),
    ("header.csv", b"q1,q2,q3,q4,q5,q6,L,D,plane\n", "header.csv: no data rows"),
    ("cols.csv", b"q1,q2,q3\n1,2,3\n", "cols.csv: missing column"),
    ("junk.xlsx", b"this is not a workbook", "junk.xlsx"),
    ("words.csv", b"q1,q2,q3,q4,q5,q6,L,D,plane\na,b,c,d,e,f,g,h,P1\n", "words.csv: no valid rows"),
    ("../../etc/passwd", b"root:x:0:0", "passwd: unsupported file type"),
]


@pytest.mark.parametrize(("name", "data", "message"), BAD_UPLOADS, ids=[b[0] for b in BAD_UPLOADS])
def test_bad_uploads_give_a_message_and_store_nothing(root: Path, name: str, data: bytes, message: str) -> None:
    s = new_session(root)
    before = services.load_state(s)
    with pytest.raises(DataFormatError) as exc:
        services.import_upload(s, name, data)
    assert message in str(exc.value)
    assert "Traceback" not in str(exc.value)
    assert not (s.path / services.UPLOAD_DIR).exists() or not any((s.path / services.UPLOAD_DIR).iterdir())
    assert services.load_state(s) == before


def test_upload_size_limit(root: Path, monkeypatch: pytest.MonkeyPatch, sim_csv: bytes) -> None:
    monkeypatch.setattr(services.data, "MAX_UPLOAD_BYTES", 1000)  # the module that reads it
    with pytest.raises(DataFormatError, match=r"sim.csv: 0.0 MB is larger than the 0 MB limit"):
        services.parse_upload(sim_csv, "sim.csv")


def test_import_upload_adopts_planes_and_caches(root: Path) -> None:
    s = new_session(root)
    ds, _ = make_rig(0).dataset(8, seed=2)
    ds = replace(ds, plane=np.where(ds.plane == "P1", "floor", np.where(ds.plane == "P2", "ramp", "wall")))
    buf = io.StringIO()
    p = root.parent / "relabelled data.csv"
    write_csv(ds, p)
    del buf
    state, got, notices = services.import_upload(s, "relabelled data.csv", p.read_bytes())
    assert (s.path / "upload" / "relabelled_data.csv").read_bytes() == p.read_bytes()
    assert state.upload_file == "relabelled_data.csv" and state.source == "upload"
    assert state.planes == (PlaneSpec("floor", 0.0), PlaneSpec("ramp", 45.0), PlaneSpec("wall", 90.0))
    assert notices and "floor, ramp, wall" in notices[0]
    a = services.load_session_data(s, state)
    b = services.load_session_data(s, state)
    assert a is b and a is not None and len(a.ds) == 24 and a.origin == "upload:relabelled_data.csv"
    assert services.progress(s, state).n_valid == 24


def test_exclusions_flags_and_table(root: Path) -> None:
    s = new_session(root)
    ds, _ = make_rig(1).dataset(15, seed=3)
    dup = ds.subset(np.r_[np.arange(8), 3, np.arange(8, len(ds))])  # row 9 repeats row 4: flagged, kept
    p = root.parent / "dup.csv"
    write_csv(replace(dup, order=np.arange(len(dup), dtype=float)), p)
    text = p.read_text().splitlines()
    text[9] = ",".join(text[4].split(",")[:-1] + [text[9].split(",")[-1]])  # identical values, own seq
    p.write_text("\n".join(text) + "\n")
    state, _, _ = services.import_upload(s, "dup.csv", p.read_bytes())
    loaded = services.load_session_data(s, state)
    assert loaded is not None
    flagged = services.flagged_keys(loaded)
    assert flagged == ["9"]  # 1-based data row of the copy
    state = services.save_fields(s, excluded=flagged)
    act = services.active_dataset(loaded, state.excluded)
    assert len(act) == len(loaded.ds) - 1 and 9 not in act.row.tolist()
    table = services.sample_table(loaded, replace(state, planes=(PlaneSpec("P1"), PlaneSpec("P2"))))
    row9 = table[table["line"] == 10].iloc[0]  # data row 9 is line 10 of the file (header = line 1)
    assert "row" not in table.columns  # the UI shows lines (issue 13.5)
    assert bool(row9["exclude"]) and "duplicate pose in" in row9["flags"]
    assert "exact duplicate of line 5 (data row 4)" in row9["flags"] and "data row 9" not in row9["flags"]
    issues = services.import_issue_table(loaded.ds)
    assert issues.to_dict("records")[0]["line"] == 10 and issues.notna().all().all()
    assert table[table["plane"] == "P3"]["flags"].str.contains("'P3' is not one of the configured planes").all()
    assert "sheet" not in table.columns


def test_save_fields_merges_concurrent_changes_and_refuses_archived(root: Path) -> None:
    s = new_session(root)
    errors: list[Exception] = []

    def set_many(field: str, values: list[object]) -> None:
        try:
            for v in values:
                services.save_fields(s, **{field: v})
        except Exception as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    t1 = threading.Thread(target=set_many, args=("select_k", list(range(5, 25))))
    t2 = threading.Thread(target=set_many, args=("operator", [f"op{i}" for i in range(20)]))
    t1.start(), t2.start()
    t1.join(30), t2.join(30)
    st = services.load_state(s)
    assert not errors and st.select_k == 24 and st.operator == "op19"
    with pytest.raises(ValueError, match="unknown wizard field"):
        services.save_fields(s, colour="red")
    store.archive_session(s)
    with pytest.raises(services.ReadOnlyError, match="is archived; it is read-only"):
        services.save_fields(s, select_k=3)
    with pytest.raises(services.ReadOnlyError):
        services.import_upload(s, "x.csv", b"q1\n")


def test_robot_json_upload_messages() -> None:
    good = json.dumps(PRESETS["UR5"].to_dict()).encode()
    assert services.robot_from_json_bytes(good, "ur5.json")["name"] == "UR5"
    with pytest.raises(ValueError, match=r"r.json: not valid JSON \(line 1, column 2"):
        services.robot_from_json_bytes(b"{oops", "r.json")
    with pytest.raises(ValueError, match=r"r.json: dh\[2\] missing key 'd_mm'"):
        bad = PRESETS["UR5"].to_dict()
        del bad["dh"][2]["d_mm"]
        services.robot_from_json_bytes(json.dumps(bad).encode(), "r.json")
    with pytest.raises(ValueError, match="not UTF-8"):
        services.robot_from_json_bytes(b"\xff\xfe", "r.json")
    with pytest.raises(ValueError, match="operator: enter the name"):
        services.create_wizard_session(WizardState(operator="  "))


# ------------------------------------------------------------------------------------- selection, worker
def upload_session(root: Path, data: bytes, **kw: object) -> tuple[store.Session, WizardState, services.LoadedData]:
    s = new_session(root, **kw)
    st, _, _ = services.import_upload(s, "sim.csv", data)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    return s, st, loaded


def calibrate_on_the_preview(s: store.Session, st: WizardState, loaded: services.LoadedData,
                             sel: dict[str, Any]) -> None:
    """Run the MCS calibration after the preview: it fits on the preview's rows, reusing its selection."""
    w = worker.start_worker(s, loaded.ds, st.robot_model(), [worker.RunSpec("lm-mcs", services.build_options(st, "lm"))],
                            st.threshold_mm)
    w.join(120)
    res = store.load_result(s, "lm-mcs")
    assert sorted(res["selected_rows"]) == sorted(sel["rows"])
    assert res["selection_reused"] is True  # the preview's selection, not selected again
    typed = CalibrationResult.from_json(res)
    assert not typed.other_keys and typed.acceptance is not None  # every key the worker writes is declared
    assert typed.acceptance.threshold_mm == st.threshold_mm


def test_selection_preview_is_what_calibrate_uses(root: Path, sim_csv: bytes) -> None:
    s, st, loaded = upload_session(root, sim_csv, select_enabled=True, select_k=8, method="lm")
    sel = services.compute_selection(loaded.ds, st.robot_model(), st)
    assert len(sel["positions"]) == 24 and sel["k_per_plane"] == 8
    assert {p: sel["planes"].count(p) for p in set(sel["planes"])} == {"P1": 8, "P2": 8, "P3": 8}
    assert len(sel["k"]) == len(sel["values"]) and 8 in sel["k"]
    v = dict(zip(sel["k"], sel["values"], strict=True))
    assert v[8] == pytest.approx(sel["value"], rel=1e-9) and sel["values"] == sorted(sel["values"])
    services.save_selection(s, sel)
    assert services.load_state(s).selection_done
    calibrate_on_the_preview(s, st, loaded, sel)
    pos = services.selection_positions(store.load_selection(s), loaded, loaded.ds)
    assert sorted(pos.tolist()) == sorted(sel["positions"])
    poses_file = root.parent / "poses.csv"
    poses_file.write_bytes(services.poses_csv(loaded.ds, pos))
    poses = read_poses(poses_file)
    assert len(poses) == 24 and np.allclose([p.q_deg for p in poses], loaded.ds.q_deg[np.sort(pos)])


def test_selection_preview_skips_glitches_like_calibrate(root: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 12: the preview re-implemented the selection without the glitch screening and picked glitch rows that
    calibrate() did not use (the poses an operator would export to measure). Both now call robocal.mcs.select,
    and a calibrate() that does not reuse the preview's selection skips the same glitches and picks the same rows."""
    clean, _ = make_rig(4, glitch_rate=0.0).dataset(40, seed=3)
    glitch = np.zeros(len(clean), dtype=bool)
    glitch[np.random.default_rng(0).choice(len(clean), 8, replace=False)] = True
    ds = Dataset.from_arrays(clean.q_deg, clean.L_mm + 25.0 * glitch, clean.D_mm, clean.plane, order=clean.order)
    p = tmp_path / "glitchy.csv"
    write_csv(ds, p)
    s, st, loaded = upload_session(root, p.read_bytes(), select_enabled=True, select_k=10, method="lm")
    sel = services.compute_selection(loaded.ds, st.robot_model(), st)
    glitch_rows = set(ds.row[glitch].tolist())
    assert len(glitch_rows) >= 4 and not glitch_rows & set(sel["rows"])
    assert set(sel["glitches_skipped"]) & glitch_rows
    calibrate_on_the_preview(s, st, loaded, sel)

    # an independent calibrate() (its own model choice, no preview selection to reuse) skips the same glitch rows
    # and selects the same rows: the preview is what `robocal calibrate --select 10` would fit on
    import robocal.mcs
    from robocal.calibrate import CalibrationOptions, calibrate
    from robocal.problem import ProblemConfig

    made: list[tuple[Dataset, Any]] = []
    select = robocal.mcs.select

    def spy(train: Dataset, *args: Any, **kw: Any) -> Any:
        made.append((train, select(train, *args, **kw)))
        return made[-1][1]

    monkeypatch.setattr(robocal.mcs, "select", spy)
    opts = CalibrationOptions(method="lm", select_k=10, anchor=st.anchor, drift="auto", kinematics=st.kinematics,
                              test_fraction=st.test_fraction, seed=st.seed, index=st.select_index,
                              selector=st.selector, config=ProblemConfig(sigma_L_mm=st.sigma_L_mm,
                                                                         sigma_D_mm=st.sigma_D_mm))
    res = calibrate(loaded.ds, st.robot_model(), opts)
    assert len(made) == 1, "calibrate() selected once, on its own"
    train, own = made[0]
    assert sorted(train.row[own.glitches].tolist()) == sorted(sel["glitches_skipped"])
    assert sorted(res["selected_rows"]) == sorted(sel["rows"])


def test_worker_live_records_stop_and_single_job(root: Path, sim_csv: bytes) -> None:
    s, st, loaded = upload_session(root, sim_csv)
    specs = [worker.RunSpec("sa", services.build_options(st, "sa")), worker.RunSpec("lm", services.build_options(st, "lm"))]
    w = worker.start_worker(s, loaded.ds, st.robot_model(), specs, st.threshold_mm)
    with pytest.raises(ValueError, match="already running for this session"):
        worker.start_worker(s, loaded.ds, st.robot_model(), specs, st.threshold_mm)
    deadline = time.monotonic() + 60
    while not w.snapshot().records["sa"] and time.monotonic() < deadline:
        time.sleep(0.01)
    w.stop()
    w.join(60)
    snap = w.snapshot()
    assert snap.state == "stopped" and snap.finished == ["sa"]  # lm never started
    res = store.load_result(s, "sa")
    assert res["stopped_by_operator"] is True and res["status"] == -1
    assert len(res["history"]) >= 1
    assert all(set(r) >= {"step", "phase", "cost", "cable_rms_mm"} for r in snap.records["sa"])
    assert worker.get_worker(s) is w and not w.running


@pytest.mark.parametrize("method", ["ampc", "lm"])
def test_live_series_is_one_monotone_run_and_counts_like_the_result(root: Path, sim_csv: bytes, method: str) -> None:
    """Issue 13.1: the live plot got no iterations when the nominal kinematics were kept, and jumped back to 0
    between phases. Now every phase reports, the steps rise across the phases, and the final phase counts what
    RESULT.json reports as ``iterations``."""
    s, st, loaded = upload_session(root, sim_csv)
    for kin in ("auto", "identifiable"):
        st2 = replace(st, kinematics=kin)
        w = worker.start_worker(s, loaded.ds, st2.robot_model(), [worker.RunSpec(method, services.build_options(st2, method))],
                                st2.threshold_mm)
        w.join(120)
        snap = w.snapshot()
        assert snap.state == "done", snap.error
        recs = snap.records[method]
        steps = [r["step"] for r in recs]
        assert steps == list(range(1, len(steps) + 1))  # one monotone series across the phases
        assert recs[0]["phase"] == "setup" and {r["phase"] for r in recs} <= {"setup", "weights", "solve"}
        saved = snap.finished[-1]
        res = store.load_result(s, saved)
        assert worker.final_iterations(recs) == res["iterations"] == snap.iterations[saved]
        # the operator's plane settings stay the session's planes (the fitted ones are in the result)
        assert [p["label"] for p in store.read_manifest(s)["planes"]] == [p.label for p in st2.planes]
        assert all("tilt_deg" in p for p in store.read_manifest(s)["planes"])
        assert snap.choice is not None and snap.choice[0] == snap.choice[1]  # the model choice's progress ended


def test_rerun_is_a_new_run_and_keeps_its_verdict(root: Path, sim_csv: bytes) -> None:
    """Issue 13.7: a re-run replaced the earlier run, and a later threshold re-graded old runs."""
    s, st, loaded = upload_session(root, sim_csv, threshold_mm=10.0)
    spec = [worker.RunSpec("lm", services.build_options(st, "lm"))]
    worker.start_worker(s, loaded.ds, st.robot_model(), spec, 10.0).join(120)
    worker.start_worker(s, loaded.ds, st.robot_model(), spec, 0.0001).join(120)
    assert store.list_runs(s) == ["lm", "lm-2"]
    first, second = store.load_result(s, "lm"), store.load_result(s, "lm-2")
    assert first["acceptance"]["threshold_mm"] == 10.0 and first["acceptance"]["passed"] is True
    assert second["acceptance"]["threshold_mm"] == 0.0001 and second["acceptance"]["passed"] is False
    from app.state import run_verdict

    assert run_verdict(first, 0.0001)[:1] == (True,) and run_verdict(first, 0.0001)[2] == 10.0
    assert run_verdict({k: v for k, v in first.items() if k != "acceptance"}, 0.0001)[0] is False  # old runs


def test_mcs_run_is_compared_with_all_samples(root: Path, sim_csv: bytes) -> None:
    """Issue 13.3: an MCS run on recorded samples comes with the same method on all samples."""
    s, st, loaded = upload_session(root, sim_csv, select_enabled=True, select_k=8, method="lm")
    sel = services.compute_selection(loaded.ds, st.robot_model(), st)
    services.save_selection(s, sel)
    specs = services.run_specs(st)
    assert [(x.run, x.role, x.options.select_k) for x in specs] == [("lm-mcs", "main", 8), ("lm", "all samples", None)]
    w = worker.start_worker(s, loaded.ds, st.robot_model(), specs, st.threshold_mm, store.load_selection(s))
    w.join(120)
    snap = w.snapshot()
    assert snap.finished == ["lm-mcs", "lm"] and snap.choice_reused  # the model choice of the preview
    main, ref = store.load_result(s, "lm-mcs"), store.load_result(s, "lm")
    assert main["all_samples_run"] == "lm" and ref["reference_for"] == "lm-mcs" and "selected_rows" not in ref
    assert main["selection_check"] == {"same": True, "preview": 24, "run": 24}
    assert ref["n_train"] > main["n_train"] == 24 and ref["n_test"] == main["n_test"]


def test_worker_reports_bad_input_without_raising(root: Path, sim_csv: bytes) -> None:
    s, st, loaded = upload_session(root, sim_csv)
    tiny = loaded.ds.subset(np.arange(6))
    w = worker.start_worker(s, tiny, st.robot_model(), [worker.RunSpec("lm", services.build_options(st, "lm"))], st.threshold_mm)
    w.join(60)
    snap = w.snapshot()
    assert snap.state == "failed" and "each plane needs at least 10 distinct poses" in snap.error


def test_exports_and_report(root: Path, sim_csv: bytes) -> None:
    s, st, loaded = upload_session(root, sim_csv, threshold_mm=0.3)
    w = worker.start_worker(s, loaded.ds, st.robot_model(), [worker.RunSpec("ampc", services.build_options(st, "ampc"))], st.threshold_mm)
    w.join(120)
    res = store.load_result(s, "ampc")
    assert json.loads(services.result_json_bytes(res))["dh_table"] == res["dh_table"]
    robot = RobotModel.from_dict(json.loads(services.robot_json_bytes(res, st.robot_model(), "ampc")))
    assert robot.name == "HSR-JR680 calibrated (ampc)" and robot.to_dict()["dh"] == res["dh"]
    df = pd.read_csv(io.BytesIO(services.predictions_csv_bytes(res, loaded.ds)))
    assert len(df) == 60 and (df["role"] == "test").sum() == res["n_test"] and (df["role"] == "train").sum() == 48
    test_rows = df[df["role"] == "test"]
    rmse = float(np.sqrt(np.mean(test_rows["L_residual"] ** 2)))
    assert rmse == pytest.approx(res["metrics"]["test"]["rmse_mm"], rel=1e-6)
    html = report.build_report(res, run="ampc", session_id=s.id, operator="tester", threshold_mm=0.01)
    assert "FAIL: test RMSE" in html and "<script src=" not in html and html.count("Plotly.newPlot") == 3
    html2 = report.build_report(res, run="ampc", session_id=s.id, operator="<b>x</b>", threshold_mm=10.0)
    assert "PASS: test RMSE" in html2 and "&lt;b&gt;x&lt;/b&gt;" in html2 and "<b>x</b>" not in html2
    table = services.runs_table(s, 10.0)
    assert table.loc[0, "run"] == "ampc" and table.loc[0, "acceptance"] == "PASS"
    rows = services.archive_rows(root)
    assert rows[0]["id"] == s.id and rows[0]["acceptance"] == "PASS" and rows[0]["data"] == "upload sim.csv"
    rrd = viewer_service.build_recording(s, loaded, uploaded=True)
    assert rrd.read_bytes()[:3] == b"RRF" and rrd.stat().st_size > 10_000
    with zipfile.ZipFile(store.export_zip(s)) as zf:
        assert f"{s.id}/upload/sim.csv" in zf.namelist() and f"{s.id}/results/ampc.json" in zf.namelist()


def test_demo_session_is_idempotent(root: Path) -> None:
    a = services.ensure_demo_session(root)
    b = services.ensure_demo_session(root)
    assert a == b and store.sample_count(a) == 120 and store.read_manifest(a)["status"] == "captured"
    st = services.load_state(a)
    assert st.planes_confirmed and st.source == "sim" and st.plane_labels() == ("P1", "P2", "P3")
    assert services.progress(a, st).n_valid == 120


def test_methods_default_first() -> None:
    names = services.methods()
    assert names[0] == ("ampc" if "ampc" in names else "lm")
    assert services.resolve_method("no-such-solver") == names[0]
    assert services.method_label("ampc") == "AMPC (M8)" and services.method_label("lm") == "LM (M3)"
    assert services.method_choice_label("ampc").startswith("AMPC — ") and "recommended" in \
        services.method_choice_label("ampc")


def test_model_choice_is_computed_once_and_shared(root: Path, sim_csv: bytes) -> None:
    from app import model_cache
    from robocal.calibrate import choose_model, split_indices

    s, st, loaded = upload_session(root, sim_csv)
    robot = st.robot_model()
    lm, ampc = services.build_options(st, "lm"), services.build_options(st, "ampc")
    assert model_cache.key(loaded.ds, robot, lm) == model_cache.key(loaded.ds, robot, ampc)  # method-independent
    assert model_cache.key(loaded.ds, robot, lm) != model_cache.key(loaded.ds, robot, replace(lm, seed=1))
    assert model_cache.key(loaded.ds, robot, lm) != model_cache.key(loaded.ds.subset(np.arange(59)), robot, lm)
    model_cache.clear()
    seen: list[tuple[int, int, str]] = []
    results: list[object] = []
    waiter = threading.Thread(target=lambda: results.append(model_cache.get(loaded.ds, robot, ampc)))
    got, known = model_cache.get(loaded.ds, robot, lm, progress=lambda d, t, label: (seen.append((d, t, label)),
                                                                                      waiter.start() if d == 1 else None))
    waiter.join(60)
    assert not known and seen and seen[-1][0] == seen[-1][1]  # computed here, with progress to the end
    assert results == [(got, True)]  # the second caller waited for the same computation
    assert model_cache.get(loaded.ds, robot, replace(lm, method="pso")) == (got, True)
    tr, _ = split_indices(loaded.ds, lm.test_fraction, lm.seed)
    direct = choose_model(loaded.ds.subset(tr), robot, lm)
    assert (got.kinematics, got.config) == (direct.kinematics, direct.config)


def test_glitch_table_lists_poses_to_remeasure() -> None:
    from app.services import glitch_table

    g = [{"row": 12, "column": "L", "message": "cable residual -2.400 mm = 9.1 robust σ off the fitted model",
          "excluded": False, "sheet": "HSR-P1", "plane": "HSR-P1", "residual_mm": -2.4, "sigma_units": 9.1,
          "q_deg": [1, 2, 3, 4, 5, 6], "kind": "glitch", "part": "train"}]
    df = glitch_table(g)
    assert list(df["where"]) == ["sheet HSR-P1, data row 12"] and df["cable error (mm)"].iloc[0] == "-2.400"
    assert df["q6 (deg)"].iloc[0] == "6.000" and df["in the fit"].iloc[0] == "down-weighted"
    assert not df.isna().any().any()
    with pytest.raises(ValueError, match=r"^data_issues\[0\]: missing key 'column'$"):
        glitch_table([{"row": 3}])


def test_candidate_upload_has_the_cli_bound() -> None:
    """Issue 14.10: the Select page's candidate upload is bounded like `robocal select` (the core's read_candidates)."""
    from robocal.planning import MAX_CANDIDATES

    rows = "\n".join(f"{i * 1e-3:.4f},-50,177,0,52,20" for i in range(MAX_CANDIDATES + 1))
    data = f"q1,q2,q3,q4,q5,q6\n{rows}\n".encode()
    with pytest.raises(ValueError, match=f"at most {MAX_CANDIDATES} are planned"):
        services.plan_from_candidates(data, "cands.csv", PRESETS["HSR-JR680"], 4, "O6", "exchange", 0)


def test_model_choice_is_prefetched_while_the_page_is_read(root: Path, sim_csv: bytes) -> None:
    """Issue 13.8: the Select and Calibrate pages start the model choice in the background; the click then finds it
    made (or waits for the one in flight) instead of computing it after the click."""
    from app import model_cache

    model_cache.clear()
    s, st, loaded = upload_session(root, sim_csv, select_enabled=True, select_k=8, method="lm")
    robot = st.robot_model()
    assert services.prefetch_model_choice(loaded.ds, robot, st) is True
    assert services.prefetch_model_choice(loaded.ds, robot, st) is False  # known (or in flight): not started twice
    opts = services.build_options(st, "lm", select=True)
    _, known = model_cache.get(loaded.ds, robot, opts, timeout=120)
    assert known  # the background thread made it
    sel = services.compute_selection(loaded.ds, robot, st)
    assert sel["model_choice_known"] is True  # the click found the background thread's choice
