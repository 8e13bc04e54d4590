"""Issue 14, the sessions part: no silent data mix-ups between data files, only real sessions exported (also from a
read-only archive), damaged result files shown as damaged, repaired empty/torn samples files, no leftovers of a
killed run in exports, a viewer that dies with its parent and binds where it is told."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from procutil import run_module

from robocal.io import load_dataset, write_csv
from robocal.kinematics import PRESETS
from robocal.sim import make_rig
from sessions import cli, store

REPO = Path(__file__).resolve().parents[1]
FAST = ("--drift", "none", "--kinematics", "strong", "--anchor", "shared", "--quiet")
MIX_MESSAGE = "this session holds samples of good.csv: start a new session or add these as a new recording"


def robocal(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return run_module("app.cli", *args, timeout=timeout, cwd=REPO)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """good.csv and other.csv: two recordings of 60 rows (same rows count), longer.csv: 90 rows of a third."""
    d = tmp_path_factory.mktemp("data")
    rig = make_rig(seed=21)
    out = {}
    for name, n, seed in (("good", 20, 4), ("other", 20, 5), ("longer", 30, 6)):
        ds, _ = rig.dataset(n, seed=seed)
        write_csv(ds, d / f"{name}.csv")
        out[name] = d / f"{name}.csv"
    return out


def one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


# --------------------------------------------------------------------------------- item 1: one file per session


def test_a_second_data_file_is_refused_not_mixed_in(files: dict[str, Path], tmp_path: Path) -> None:
    sdir = tmp_path / "S"
    r = robocal("calibrate", str(files["good"]), "--session-dir", str(sdir), "--run-name", "a", *FAST)
    assert r.returncode == 0, r.stderr
    session = store.session_at(sdir)
    before = session.samples_path.read_bytes()
    for other in ("other", "longer"):  # same row count, and longer (its rows 61-90 were appended before)
        r = robocal("calibrate", str(files[other]), "--session-dir", str(sdir), "--run-name", other, *FAST)
        assert r.returncode == 2, r.stderr
        line = one_line(r.stderr)
        assert line.startswith("robocal calibrate: error: session 'S': this session holds samples of good.csv")
        assert line.endswith(": start a new session or add these as a new recording")
        assert f"of {other}.csv differs from the stored sample 1" in line
    assert session.samples_path.read_bytes() == before  # nothing written
    assert store.list_runs(session) == ["a"]  # no result computed on another file's rows saved in the session


def test_each_result_records_the_samples_it_used(files: dict[str, Path], tmp_path: Path) -> None:
    sdir = tmp_path / "S"
    for run in ("a", "b"):  # the same file again: accepted, nothing added
        r = robocal("calibrate", str(files["good"]), "--session-dir", str(sdir), "--run-name", run, *FAST)
        assert r.returncode == 0, r.stderr
    session = store.session_at(sdir)
    assert store.sample_count(session) == 60
    assert store.load_result(session, "a").get("samples", {}).get("source") == "good.csv"
    from sessions.calibration_io import samples_sha256

    expected = {"source": "good.csv", "sha256": samples_sha256(load_dataset(files["good"])), "n": 60,
                "pose_ids": [str(i) for i in range(1, 61)]}  # fmt: skip
    for run in ("a", "b"):
        assert store.load_result(session, run)["samples"] == expected
    stored = store.samples_dataset(session)
    assert stored.extra["pose_id"].tolist() == expected["pose_ids"] and set(stored.extra["source"]) == {"good.csv"}


def test_capture_session_takes_back_its_own_samples_but_no_other_file(files: dict[str, Path], tmp_path: Path) -> None:
    s = store.create_session(tmp_path, session_id="cap", robot=PRESETS["HSR-JR680"])
    ds = load_dataset(files["good"])
    store.append_samples(s, ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, timestamp=1.7e9 + np.arange(len(ds)),
                         source="workcell 1", pose_id=[f"{p}-{i:03d}" for i, p in enumerate(ds.plane)])  # fmt: skip
    own = tmp_path / "own.csv"
    own.write_bytes(s.samples_path.read_bytes())  # the session's samples.csv, calibrated back into it
    r = robocal("calibrate", str(own), "--session-dir", str(s.path), *FAST)
    assert r.returncode == 0, r.stderr
    assert store.sample_count(s) == 60
    assert store.load_result(s, "lm")["samples"]["pose_ids"][:2] == ["P1-000", "P1-001"]
    r = robocal("calibrate", str(files["good"]), "--session-dir", str(s.path), "--run-name", "g", *FAST)
    assert r.returncode == 2
    assert "this session holds samples captured with workcell 1: start a new session" in one_line(r.stderr)
    assert store.sample_count(s) == 60 and store.list_runs(s) == ["lm"]


# ------------------------------------------------------------------------------ item 7: export real sessions only


def test_export_refuses_symlinks_and_folders_without_manifest(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = tmp_path / "data"
    store.create_session(root, session_id="real")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_text("not a session")
    (store.sessions_dir(root) / "evil").symlink_to(outside, target_is_directory=True)
    (store.sessions_dir(root) / "bare").mkdir()
    (store.sessions_dir(root) / "bare" / "notes.txt").write_text("x")
    assert cli.main(["--data-dir", str(root), "export", "evil", "--out", str(tmp_path / "e.zip")]) == 2
    link = store.sessions_dir(root) / "evil"
    assert capsys.readouterr().err.strip() == f"error: session 'evil' is a symbolic link ({link}), not a session folder"
    assert sorted(p.name for p in outside.iterdir()) == ["secret.txt"]  # no .lock, no exports/ created in it
    assert cli.main(["--data-dir", str(root), "export", "bare", "--out", str(tmp_path / "b.zip")]) == 2
    assert "session 'bare': no manifest.json in" in capsys.readouterr().err
    assert not (tmp_path / "e.zip").exists() and not (tmp_path / "b.zip").exists()
    assert sorted(p.name for p in (store.sessions_dir(root) / "bare").iterdir()) == ["notes.txt"]
    entry = {e["id"]: e for e in store.list_sessions(root)}["evil"]
    assert "symbolic link" in entry["error"]


def test_export_of_a_read_only_archive_to_a_writable_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "data"
    s = store.create_session(root, session_id="ro")
    store.append_sample(s, [1, 2, 3, 4, 5, 6], 1000.0, 5.0, "P1")
    with store.session_lock(s):
        pass  # .lock exists, as in any session that was written
    real_open = os.open

    def read_only_fs(path: object, flags: int, *args: object, **kw: object) -> int:
        writes = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
        if str(path).startswith(str(root)) and flags & writes:
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, flags, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "open", read_only_fs)
    out = store.export_zip(s, tmp_path / "out" / "ro.zip")
    monkeypatch.undo()
    with zipfile.ZipFile(out) as zf:
        assert sorted(zf.namelist()) == ["ro/manifest.json", "ro/samples.csv"]


def test_export_waits_for_a_writer_and_keeps_it_out(tmp_path: Path) -> None:
    s = store.create_session(tmp_path, session_id="w")
    events: list[str] = []
    with store.session_lock(s):
        t = threading.Thread(target=lambda: (store.export_zip(s, tmp_path / "w.zip"), events.append("exported")))
        t.start()
        time.sleep(0.3)
        assert events == []  # the reader lock waits for the writer
        events.append("written")
    t.join(10)
    assert events == ["written", "exported"]


# ------------------------------------------------------------------------------ item 14: damaged result files


def test_sessions_show_marks_damaged_results_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    s = store.create_session(tmp_path, session_id="d")
    store.save_result(s, "good", {"method": "lm", "iterations": 3, "metrics": {"test": {"rmse_mm": 0.5}}})
    (s.results_dir / "shape.json").write_text('{"metrics": "x"}')
    (s.results_dir / "cut.json").write_text('{"method": "lm", "metrics": {"te')
    assert cli.main(["--data-dir", str(tmp_path), "show", "d"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "  good: lm, 3 iterations, test RMSE 0.5000 mm" in out
    assert "  shape: DAMAGED: results/shape.json: damaged: 'metrics' is str, expected an object" in out
    assert any(ln.startswith("  cut: DAMAGED: cut.json: not valid JSON (line 1") for ln in out), out
    assert cli.main(["--data-dir", str(tmp_path), "show", "d", "--json"]) == 0
    runs = json.loads(capsys.readouterr().out)["runs"]
    assert runs["good"]["method"] == "lm" and "damaged" in runs["shape"]["error"] and "error" in runs["cut"]


def test_archive_page_shows_a_truncated_result_as_damaged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from streamlit.testing.v1 import AppTest

    from app import services, worker

    root = tmp_path / "data"
    monkeypatch.setenv("ROBOCAL_DATA", str(root))
    s = services.ensure_demo_session(root)
    st = services.load_state(s)
    loaded = services.load_session_data(s, st)
    assert loaded is not None
    w = worker.start_worker(s, loaded.ds, st.robot_model(), [worker.RunSpec("lm", services.build_options(st, "lm"))])
    w.join(120)
    assert store.list_runs(s) == ["lm"]
    (s.results_dir / "cut.json").write_text(store.result_path(s, "lm").read_text()[:200])  # truncated
    at = AppTest.from_file(str(REPO / "app" / "main.py"), default_timeout=60)
    at.query_params["session"] = s.id
    at.run()
    at.switch_page("steps/archive.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    warnings = [str(e.value) for e in at.warning]
    assert any(t.startswith("Run cut: the result file is damaged") and "not valid JSON" in t for t in warnings)
    assert len(at.dataframe) == 2  # the sessions table and the runs table (the good run)
    assert at.get("plotly_chart")  # the good run's residual figure is still drawn
    # the Results step opens the newest run: one whose metrics are not an object is named, the page does not crash
    (s.results_dir / "shape.json").write_text('{"method": "lm", "metrics": "x"}')
    at.switch_page("steps/results.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    assert any("shape.json" in t and "'metrics' is str" in t for t in (str(e.value) for e in at.error))


# ---------------------------------------------------------------- item 18: empty or torn samples.csv is repaired


@pytest.mark.parametrize("content", [b"", b"q1,q2,q3,q", b"\xff\xfeq1,q"])
def test_empty_or_torn_header_is_repaired(tmp_path: Path, content: bytes) -> None:
    s = store.create_session(tmp_path, session_id="h")
    s.samples_path.write_bytes(content)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", store.SessionWarning)
        assert store.append_sample(s, [1, 2, 3, 4, 5, 6], 1000.0, 5.0, "P1", pose_id="a") == 0  # not refused forever
    assert s.samples_path.read_text().splitlines()[0] == ",".join(store.SAMPLE_COLUMNS)
    assert len(store.samples_dataset(s)) == 1
    s.samples_path.write_bytes(content)
    info = store.resume_session(s, warn=False)
    assert info.n_samples == 0 and info.repaired_bytes == len(content) and info.repaired is not None
    if content:
        assert info.repaired.message.startswith(f"torn header ({len(content)} bytes, an interrupted write)")
        assert content in s.torn_path.read_bytes()
    else:
        assert info.repaired.message == "empty file (0 bytes): header rewritten"
    assert store.append_sample(s, [1, 2, 3, 4, 5, 6], 1000.0, 5.0, "P1", pose_id="a") == 0
    assert s.samples_path.read_text().splitlines()[0] == ",".join(store.SAMPLE_COLUMNS)
    assert len(store.samples_dataset(s)) == 1


# ---------------------------------------------------------------------------- item 19: leftovers of a killed run


def test_export_leaves_out_a_previous_recording_and_lock_files(tmp_path: Path) -> None:
    s = store.create_session(tmp_path, session_id="p")
    s.recording_path.write_bytes(b"RRD")
    (s.path / "recording.prev.rrd").write_bytes(b"OLD")  # left by a killed capture
    (s.path / ".capture.lock").write_text("123\n")
    with zipfile.ZipFile(store.export_zip(s, tmp_path / "p.zip")) as zf:
        assert sorted(zf.namelist()) == ["p/manifest.json", "p/recording.rrd", "p/samples.csv"]


def test_cli_runs_close_their_recording(files: dict[str, Path], tmp_path: Path) -> None:
    sdir = tmp_path / "S"
    for run in ("a", "b"):
        assert robocal("calibrate", str(files["good"]), "--session-dir", str(sdir), "--run-name", run,
                       *FAST).returncode == 0  # fmt: skip
        assert not (sdir / "recording.prev.rrd").exists()
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(str(sdir / "recording.rrd")).store().stream().to_chunks()}
    assert {"/runs/a/report", "/runs/b/report"} <= paths


def _viewer_processes(marker: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if any(marker.encode() in c for c in cmd) and any(b"--serve-web" in c for c in cmd):
                out.append(int(d.name))
    return out


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1) as resp:
            return int(resp.status) == 200
    except OSError:
        return False


def test_viewer_does_not_outlive_a_killed_parent(tmp_path: Path) -> None:
    from sessions.recorder import Recorder

    s = store.create_session(tmp_path, session_id="v")
    with Recorder(s):
        pass
    script = tmp_path / "parent.py"
    script.write_text("import sys, time\nfrom sessions import viewer\n"
                      "proc, url = viewer.start_viewer(sys.argv[1])\nprint(url, flush=True)\ntime.sleep(300)\n")
    parent = subprocess.Popen([sys.executable, str(script), str(s.recording_path)], stdout=subprocess.PIPE, text=True,
                              cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))  # fmt: skip
    try:
        url = parent.stdout.readline().strip()  # type: ignore[union-attr]
        page = url.split("?")[0]
        assert _answers(page), url
        parent.kill()  # kill -9 of the app
        parent.wait(10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (_answers(page) or _viewer_processes(str(s.recording_path))):
            time.sleep(0.2)
        assert not _answers(page), "the viewer still serves after its parent was killed"
        assert _viewer_processes(str(s.recording_path)) == []
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid in _viewer_processes(str(s.recording_path)):  # an orphan of this test only
            os.kill(pid, signal.SIGKILL)


def _listen_addresses(port: int) -> set[str]:
    addrs = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        host, p = local.split(":")
        if int(p, 16) == port and state == "0A":  # LISTEN
            addrs.add(host)
    return addrs


def test_viewer_bind_address_from_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sessions import viewer
    from sessions.recorder import Recorder

    s = store.create_session(tmp_path, session_id="b")
    with Recorder(s):
        pass
    web, grpc = viewer.free_port(), viewer.free_port()
    monkeypatch.setenv("ROBOCAL_VIEWER_BIND", "0.0.0.0")
    monkeypatch.setenv("ROBOCAL_VIEWER_PORT", str(web))
    monkeypatch.setenv("ROBOCAL_VIEWER_GRPC_PORT", str(grpc))
    proc, url = viewer.start_viewer(s.recording_path)
    try:
        assert _listen_addresses(web) == {"00000000"}  # all addresses, as inside a container
        # the browser is sent to the loopback address (the port published on the host)
        assert url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy")
    finally:
        viewer.stop_viewer(proc)
    monkeypatch.setenv("ROBOCAL_VIEWER_BIND", "localhost:80")
    with pytest.raises(ValueError, match=r"ROBOCAL_VIEWER_BIND='localhost:80': not an IP address"):
        viewer.start_viewer(s.recording_path)
    monkeypatch.delenv("ROBOCAL_VIEWER_BIND")
    monkeypatch.delenv("ROBOCAL_VIEWER_PORT")
    monkeypatch.delenv("ROBOCAL_VIEWER_GRPC_PORT")
    assert viewer.viewer_bind() == "127.0.0.1"  # the default outside Docker
