"""The Rerun recording of a session: read recording.rrd back and check entities, row counts and values; the
viewer launcher and ``sessions view``."""

from __future__ import annotations

import copy
import functools
import os
import signal
import socket
import subprocess
import sys
import threading
import urllib.request
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.jsonutil import jsonable
from robocal.kinematics import PRESETS, fk, frames
from robocal.sim import make_rig
from robocal.solvers.base import IterationRecord
from sessions import store, viewer
from sessions.recorder import Recorder, RecorderWarning, dh_markdown, get_recorder, plane_patch, report_markdown

REPO = Path(__file__).resolve().parents[1]
ROBOT = PRESETS["HSR-JR680"]
PLANES = [
    {"label": "P1", "normal": [0.0, 0.0, 1.0], "offset_mm": 150.0},
    {"label": "P2", "normal": [0.0, 2.0, 0.0], "offset_mm": -1200.0},
]
ANCHORS = [
    {"planes": ["P1"], "position_mm": [1300.0, 200.0, 0.0], "cable_offset_mm": 1.5},
    {"planes": ["P2"], "position_mm": [900.0, -900.0, 400.0], "cable_offset_mm": 0.0},
]
N = 30


def read_rrd(path: Path) -> dict[str, dict[str, Any]]:
    """entity path (without leading '/') → {"static": {component: last value}, "rows": [row dicts sorted by the
    first timeline]} from a finished .rrd."""
    out: dict[str, dict[str, Any]] = defaultdict(lambda: {"static": {}, "rows": []})
    lazy = RrdReader(str(path)).store()
    for chunk in lazy.stream().to_chunks():
        d = chunk.to_record_batch().to_pydict()
        ent = out[chunk.entity_path.lstrip("/")]
        keys = [k for k in d if not k.startswith("rerun.controls")]
        if chunk.is_static:
            ent["static"].update({k: d[k][-1] for k in keys})
        else:
            ent["rows"].extend({k: d[k][i] for k in keys} for i in range(chunk.num_rows))
    for ent in out.values():
        for tl in ("sample", "iteration", "k"):
            if ent["rows"] and tl in ent["rows"][0]:
                ent["rows"].sort(key=lambda r, tl=tl: r[tl])
                break
    return dict(out)


def scalars(ent: dict[str, Any], timeline: str) -> tuple[list[int], np.ndarray]:
    rows = ent["rows"]
    return [r[timeline] for r in rows], np.array([r["Scalars:scalars"][0] for r in rows])


def history(n: int, scale: float = 1.0) -> list[IterationRecord]:
    return [
        IterationRecord(
            nit=k,
            cost=scale * 100.0 / (k + 1),
            block_rms={"cable": 1.0 / (k + 1), "plane": 0.5 + k},
            step=0.1 * k,
            time_s=0.01 * k,
            extra={"mu": 10.0**-k},
        )
        for k in range(n)
    ]


@functools.cache
def _calibrated() -> dict[str, Any]:
    """A real RESULT.json (simulated rig, nominal kinematics kept, so dh = nominal): the base of result_dict."""
    rig = make_rig(seed=21)
    ds, _ = rig.dataset(12, seed=1)
    res = calibrate(ds, rig.nominal, CalibrationOptions(kinematics="nominal", drift="none", anchor="shared"))
    out: dict[str, Any] = jsonable(res)
    return out


