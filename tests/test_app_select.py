"""The Select page's speed (issue 13.8): the model choice is made before the click (from the Capture page on, and
only the newest prefetch of a session keeps running), the index-vs-k curve is not longer than it needs to be,
and the page drawn after the click is flat (each plane face-on) with the WebGL 3D view on request."""

from __future__ import annotations

import json
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest

import sessions as store
from app import figures, model_cache, services
from app.state import PlaneSpec, WizardState
from robocal.data import Dataset
from robocal.io import write_csv
from robocal.kinematics import PRESETS
from robocal.sim import make_rig
from robocal_plots import plane_map_figure

MAIN = str(Path(__file__).resolve().parents[1] / "app" / "main.py")


@pytest.fixture()
def fresh_cache() -> Any:
    model_cache.clear()
    yield
    model_cache.clear()


def upload_session(root: Path, data: bytes, **kw: Any) -> tuple[store.Session, WizardState, services.LoadedData]:
    st = WizardState(operator="tester", robot=PRESETS["HSR-JR680"].to_dict(), planes_confirmed=True)
    s, _ = services.create_wizard_session(replace(st, **kw), root)
    st, _, _ = services.import_upload(s, "sim.csv", data)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    return s, st, loaded


def ok(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]


def charts(at: AppTest) -> dict[str, dict[str, Any]]:
    """The page's plotly charts by widget key (their figure JSON)."""
    out = {}
    for el in at.get("plotly_chart"):
        spec = json.loads(el.proto.spec)
        out[el.proto.id.split("-")[-1] if not el.key else el.key] = spec
    return out


# ------------------------------------------------------------------------------------- model choice prefetch
class Gate:
    """A stand-in for choose_model whose progress steps are released one by one (the test decides the timing)."""

    def __init__(self) -> None:
        self.started = threading.Event()
        self.go = threading.Event()
        self.calls: list[int] = []

    def __call__(self, train: Dataset, robot: Any, opts: Any, progress: Any = None) -> Any:
        self.calls.append(len(train))
        self.started.set()
        for step in range(3):
            assert self.go.wait(30)
            if progress is not None:
                progress(step + 1, 3, f"candidate {step + 1}")
        return ("choice", len(train))


def two_datasets(root: Path, sim_csv: bytes) -> tuple[WizardState, Dataset, Dataset, Any]:
    _, st, loaded = upload_session(root, sim_csv)
    return st, loaded.ds, loaded.ds.subset(np.arange(len(loaded.ds) - 3)), services.build_options(st, "lm", select=True)


@pytest.fixture
def gated(root: Path, sim_csv: bytes, fresh_cache: None,
          monkeypatch: pytest.MonkeyPatch) -> tuple[Gate, Dataset, Dataset, Any, Any]:
    """A gated stand-in for the model choice, two data sets of one upload (the second 3 samples shorter), their
    options and robot: (gate, a, b, opts, robot)."""
    gate = Gate()
    monkeypatch.setattr(model_cache, "choose_model", gate)
    st, a, b, opts = two_datasets(root, sim_csv)
    return gate, a, b, opts, st.robot_model()


def test_a_newer_prefetch_of_the_session_stops_the_older_one(gated: tuple) -> None:
    """Each exclusion on the Capture page is a new data set: the prefetch of the data no longer shown stops at its
    next candidate instead of computing on; the newest one completes."""
    gate, a, b, opts, robot = gated
    assert model_cache.prefetch(a, robot, opts, "s1")
    assert gate.started.wait(30)
    fut_a = model_cache._FUTURES[model_cache.key(a, robot, opts)]
    assert model_cache.prefetch(b, robot, opts, "s1")
    fut_b = model_cache._FUTURES[model_cache.key(b, robot, opts)]
    gate.go.set()
    assert isinstance(fut_a.exception(30), model_cache.Superseded)
    assert fut_b.result(30) == ("choice", len(model_cache.training_split(b, opts)))
    assert model_cache.key(a, robot, opts) not in model_cache._FUTURES  # not kept: a later get() computes it
    assert model_cache.get(a, robot, opts) == (("choice", len(model_cache.training_split(a, opts))), False)


def test_the_real_model_choice_stops_when_superseded(root: Path, sim_csv: bytes, fresh_cache: None) -> None:
    """robocal's choose_model lets the Superseded raised in its progress callback through (it does not take it for
    a failed candidate): the older prefetch ends with it, the newer one with a model choice."""
    st, a, b, opts = two_datasets(root, sim_csv)
    robot = st.robot_model()
    assert model_cache.prefetch(a, robot, opts, "s1")
    fut_a = model_cache._FUTURES[model_cache.key(a, robot, opts)]
    assert model_cache.prefetch(b, robot, opts, "s1")  # long before a's first candidate is fitted
    fut_b = model_cache._FUTURES[model_cache.key(b, robot, opts)]
    assert isinstance(fut_a.exception(120), model_cache.Superseded)
    assert fut_b.result(120).kinematics in ("nominal", "strong", "identifiable")


