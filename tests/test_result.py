"""The typed result (robocal.result): exact round trip of what calibrate() writes, versions, validation messages;
the verdict rule and the one renderer (robocal.report / robocal.render) and the consumers that use it."""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import operator
import pickle
from typing import Any

import numpy as np
import pytest

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.data import Dataset
from robocal.jsonutil import jsonable
from robocal.kinematics import fk_jacobian
from robocal.problem import ProblemConfig
from robocal.render import Column, Document, Paragraph, Section, Table, fmt, md_table, to_html, to_markdown, to_text
from robocal.report import (
    CORRECTED,
    NOMINAL,
    SETUP,
    dh_table,
    document,
    metrics_table,
    outcome,
    param_words,
    render_html,
    render_markdown,
    render_text,
)
from robocal.result import SCHEMA_VERSION, CalibrationResult, FrozenDict, RecordError
from robocal.sim import make_rig


def _tracker(ds: Dataset, rig: Any) -> Dataset:
    """Tracker points (a rotated, shifted frame) for every second sample."""
    c, s = np.cos(0.6), np.sin(0.6)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = fk_jacobian(rig.true, ds.q_deg)[0] @ R.T + np.array([2500.0, -800.0, 150.0])
    p[1::2] = np.nan
    return dataclasses.replace(ds, extra=dict(ds.extra, x=p[:, 0], y=p[:, 1], z=p[:, 2]))


CONFIGS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "auto": ({"seed": 21}, {}),
    "nominal": ({"seed": 21}, {"kinematics": "nominal", "drift": "none"}),
    "identifiable-drift": ({"seed": 3}, {"kinematics": "identifiable", "drift": "poly:1"}),
    "no-drift-no-test": ({"seed": 4}, {"drift": "none", "anchor": "shared", "test_fraction": 0.0}),
    "select": ({"seed": 5}, {"select_k": 10, "method": "ampc", "drift": "none"}),
    "exclude-outliers": ({"seed": 7, "glitch_rate": 0.1}, {"exclude_outliers": True, "drift": "none"}),
    "per-plane": ({"seed": 9, "per_plane_anchors": True}, {"drift": "none"}),
    "tracker": ({"seed": 41}, {"kinematics": "identifiable", "drift": "none",
                               "config": ProblemConfig(sigma_P_mm=0.01)}),
}


@pytest.fixture(scope="module")
def results() -> dict[str, dict[str, Any]]:
    """calibrate() output of each configuration, as returned (in memory: numpy scalars, NaN allowed)."""
    out = {}
    for name, (rig_kw, opts) in CONFIGS.items():
        rig = make_rig(**rig_kw)
        ds, _ = rig.dataset(30, seed=1)
        if name == "tracker":
            ds = _tracker(ds, rig)
        out[name] = calibrate(ds, rig.nominal, CalibrationOptions(**opts))
    return out


# ------------------------------------------------------------------------------------------ round trip
@pytest.mark.parametrize("name", list(CONFIGS))
def test_round_trip_is_exact(results: dict[str, dict[str, Any]], name: str) -> None:
    res = results[name]
    assert res["schema_version"] == SCHEMA_VERSION
    typed = CalibrationResult.from_json(res)
    assert typed.to_json() == res  # the in-memory dictionary calibrate() returns
    on_disk = json.loads(json.dumps(jsonable(res)))
    again = CalibrationResult.from_json(on_disk, "RESULT.json")
    assert again.to_json() == on_disk and again == CalibrationResult.from_json(again.to_json())
    assert not typed.other_keys  # every key calibrate() writes is declared


def test_configurations_cover_the_optional_parts(results: dict[str, dict[str, Any]]) -> None:
    r = {k: CalibrationResult.from_json(v) for k, v in results.items()}
    assert r["tracker"].base_transform is not None and r["auto"].base_transform is None
    assert r["select"].selected_rows and r["select"].observability is not None and r["auto"].selected_rows is None
    assert r["exclude-outliers"].exclusion is not None and r["auto"].exclusion is None
    assert r["no-drift-no-test"].metrics.test is None and r["no-drift-no-test"].test_rmse_mm is None
    assert r["per-plane"].model_selection.anchor == "per-plane" and len(r["per-plane"].anchors) == 3
    assert r["nominal"].accuracy is not None and r["nominal"].accuracy.tcp_rms_mm is None
    assert r["identifiable-drift"].drift is not None and r["identifiable-drift"].drift.order == 1