def result_dict(n_samples: int, hist: list[IterationRecord], seed: int = 0) -> dict[str, Any]:
    """A RESULT.json with a2 + 0.75 mm (kinematics 'identifiable'), the given history and n_samples residuals on
    data rows 1..n_samples, plus a key of a later version."""
    rng = np.random.default_rng(seed)
    res = copy.deepcopy(_calibrated())
    res["dh"][1]["a_mm"] += 0.75
    res["dh_table"][1]["a_mm"] += 0.75
    res["dh_table"][1]["delta_a_mm"] += 0.75
    res["model_selection"]["kinematics"] = "identifiable"
    res["noise"].update(sigma_L_mm=res["noise"]["stated"]["sigma_L_mm"], sigma_D_mm=res["noise"]["stated"]["sigma_D_mm"])
    res["method"] = "lm"
    res["fixed_parameters"] = [{"name": "theta1", "reason": "base rotation not observable"}]
    res["metrics"].update(before={"rmse_mm": 2.0, "mean_mm": 1.5, "max_mm": 4.0},
                          train={"rmse_mm": 0.1, "mean_mm": 0.08, "max_mm": 0.3},
                          test={"rmse_mm": 0.12, "mean_mm": 0.09, "max_mm": 0.35})
    res["iterations"] = len(hist) - 1
    res["time_s"] = 0.4
    res["data_issues"] = [{"row": 3, "line": 4, "column": "L", "message": "outlier", "excluded": True, "kind": "outlier"}]
    res["history"] = [h.to_dict() for h in hist]
    res["test_rows"] = [{"row": i + 1} for i in range(n_samples)]
    res["residuals"] = {"evaluated_on": "test", "before_mm": rng.normal(0, 2, n_samples).tolist(),
                        "after_mm": rng.normal(0, 0.1, n_samples).tolist()}
    res["some_future_key"] = {"ignored": True}
    return res


@pytest.fixture
def session(tmp_path: Path) -> store.Session:
    s = store.create_session(tmp_path, session_id="rec-1", robot=ROBOT, planes=PLANES, anchors=ANCHORS, operator="ana")
    rng = np.random.default_rng(3)
    q = ROBOT.home_deg + rng.normal(0.0, 8.0, (N, 6))
    for i in range(N):
        store.append_sample(
            s, q[i], 1000.0 + i, 0.01 * i, "P1" if i % 3 else "P2", timestamp=1.7e9 + 2 * i, pose_id=f"p{i}"
        )
    return s