def test_a_prefetch_someone_waits_for_is_not_stopped(gated: tuple) -> None:
    """A click waiting for the prefetch in flight gets its result even when a newer prefetch is asked for; and
    another session's prefetch never stops this one's."""
    gate, a, b, opts, robot = gated
    assert model_cache.prefetch(a, robot, opts, "s1")
    assert gate.started.wait(30)
    got: list[Any] = []
    waiter = threading.Thread(target=lambda: got.append(model_cache.get(a, robot, opts, timeout=30)))
    waiter.start()
    k = model_cache.key(a, robot, opts)
    for _ in range(300):
        if k in model_cache._WAITED:
            break
        threading.Event().wait(0.01)
    assert k in model_cache._WAITED
    assert model_cache.prefetch(b, robot, opts, "s1")  # newer, same session: a is wanted, it goes on
    fut_b = model_cache._FUTURES[model_cache.key(b, robot, opts)]
    assert model_cache.prefetch(b, robot, replace(opts, seed=3), "s2")  # another session
    fut_s2 = model_cache._FUTURES[model_cache.key(b, robot, replace(opts, seed=3))]
    gate.go.set()
    waiter.join(30)
    assert got == [(("choice", len(model_cache.training_split(a, opts))), True)]
    for fut in (fut_b, fut_s2):  # their threads have called the model choice (before: a flake under load, 2 == 3)
        fut.result(30)
    assert len(gate.calls) == 3  # a once (not again for the waiter), b, and s2's


def test_other_sessions_prefetches_do_not_stop_each_other(gated: tuple) -> None:
    gate, a, b, opts, robot = gated
    assert model_cache.prefetch(a, robot, opts, "tab-1")
    assert gate.started.wait(30)
    fut_a = model_cache._FUTURES[model_cache.key(a, robot, opts)]
    assert model_cache.prefetch(b, robot, opts, "tab-2")
    gate.go.set()
    assert fut_a.result(30) == ("choice", len(model_cache.training_split(a, opts)))


def test_the_capture_page_prefetches_the_model_choice_of_an_upload(root: Path, sim_csv: bytes,
                                                                    fresh_cache: None) -> None:
    """The model choice does not depend on step 4's settings (k, index, search): it is started as soon as an
    uploaded file's samples are shown, so the Select page's click finds it made (the browser walk clicks about
    ten seconds after the upload: the choice is done by then)."""
    at = AppTest.from_file(MAIN, default_timeout=120)
    at.run()
    at.text_input(key="new.operator").set_value("prefetch")
    next(b for b in at.button if b.label == "Create session").click()
    at.run()
    at.switch_page("steps/planes.py")
    at.run()
    next(b for b in at.button if b.label == "Confirm planes and settings").click()
    at.run()
    at.switch_page("steps/capture.py")
    at.run()
    at.file_uploader(key="capture.upload").set_value(("sim.csv", sim_csv, "text/csv"))
    at.run()
    ok(at)
    s = store.open_session(at.session_state["robocal.sid"])
    st = services.load_state(s)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    opts = services.build_options(st, "lm", select=True)
    k = model_cache.key(loaded.ds, st.robot_model(), opts)
    assert k in model_cache._FUTURES  # started by the page (in flight or made)
    model_cache._FUTURES[k].result(120)
    sel = services.compute_selection(loaded.ds, st.robot_model(), replace(st, select_enabled=True, select_k=8))
    assert sel["model_choice_known"] is True  # the click did not make it


# ------------------------------------------------------------------------------------------------ the curve
def test_index_curve_reaches_twice_k(root: Path, tmp_path: Path) -> None:
    """The curve runs from 2 to 2k per plane (its greedy build beyond k is work done in the click; 3k took twice
    as long on HSR-P), with k and 1.5k among its points; capped by the smallest plane's training samples."""
    ds, _ = make_rig(0).dataset(40, seed=11)
    write_csv(ds, tmp_path / "sim40.csv")
    _, st, loaded = upload_session(root, (tmp_path / "sim40.csv").read_bytes(), select_enabled=True, method="lm")
    robot = st.robot_model()
    sel = services.compute_selection(loaded.ds, robot, replace(st, select_k=8))
    assert sel["k"][0] == 2 and sel["k"][-1] == 16 and {8, 12} <= set(sel["k"]), sel["k"]
    assert sel["k"] == sorted(set(sel["k"])) and len(sel["values"]) == len(sel["k"]) <= 9
    train = loaded.ds.subset(services.training_positions(loaded.ds, services.build_options(st, "lm", select=True)))
    smallest = min(int(np.sum(train.plane == p)) for p in train.planes)
    capped = services.compute_selection(loaded.ds, robot, replace(st, select_k=20))
    assert 20 in capped["k"] and capped["k"][-1] == smallest < 40, (capped["k"], smallest)