def test_values_are_frozen_and_picklable(results: dict[str, dict[str, Any]]) -> None:
    r = CalibrationResult.from_json(results["auto"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.method = "x"  # type: ignore[misc]
    assert isinstance(r.config, FrozenDict) and isinstance(r.anchors, tuple)
    with pytest.raises(TypeError):
        r.config["seed"] = 1  # type: ignore[index]
    assert pickle.loads(pickle.dumps(r)) == r  # st.cache_data pickles


def test_older_files_load_and_newer_keys_are_kept(results: dict[str, dict[str, Any]]) -> None:
    old = copy.deepcopy(jsonable(results["auto"]))
    for k in ("schema_version", "noise", "accuracy", "covariance", "base_transform", "final_fit"):
        old.pop(k)
    for k in ("test_all", "glitches_left_out", "meaning"):
        old["metrics"].pop(k)
    old["model_selection"].pop("prior")
    old["drift"].pop("order_span")
    old["drift"]["order"] = 0
    r = CalibrationResult.from_json(old, "old.json")
    assert r.schema_version == 0 and r.noise is None and r.accuracy is None and r.metrics.test_all is None
    assert r.final_fit is None
    out = r.to_json()
    assert out["schema_version"] == SCHEMA_VERSION and out["noise"] is None  # written in the current layout
    assert render_text(r)  # and it renders
    new = copy.deepcopy(jsonable(results["auto"]))
    new["future"] = {"a": [1, 2]}
    new["metrics"]["future_metric"] = 3.5
    new["model_selection"]["evidence"]["future_evidence"] = {"x": 1}
    r = CalibrationResult.from_json(new)
    assert r.other_keys == {"future": {"a": (1, 2)}} and r.metrics.other_keys["future_metric"] == 3.5
    assert r.to_json() == new


def _edited(res: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A copy of ``res`` with the value at ``path`` ("a.0.b") replaced (KeyError: deleted)."""
    r = copy.deepcopy(res)
    *keys, last = [int(k) if k.isdigit() else k for k in path.split(".")]
    node = functools.reduce(operator.getitem, keys, r)
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return r


BAD: list[tuple[str, Any, str]] = [
    ("method", KeyError, "r.json: missing key 'method' (not a robocal RESULT.json?)"),
    ("metrics.train", KeyError, "r.json: metrics missing key 'train'"),
    ("dh_table.2.delta_a_mm", KeyError, "r.json: dh_table[2] missing key 'delta_a_mm'"),
    ("iterations", 2.5, "r.json: 'iterations' must be an integer, got 2.5"),
    ("n_test", True, "r.json: 'n_test' must be an integer, got true"),
    ("robot", None, "r.json: 'robot' must be a string, got null"),
    ("metrics", [], "r.json: 'metrics' must be an object, got a list of 0"),
    ("metrics.test.rmse_mm", "0.1", "r.json: metrics.test.rmse_mm must be a number, got '0.1'"),
    ("dh", [], "r.json: 'dh' must be a list of 6 joints, got a list of 0"),
    ("dh.3.d_mm", float("inf"), "r.json: dh[3].d_mm must be a finite number, got inf"),
    ("anchors.0.position_mm", [1, 2], "r.json: anchors[0].position_mm must be 3 finite numbers, got a list of 2"),
    ("planes.0.normal", [0, 0, 0], "r.json: planes[0].normal must not be zero"),
    ("data_issues.0.excluded", "no", "r.json: data_issues[0].excluded must be true or false, got 'no'"),
    ("history.1.nit", None, "r.json: history[1].nit must be an integer, got null"),
    ("model_selection.evidence.expected_change_mm.band95", [0.1],
     "r.json: model_selection.evidence.expected_change_mm.band95 must be a list of 2 finite numbers, got a list of 1"),
    ("dh_table.1.std_d_mm", -0.1, "r.json: dh_table[1].std_d_mm must not be negative, got -0.1"),
    ("dh_table.0.a_mm", 1.0, "r.json: dh_table[0].a_mm = 1.0 disagrees with dh[0].a_mm = "),
    ("covariance.matrix.0.1", 5.0, "r.json: covariance.matrix is not symmetric"),
    ("covariance.names.1", "alpha1", "r.json: covariance.names has duplicates"),
    ("drift.order", 9, "r.json: drift.order must be an integer 0..8, got 9"),
    ("schema_version", 99, "r.json: 'schema_version' is 99: this robocal reads RESULT.json schema 0..2"),
    ("noise.stated", KeyError, "r.json: noise missing key 'stated'"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_results_get_one_line_naming_the_key(results: dict[str, dict[str, Any]], path: str, value: Any,
                                                 message: str) -> None:
    base = jsonable(results["auto"])
    assert base["data_issues"] and len(base["history"]) > 1
    with pytest.raises(RecordError) as info:
        CalibrationResult.from_json(_edited(base, path, value), "r.json")
    text = str(info.value)
    assert text.startswith(message) and "\n" not in text, text


def test_not_an_object() -> None:
    with pytest.raises(RecordError, match=r"^x\.json: expected a JSON object \(a robocal RESULT\.json\), got a list "
                                          r"of 2$"):
        CalibrationResult.from_json([1, 2], "x.json")


# ---------------------------------------------------------------------------------------------- verdict
def _typed(res: dict[str, Any], **edits: Any) -> CalibrationResult:
    r = copy.deepcopy(jsonable(res))
    for path, value in edits.items():
        r = _edited(r, path.replace("__", "."), value)
    return CalibrationResult.from_json(r)


def test_kinematics_corrected_states_the_cv_gain_and_band(results: dict[str, dict[str, Any]]) -> None:
    r = CalibrationResult.from_json(results["auto"])
    o = outcome(r)
    ch = r.model_selection.evidence.expected_change_mm
    assert ch is not None and ch.band95[0] > 0
    assert o.kind == CORRECTED and o.headline == (f"kinematics corrected (expected gain {ch.mean:.3f} mm, 95 % band "
                                                  f"{ch.band95[0]:.3f} to {ch.band95[1]:.3f} mm)")
    assert o.gain_mm == ch.mean and o.band_mm == ch.band95


def test_kinematics_set_by_hand_use_the_measured_gain(results: dict[str, dict[str, Any]]) -> None:
    r = CalibrationResult.from_json(results["identifiable-drift"])
    o = outcome(r)
    assert r.before_rmse_mm is not None and r.test_rmse_mm is not None
    gain = r.before_rmse_mm - r.test_rmse_mm
    assert o.kind == CORRECTED and o.headline == f"kinematics corrected (measured gain {gain:.3f} mm on the held-out " \
                                                 "samples)" and o.band_mm is None
    # a correction asked for that does not lower the held-out error is not supported
    worse = _typed(results["identifiable-drift"], metrics__test__rmse_mm=r.before_rmse_mm + 0.1)
    o = outcome(worse)
    assert o.kind == NOMINAL and "does not lower the held-out cable-length error" in o.reasons[0]


def test_no_correction_states_how_close_nominal_is(results: dict[str, dict[str, Any]]) -> None:
    by_hand = outcome(CalibrationResult.from_json(results["nominal"]))
    before = results["nominal"]["metrics"]["before"]["rmse_mm"]
    assert by_hand.kind == NOMINAL and by_hand.headline == (
        f"no correction supported — the robot matches its nominal model within {before:.3f} mm on these data")
    assert by_hand.reasons == ("the nominal kinematics were kept as requested (only the set-up was fitted)",)
    # chosen by cross-validation: the CV says why, with the (not significant) change it would bring
    auto = jsonable(results["auto"])
    ev = auto["model_selection"]["evidence"]
    cv = _typed(auto, model_selection__kinematics="nominal",
                model_selection__evidence__expected_change_mm={"mean": 0.004, "band95": [-0.01, 0.018]})
    o = outcome(cv)
    assert ev["kinematics"]["cv_rmse_mm"] and o.kind == NOMINAL
    assert o.reasons[1] == "the best correction would change the error by -0.004 mm (95 % band -0.018 to +0.010 mm): " \
                           "not clearly better"


def test_set_up_problems(results: dict[str, dict[str, Any]]) -> None:
    ex = jsonable(results["exclude-outliers"])
    cap = _typed(ex, exclusion__cap_reached=True)
    assert outcome(cap).kind == SETUP and outcome(cap).headline == "set-up problem (too many gross reading errors)"
    n = ex["n_train"] + ex["n_test"]
    many = _typed(ex, metrics__glitches_left_out={"train": n // 10 + 1, "test": 0})
    assert outcome(many).reasons[0].startswith(f"{n // 10 + 1} of {n} samples are gross reading errors")
    auto = jsonable(results["auto"])
    stated = auto["noise"]["stated"]
    dial = _typed(auto, noise__sigma_D_mm=11 * stated["sigma_D_mm"])
    assert outcome(dial).headline == "set-up problem (plane orientation mismatch)"
    cable = _typed(auto, noise__sigma_L_mm=11 * stated["sigma_L_mm"])
    assert outcome(cable).headline == "set-up problem (readings far above the sensor noise)"
    # with the nominal kinematics forced, kinematic error is expected scatter, not a set-up problem
    nom = jsonable(results["nominal"])
    assert outcome(_typed(nom, noise__sigma_L_mm=50 * nom["noise"]["stated"]["sigma_L_mm"])).kind == NOMINAL
    assert outcome(CalibrationResult.from_json(results["auto"])).kind == CORRECTED


def test_a_moved_anchor_is_a_problem_only_without_a_supported_correction(results: dict[str, dict[str, Any]]) -> None:
    pp = CalibrationResult.from_json(results["per-plane"])
    ev = pp.model_selection.evidence.anchor
    assert ev is not None and (ev.cv_mean_mm("shared") or 0) > 2 * (ev.cv_mean_mm("per-plane") or 1)
    o = outcome(pp)
    assert o.kind == CORRECTED and o.notes and o.notes[0].startswith("the cable sensor's anchor moved between planes")
    nominal = _typed(results["per-plane"], model_selection__kinematics="nominal")
    o = outcome(nominal)
    assert o.kind == SETUP and o.headline == "set-up problem (anchor moved between planes)"
    assert "keep the sensor fixed for all planes" in o.reasons[0]


def test_fit_glitches_are_told_apart_from_import_glitches(results: dict[str, dict[str, Any]]) -> None:
    res = jsonable(results["exclude-outliers"])
    res["data_issues"].insert(0, {"row": 5, "line": 6, "column": "q4", "message": "jumps away from its neighbours",
                                  "excluded": False, "kind": "glitch"})  # the importer's data-entry glitch
    r = CalibrationResult.from_json(res)
    assert r.glitches and all(g.part in ("train", "test") for g in r.glitches)
    assert r.import_issues[0].row == 5 and len(r.glitches) + len(r.import_issues) == len(r.data_issues)


# -------------------------------------------------------------------------------------------- renderer
JARGON = ("None", "nan", "ftol", "σ_L", "½Σ", "cost", "delta_alpha", "robust σ", "prior", "robocal.", "Jacobian")


@pytest.mark.parametrize("name", list(CONFIGS))
def test_rendered_text_has_units_no_jargon_and_no_empty_cells(results: dict[str, dict[str, Any]], name: str) -> None:
    r = CalibrationResult.from_json(results[name])
    text, md = render_text(r, threshold_mm=0.3), render_markdown(r, run="lm")
    html = render_html(r, run="lm")
    for out in (text, md):
        assert not [w for w in JARGON if w in out], [w for w in JARGON if w in out]
    assert outcome(r).headline in text and outcome(r).headline in md
    doc = document(r)
    for s in doc.sections:
        for b in s.blocks:
            if isinstance(b, Table):
                assert all(cell.strip() for row in b.rows for cell in row)
    mt = metrics_table(r)
    assert mt.headers[1:4] == ["RMS (mm)", "mean |error| (mm)", "max |error| (mm)"]
    assert html.startswith("<div class='rc-doc'>") and html.count("<section") == len(doc.sections)


def test_dh_table_shows_the_change_with_units(results: dict[str, dict[str, Any]]) -> None:
    r = CalibrationResult.from_json(results["auto"])
    t = dh_table(r)
    rows = {row[0]: row for row in t.rows}
    j = r.dh_table[1]
    assert rows["a2"] == ("a2", "mm", fmt(j.a_mm - j.delta_a_mm), fmt(j.a_mm), fmt(j.delta_a_mm, signed=True),
                          fmt(j.std_a_mm), "estimated")
    assert rows["θ1"][1] == "deg" and rows["θ1"][-1] == "kept at nominal" and rows["θ1"][5] == "—"
    # the nominal outcome says that nothing changed instead of a table of zeros
    nom = document(CalibrationResult.from_json(results["nominal"])).section("dh")
    assert nom is not None and isinstance(nom.blocks[0], Paragraph) and "No DH parameter was changed" in nom.blocks[0].text


def test_parameter_names_in_words() -> None:
    assert param_words("d1 cannot be separated from plane[P2].offset, plane[P2].t2, anchor[shared].y, "
                       "cable_offset[shared], theta1, alpha2, drift[P1].1 and is held near nominal by the prior") == (
        "d1 cannot be separated from plane P2 position, plane P2 tilt, anchor y, cable offset, θ1, α2, cable drift "
        "of P1 and is held near nominal")
    # both tilt angles of one plane read as one tilt (the wizard showed "plane P2 tilt, plane P2 tilt")
    assert param_words("d1 cannot be separated from plane[P2].offset, plane[P2].t1, plane[P2].t2, plane[P3].t1") == (
        "d1 cannot be separated from plane P2 position, plane P2 tilt, plane P3 tilt")


def test_backends() -> None:
    t = Table((Column("a", "mm", numeric=True, help="tip <x>"), Column("b|c")), (("1.000", "x|y"),))
    doc = Document("T <1>", (Section("s", "S", (Paragraph("ok", "good"), t), notes=("ref",)),))
    assert to_text(doc) == "T <1>\n=====\n\nS\n  ✓ ok\n  a (mm)  b|c\n  ------  ---\n   1.000  x|y\n"
    assert "| a (mm) | b\\|c |\n|---:|---|\n| 1.000 | x\\|y |" in to_markdown(doc) and "_ref_" in to_markdown(doc)
    # one table alone (the app's tables of sentences): a cell stays on its line, the caption above in italics
    assert md_table(Table(t.columns, (("1", "two\nlines"),), caption="C")) == (
        "_C_\n\n| a (mm) | b\\|c |\n|---:|---|\n| 1 | two lines |")
    html = to_html(doc, {"s": ["<figure/>"]})
    assert "<h1>T &lt;1&gt;</h1>" in html and "title='tip &lt;x&gt;'" in html and html.index("<figure/>") < html.index(
        "</section>")
    assert fmt(None) == fmt(float("nan")) == "—" and fmt(-0.0001) == "0.000" and fmt(0.25, 2, signed=True) == "+0.25"
    with pytest.raises(ValueError, match="table row 0 has 1 cells for 2 columns"):
        Table((Column("a"), Column("b")), (("1",),))


# ------------------------------------------------------------------------------------- the consumers
def test_consumers_use_the_one_renderer(results: dict[str, dict[str, Any]]) -> None:
    from app.cli import format_report
    from app.report import build_report
    from app.services import dh_frame, table_frame
    from app.services import metrics_table as metrics_frame
    from app.state import verdict
    from robocal.report import acceptance
    from sessions.report_md import dh_markdown, report_markdown

    res = jsonable(results["auto"])
    r = CalibrationResult.from_json(res)
    assert format_report(res) == render_text(r).rstrip("\n")
    md = report_markdown("lm", res)
    full = render_markdown(r, run="lm")
    assert md == full[: full.index("## Calibrated DH parameters")] + full[full.index("## Fitted set-up"):]
    assert dh_markdown("lm", res).split("\n", 1)[1] in full
    html = build_report(res, run="lm", session_id="s1", operator="ana", threshold_mm=0.3)
    frag = render_html(r, run="lm", threshold_mm=0.3)
    verdict_html = frag[frag.index("<section id='verdict'>"): frag.index("</section>")]
    assert verdict_html in html and "Calibration report" in html and html.count("Plotly.newPlot") == 3
    assert metrics_frame(res).equals(table_frame(metrics_table(r))) and dh_frame(r).equals(table_frame(dh_table(r)))
    assert verdict(0.2, 0.3) == acceptance(0.2, 0.3) == (True, "PASS: test RMSE 0.200 mm ≤ acceptance threshold "
                                                              "0.300 mm")


def test_results_and_archive_pages_show_the_renderer(tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """The Results page states the renderer's verdict and lists only the fit's gross reading errors (not the
    importer's data-entry glitches, which have no part); the Archive's runs table is the renderer's."""
    from pathlib import Path

    from streamlit.testing.v1 import AppTest

    import sessions as store
    from app import services

    root = Path(tmp_path) / "data"
    monkeypatch.setenv("ROBOCAL_DATA", str(root))
    s = services.ensure_demo_session(root)
    rig = make_rig(seed=7, glitch_rate=0.1)
    ds, _ = rig.dataset(30, seed=1)
    res = jsonable(calibrate(ds, rig.nominal, CalibrationOptions(drift="none")))
    res["data_issues"].insert(0, {"row": 5, "line": 6, "column": "q4", "message": "jumps away from its neighbours",
                                  "excluded": False, "kind": "glitch"})
    store.save_result(s, "lm", res)
    r = CalibrationResult.from_json(res)
    assert r.glitches
    at = AppTest.from_file(str(Path(__file__).resolve().parents[1] / "app" / "main.py"), default_timeout=60)
    at.query_params["session"] = s.id
    at.run()
    at.switch_page("steps/results.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    shown = [str(e.value) for kind in ("success", "info", "error") for e in getattr(at, kind)]
    headline = outcome(r).headline
    assert any(headline[0].upper() + headline[1:] in t for t in shown), (headline, shown)  # as a sentence
    glitch_frames = [d.value for d in at.dataframe if "× typical scatter" in d.value.columns]
    assert len(glitch_frames) == 1 and len(glitch_frames[0]) == len(r.glitches)
    assert not any(d.value.isna().any().any() for d in at.dataframe)  # no None cells
    at.switch_page("steps/archive.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    runs = [d.value for d in at.dataframe if "outcome" in d.value.columns]
    assert len(runs) == 1 and list(runs[0]["outcome"]) == [outcome(r).label]


def test_observability_index_of_any_magnitude_is_shown_with_significant_digits(
        results: dict[str, dict[str, Any]]) -> None:
    """A scaled O6 of an identification Jacobian is often ~1e-8: printed with fixed decimals it read 0.0000."""
    from dataclasses import replace

    from robocal.render import sig

    assert sig(1.8337e-08) == "1.834e-08" and sig(0.5) == "0.5" and sig(None) == sig(float("nan")) == "—"
    r = CalibrationResult.from_json(results["select"])
    assert r.observability is not None
    tiny = replace(r, observability=replace(r.observability, value=1.8337e-08))
    assert "= 1.834e-08" in render_markdown(tiny, run="lm") and "= 0.0000" not in render_markdown(tiny, run="lm")


def test_a_set_up_problem_is_never_accepted(results: dict[str, dict[str, Any]]) -> None:
    """Issue 13 (independent walk): a red 'set-up problem' verdict above a green PASS. A run whose cable lengths fit
    but whose set-up is wrong is NOT ACCEPTED — in the verdict, the runs table and the wizard's stored record."""
    from app.state import acceptance_record
    from robocal.report import graded, runs_table

    setup = _typed(results["per-plane"], model_selection__kinematics="nominal")
    assert outcome(setup).kind == SETUP and setup.test_rmse_mm is not None
    thr = 10 * setup.test_rmse_mm
    ok, label, sentence = graded(setup, thr)
    assert ok is False and label == "NOT ACCEPTED" and sentence.startswith("NOT ACCEPTED: the cable lengths fit")
    assert runs_table([("lm", setup)], thr).rows[0][5] == "NOT ACCEPTED"
    assert "NOT ACCEPTED" in render_text(setup, threshold_mm=thr) and "PASS" not in render_text(setup, threshold_mm=thr)
    rec = acceptance_record(setup.to_json(), thr)
    assert rec["passed"] is False and rec["sentence"] == sentence
    good = CalibrationResult.from_json(results["auto"])
    assert graded(good, 10 * (good.test_rmse_mm or 1))[:2] == (True, "PASS")
    assert graded(good, 0.0)[:2] == (False, "FAIL")