def test_recording_contents(session: store.Session) -> None:
    ds = store.samples_dataset(session)
    tcp = fk(ROBOT, ds.q_deg)[:, :3, 3]
    hist = history(7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec = Recorder(session)  # replays manifest + samples
        assert rec.enabled and rr.get_global_data_recording() is None
        rec.log_selection([2, 5, 11], curve_ks=[1, 2, 3, 4], curve_values=[0.1, 0.4, 0.6, 0.65])
        for h in hist:
            rec.log_iteration("lm", h)
        res = result_dict(N, hist)
        store.save_result(session, "lm", res)
        rec.log_result("lm", res)
        rec.close()
    assert rec.errors == 0 and not rec.enabled
    reader = RrdReader(str(session.recording_path))
    assert [(r.application_id, r.recording_id) for r in reader.recordings()] == [("robocal", "rec-1")]
    assert len(reader.blueprints()) >= 1  # one per layout change (a new run adds its views)
    e = read_rrd(session.recording_path)
    expected = {
        "world",
        "world/robot/nominal",
        "world/robot/nominal/joints",
        "world/planes/P1",
        "world/planes/P2",
        "world/anchors",
        "world/tcp",
        "world/cables",
        "world/robot/pose",
        "world/selection",
        "world/calibrated/lm/robot",
        "world/calibrated/lm/anchors",
        "samples/L",
        "samples/D",
        "selection/curve",
        "selection/summary",
        "session/info",
        "runs/lm/cost",
        "runs/lm/step",
        "runs/lm/rms/cable",
        "runs/lm/rms/plane",
        "runs/lm/extra/mu",
        "runs/lm/residual/before",
        "runs/lm/residual/after",
        "runs/lm/dh",
        "runs/lm/report",
    }
    assert expected <= set(e)
    # one row per sample
    for name in (
        "world/tcp",
        "world/cables",
        "world/robot/pose",
        "samples/L",
        "samples/D",
        "runs/lm/residual/before",
        "runs/lm/residual/after",
    ):
        assert [r["sample"] for r in e[name]["rows"]] == list(range(N)), name
    assert [r["capture_time"] for r in e["samples/L"]["rows"]][:2] == [
        np.datetime64(int(1.7e9), "s"),
        np.datetime64(int(1.7e9) + 2, "s"),
    ]
    np.testing.assert_allclose(scalars(e["samples/L"], "sample")[1], ds.L_mm)
    np.testing.assert_allclose(scalars(e["samples/D"], "sample")[1], ds.D_mm)
    pos = np.array([r["Points3D:positions"][0] for r in e["world/tcp"]["rows"]])
    np.testing.assert_allclose(pos, tcp, rtol=1e-6, atol=1e-3)
    cables = [np.array(r["LineStrips3D:strips"][0]) for r in e["world/cables"]["rows"]]
    for i, strip in enumerate(cables):
        anchor = ANCHORS[0 if ds.plane[i] == "P1" else 1]["position_mm"]
        np.testing.assert_allclose(strip, [anchor, tcp[i]], atol=1e-3)
    skel = np.array(e["world/robot/pose"]["rows"][4]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(skel, frames(ROBOT, ds.q_deg[4])[0, :, :3, 3], atol=1e-3)
    # one row per solver iteration, values as logged
    for name, values in (
        ("cost", [h.cost for h in hist]),
        ("step", [h.step for h in hist]),
        ("rms/cable", [h.block_rms["cable"] for h in hist]),
        ("rms/plane", [h.block_rms["plane"] for h in hist]),
        ("extra/mu", [h.extra["mu"] for h in hist]),
    ):
        its, vals = scalars(e[f"runs/lm/{name}"], "iteration")
        assert its == list(range(7)), name
        np.testing.assert_allclose(vals, values)
    np.testing.assert_allclose(scalars(e["runs/lm/residual/after"], "sample")[1], res["residuals"]["after_mm"])
    ks, curve = scalars(e["selection/curve"], "k")
    assert ks == [1, 2, 3, 4]
    np.testing.assert_allclose(curve, [0.1, 0.4, 0.6, 0.65])
    np.testing.assert_allclose(e["world/selection"]["static"]["Points3D:positions"], tcp[[2, 5, 11]], atol=1e-3)
    # plane patches lie on their planes
    for p in PLANES:
        corners = np.array(e[f"world/planes/{p['label']}"]["static"]["Mesh3D:vertex_positions"])
        n = np.asarray(p["normal"], dtype=float)
        np.testing.assert_allclose(corners @ n / np.linalg.norm(n), p["offset_mm"] / np.linalg.norm(n), atol=1e-2)
    anchors = np.array(e["world/anchors"]["static"]["Points3D:positions"])
    np.testing.assert_allclose(anchors, [a["position_mm"] for a in ANCHORS])
    # markdown documents
    dh_doc = e["runs/lm/dh"]["static"]
    assert dh_doc["TextDocument:media_type"] == ["text/markdown"]
    text = dh_doc["TextDocument:text"][0]
    assert "| a2 | mm | 900.000 | 900.750 | +0.750 | — | estimated |" in text
    report = e["runs/lm/report"]["static"]["TextDocument:text"][0]
    assert report.startswith("# Calibration of HSR-JR680 — run lm")
    assert "**kinematics corrected (measured gain 1.880 mm on the held-out samples)**" in report
    assert "| θ1 | kept at nominal | base rotation not observable |" in report
    assert "| after: held-out samples | 0.120 | 0.090 | 0.350 |" in report and "None" not in report
    assert "selected**: 3 samples" in e["selection/summary"]["static"]["TextDocument:text"][0]
    assert "rec-1" in e["session/info"]["static"]["TextDocument:text"][0]
    calibrated = np.array(e["world/calibrated/lm/robot"]["static"]["LineStrips3D:strips"][0])
    assert calibrated.shape == (7, 3)


def test_reopen_rebuilds_from_session_files(session: store.Session) -> None:
    hist = history(7)
    with Recorder(session) as rec:
        for h in hist:
            rec.log_iteration("lm", h)
        store.save_result(session, "lm", result_dict(N, hist))
    size_first = session.recording_path.stat().st_size
    # resume: more samples, a second run saved without live logging, a selection
    for i in range(N, N + 5):
        store.append_sample(session, ROBOT.home_deg + i * 0.1, 1000.0 + i, 0.0, "P1", timestamp=1.8e9 + i)
    store.save_result(session, "admm", result_dict(N + 5, history(4, 2.0), seed=1))
    store.save_selection(session, {"indices": [0, 31], "k": [1, 2], "values": [0.3, 0.5], "method": "mcs"})
    with Recorder(session) as rec:
        assert session.recording_path.with_name("recording.prev.rrd").exists()
        rec.log_sample(N + 5, ROBOT.home_deg, 1234.5, 0.25, "P2", timestamp=1.9e9)
    assert not session.recording_path.with_name("recording.prev.rrd").exists()
    e = read_rrd(session.recording_path)
    assert [r["sample"] for r in e["world/tcp"]["rows"]] == list(range(N + 6))  # no duplicates
    assert scalars(e["samples/L"], "sample")[1][-1] == 1234.5
    assert scalars(e["runs/lm/cost"], "iteration")[0] == list(range(7))
    its, cost = scalars(e["runs/admm/cost"], "iteration")
    assert its == list(range(4))
    np.testing.assert_allclose(cost, [h.cost for h in history(4, 2.0)])
    assert len(e["runs/admm/residual/before"]["rows"]) == N + 5
    assert e["world/selection"]["static"]["Points3D:positions"].__len__() == 2
    assert scalars(e["selection/curve"], "k")[0] == [1, 2]
    assert session.recording_path.stat().st_size > size_first


def test_logging_never_raises(session: store.Session, tmp_path: Path) -> None:
    rec = Recorder(session, replay=False)
    with pytest.warns(RecorderWarning, match="log_iteration failed: ValueError: invalid run name"):
        assert rec.log_iteration("../evil", history(1)[0]) is None
    with pytest.warns(RecorderWarning, match="log_samples failed"):
        rec.log_samples(None)  # type: ignore[arg-type]
    with pytest.warns(RecorderWarning, match="log_result failed: ValueError: invalid run name"):
        rec.log_result("../evil", result_dict(N, history(2)))
    with pytest.warns(RecorderWarning, match="log_selection failed"):
        rec.log_selection([0], curve_ks=[1, 2], curve_values=[1.0])
    rec.log_result("odd", {"dh": "not a table", "metrics": 5, "residuals": {"before": "garbage"}, "history": [3]})
    assert rec.errors == 4 and rec.enabled
    rec.close()
    rec.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec.log_iteration("lm", history(1)[0])  # closed: a silent no-op
    with pytest.warns(RecorderWarning, match="rerun recorder disabled"):
        broken = Recorder(None, path=tmp_path / "no" / "such" / "dir" / "x.rrd")
    assert not broken.enabled and broken.log_setup(ROBOT) is None
    e = read_rrd(session.recording_path)
    assert "runs/odd/dh" in e and "_No DH table" in e["runs/odd/dh"]["static"]["TextDocument:text"][0]


def test_log_setup_none_keeps_robot(session: store.Session) -> None:
    fitted = [{"label": "P1", "normal": [0.0, 0.0, 1.0], "offset_mm": 151.0}]
    with Recorder(session) as rec:
        rec.log_setup(None, fitted, None)  # after a run: fitted planes, same robot and anchors
        rec.log_result("lm", result_dict(N, history(2)))
    e = read_rrd(session.recording_path)
    corners = np.array(e["world/planes/P1"]["static"]["Mesh3D:vertex_positions"])
    np.testing.assert_allclose(corners[:, 2], 151.0, atol=1e-3)
    np.testing.assert_allclose(e["world/anchors"]["static"]["Points3D:positions"], [a["position_mm"] for a in ANCHORS])
    assert "world/calibrated/lm/robot" in e  # needs the robot kept from the replayed manifest
    assert "| a2 | mm | 900.000 | 900.750 | +0.750 | — | estimated |" in e["runs/lm/dh"]["static"]["TextDocument:text"][0]


def test_one_recorder_per_session(session: store.Session) -> None:
    first = get_recorder(session)
    assert get_recorder(session) is first  # a page reload in the same process reuses it
    with pytest.warns(RecorderWarning, match="already being recorded"):
        second = Recorder(session)
    assert not second.enabled
    first.log_iteration("lm", history(1)[0])
    first.close()
    third = get_recorder(session)
    assert third is not first and third.enabled
    third.close()


def test_live_sink_binds_loopback(session: store.Session) -> None:
    with Recorder(session, live=True, replay=False) as rec:
        assert rec.live_url is not None and rec.live_url.startswith("rerun+http://127.0.0.1:")
        port = int(rec.live_url.rsplit(":", 1)[1].split("/")[0])
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        assert listen_addresses(port) == {LOOPBACK_HEX}
        rec.log_iteration("lm", history(1)[0])


def test_busy_live_port_keeps_file_recording(session: store.Session) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.warns(RecorderWarning, match=f"port {port} is in use; no live viewer sink"):
            rec = Recorder(session, live=True, live_port=port)
        assert rec.enabled and rec.live_url is None
        rec.log_iteration("lm", history(1)[0])
        rec.close()
    assert rec.errors == 0 and len(read_rrd(session.recording_path)["world/tcp"]["rows"]) == N


def test_plane_patch_and_markdown() -> None:
    plane = {"label": "A", "normal": [0.0, 0.0, 2.0], "offset_mm": 100.0}
    pts = np.array([[0.0, 0.0, 50.0], [300.0, 100.0, 50.0], [-200.0, 400.0, 50.0]])
    corners = plane_patch(plane, pts)
    np.testing.assert_allclose(corners[:, 2], 50.0)
    assert corners[:, 0].min() < -200 and corners[:, 0].max() > 300 and corners[:, 1].max() > 400
    np.testing.assert_allclose(plane_patch(plane, None, half_size=10.0)[:, 2], 50.0)
    with pytest.raises(ValueError, match="non-zero 3-vector"):
        plane_patch({"normal": [0, 0, 0]})
    md = dh_markdown("r", result_dict(N, history(2)))
    assert md.splitlines()[4] == "| parameter | unit | nominal | calibrated | change | ± 1σ | status |"
    assert "| a2 | mm | 900.000 | 900.750 | +0.750 | — | estimated |" in md and "| d4 | mm | 1030.200 | 1030.200 | +0.000 | — | estimated |" in md
    assert dh_markdown("r", {"dh": ROBOT.to_dict()["dh"]}) == (
        "# Calibrated DH — run `r`\n\n_No DH table in this result (run r: missing key 'robocal_version' (not a "
        "robocal RESULT.json?))._\n")
    rep = report_markdown("r", {"fixed_parameters": [], "metrics": {"test": {"rmse_mm": None}}})
    assert rep == ("# Run `r`\n\n_This result cannot be shown: run r: missing key 'robocal_version' (not a robocal "
                   "RESULT.json?)._\n")


# ----------------------------------------------------------------------------------------------------- viewer


def _http(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=5) as resp:
        return int(resp.status), resp.read()


def listen_addresses(port: int) -> set[str]:
    """IPv4/IPv6 addresses (hex, as in /proc/net/tcp*) listening on ``port``."""
    out = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, hexport = fields[1].rsplit(":", 1)
            if int(hexport, 16) == port and fields[3] == "0A":  # 0A = LISTEN
                out.add(addr)
    return out


LOOPBACK_HEX = "0100007F"  # 127.0.0.1 in /proc/net/tcp byte order


def _port_closed(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1):
            return False
    except OSError:
        return True


def test_start_viewer_serves_http_on_loopback(session: store.Session) -> None:
    with Recorder(session):
        pass
    proc, url = viewer.start_viewer(session.recording_path, timeout=30)
    try:
        assert url.startswith("http://127.0.0.1:") and "url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url
        status, body = _http(url)
        assert status == 200 and b"<html" in body.lower()
        port = int(url.split(":")[2].split("/")[0])
        assert listen_addresses(port) == {LOOPBACK_HEX}  # loopback only, not 0.0.0.0
    finally:
        viewer.stop_viewer(proc)
    assert proc.returncode is not None and _port_closed(port)
    with pytest.raises(FileNotFoundError, match="recording not found"):
        viewer.start_viewer(session.path / "missing.rrd")


def test_cli_view_prints_url_and_stops_on_sigterm(session: store.Session, tmp_path: Path) -> None:
    port = viewer.free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "sessions", "--data-dir", str(tmp_path), "view", "rec-1", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=str(REPO),
    )
    try:
        line: list[str] = []
        t = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        t.start()
        t.join(60)
        assert line and line[0].startswith(f"http://127.0.0.1:{port}/?url="), line
        assert _http(line[0].strip())[0] == 200
        assert session.recording_path.exists()  # built from the session files because it was missing
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert _port_closed(port)