# ----------------------------------------------------------------------------------------- the plane map
def test_plane_map_shows_each_plane_face_on_with_the_selected_poses() -> None:
    """One flat panel per plane: the samples as cells (one image, not one SVG dot each), the selected poses ringed;
    in-plane coordinates keep the distances between the contact points (the map is the plane seen face-on, not a
    projection that squashes it)."""
    rng = np.random.default_rng(3)
    n = 30
    labels = np.repeat(["P1", "P2"], n)
    # two tilted planes of points, each in its own orientation
    e = {"P1": (np.array([1.0, 0, 0]), np.array([0, 0.6, 0.8])), "P2": (np.array([0, 1.0, 0]), np.array([0.8, 0, 0.6]))}
    contact = np.vstack([100 * i + rng.uniform(-50, 50, (n, 1)) * e[p][0] + rng.uniform(-20, 20, (n, 1)) * e[p][1]
                         for i, p in enumerate(("P1", "P2"))])
    ds = Dataset(q_deg=np.zeros((2 * n, 6)), L_mm=np.ones(2 * n), D_mm=np.zeros(2 * n), plane=labels,
                 order=np.arange(2.0 * n), row=np.arange(1, 2 * n + 1), sheet=np.full(2 * n, ""),
                 line=np.arange(2, 2 * n + 2))
    selected = np.array([1, 5, 7, 40])
    fig = plane_map_figure(ds, contact, selected=selected)
    assert [t.type for t in fig.data] == ["histogram2d", "scatter"] * 2  # no WebGL trace, no dot per sample
    names = [t.name for t in fig.data]
    assert names == ["P1: samples (30)", "selected poses", "P2: samples (30)", "selected poses"]
    assert fig.data[0].xbins.size == fig.data[0].ybins.size  # square cells
    assert [len(t.x) for t in fig.data] == [30, 3, 30, 1]
    assert [a.text for a in fig.layout.annotations] == ["P1: 3 of 30 poses", "P2: 1 of 30 poses"]
    for t, p in ((fig.data[0], "P1"), (fig.data[2], "P2")):
        uv = np.column_stack([t.x, t.y])
        pts = contact[labels == p]
        d2 = np.linalg.norm(uv[:, None] - uv[None], axis=-1)
        d3 = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        np.testing.assert_allclose(d2, d3, atol=1e-9)
        assert np.ptp(t.x) >= np.ptp(t.y)  # the longer extent across the page
    ring = np.column_stack([fig.data[1].x, fig.data[1].y])
    np.testing.assert_allclose(ring, np.column_stack([fig.data[0].x, fig.data[0].y])[[1, 5, 7]])
    assert fig.data[1].hovertext[0] == "line 3"
    assert fig.layout.yaxis.scaleanchor == "x" and fig.layout.yaxis2.scaleanchor == "x2"  # true proportions


# ------------------------------------------------------------------------------------------------- the page
def test_select_page_draws_the_plane_map_and_the_3d_view_on_request(root: Path, sim_csv: bytes) -> None:
    """After "Compute the selection": the index curve and the flat plane map (no WebGL: the 3D view took 4–7 s to
    draw in the loaded browser walk), the 3D view once asked for."""
    s, st, loaded = upload_session(root, sim_csv, select_enabled=True, select_k=8, method="lm",
                                   planes=(PlaneSpec("P1"), PlaneSpec("P2"), PlaneSpec("P3")))
    at = AppTest.from_file(MAIN, default_timeout=120)
    at.query_params["session"] = s.id
    at.run()
    at.switch_page("steps/select.py")
    at.run()
    ok(at)
    next(b for b in at.button if b.label == "Compute the selection").click()
    at.run()
    ok(at)
    assert {m.label: m.value for m in at.metric}["poses selected"] == "24 (8 per plane)"
    ch = charts(at)
    assert set(ch) == {"select.curve", "select.map"}, set(ch)
    types = {t.get("type", "scatter") for t in ch["select.map"]["data"]}
    assert types == {"scatter", "histogram2d"}
    rings = [t for t in ch["select.map"]["data"] if t["name"] == "selected poses"]
    assert len(rings) == 3
    at.toggle(key="select.show3d").set_value(True)
    at.run()
    ok(at)
    ch = charts(at)
    assert set(ch) == {"select.curve", "select.map", "select.3d"}
    assert any(t.get("type") == "scatter3d" and t["name"] == "selected poses (24)" for t in ch["select.3d"]["data"])
    # the map's points are the selection's (the same contact points the 3D view draws)
    sel = store.load_selection(s)
    pos = services.selection_positions(sel, loaded, loaded.ds)
    fig = figures.plane_map_figure(loaded.ds, st.robot_model(), st.planes, selected=pos)
    assert sum(len(t.x) for t in fig.data if t.name == "selected poses") == 24
