"""The session archive: ids, manifest, samples.csv (append, crash, resume, concurrency), JSON, listing, export."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from robocal.kinematics import PRESETS
from sessions import cli, store
from sessions.store import SessionWarning

REPO = Path(__file__).resolve().parents[1]
ID_MESSAGE = "use 1-64 characters from A-Z a-z 0-9 _ . -, starting with a letter or digit, without '..'"
PLANES = [
    {"label": "P1", "normal": [0.0, 0.0, 1.0], "offset_mm": 150.0},
    {"label": "P2", "normal": [1.0, 0.0, 0.0], "offset_mm": 1400.0},
]


def q_of(i: int) -> list[float]:
    """Deterministic joint vector of pose i (the writer subprocess uses the same formula)."""
    return [i * 0.5, -i * 0.25, 1.0 + i / 3.0, 2.0, 3.0, 4.0 + i / 7.0]


WRITER = textwrap.dedent(
    """
    import os, sys, time
    from sessions import store

    def q_of(i):
        return [i * 0.5, -i * 0.25, 1.0 + i / 3.0, 2.0, 3.0, 4.0 + i / 7.0]

    root, sid, mode, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    s = store.open_session(sid, root)
    for i in range(n):
        idx = store.append_sample(s, q_of(i), 1000.0 + i, i / 100.0, "P1" if i % 2 else "P2",
                                  timestamp=1.7e9 + i, source="sim", pose_id=f"pose{i:04d}")
        print(idx, flush=True)
        if mode == "slow":
            time.sleep(0.003)
    if mode == "torn":
        fd = os.open(s.samples_path, os.O_WRONLY | os.O_APPEND)
        os.write(fd, b"9.5,8.25,7")  # a row cut short, as if the machine died mid-write
        os.fsync(fd)
        print("torn", flush=True)
    if mode in ("torn", "hold"):
        time.sleep(120)
    """
)

LOCK_HOLDER = textwrap.dedent(
    """
    import sys, time
    from sessions import store
    s = store.open_session(sys.argv[2], sys.argv[1])
    with store.session_lock(s):
        print("locked", flush=True)
        time.sleep(120)
    """
)

JSON_WRITER = textwrap.dedent(
    """
    import sys
    from sessions import store
    path = sys.argv[1]
    i = 0
    while True:
        store.atomic_write_json(path, {"i": i, "payload": [i] * (20000 + 7 * (i % 3))})
        if i == 3:
            print("started", flush=True)
        i += 1
    """
)


def _script(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _spawn(script: Path, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, str(script), *args], stdout=subprocess.PIPE, text=True, env=env, cwd=str(REPO)
    )


def _read_line(proc: subprocess.Popen[str], timeout: float = 30.0) -> str:
    """Next stdout line of ``proc`` within ``timeout`` s (fails the test otherwise)."""
    out: list[str] = []
    t = threading.Thread(target=lambda: out.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    t.start()
    t.join(timeout)
    if not out:
        proc.kill()
        pytest.fail(f"no output from subprocess within {timeout} s")
    return out[0].strip()


def _kill9(proc: subprocess.Popen[str]) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture
def session(root: Path) -> store.Session:
    return store.create_session(
        root,
        session_id="s1",
        operator="ana",
        robot=PRESETS["HSR-JR680"],
        planes=PLANES,
        anchors=[{"planes": ["P1", "P2"], "position_mm": [1000.0, 0.0, 0.0]}],
        devices=[{"kind": "drawstring", "port": "/dev/ttyUSB0"}],
    )


def _check_rows(ds, n: int) -> None:  # type: ignore[no-untyped-def]
    """``ds`` holds exactly poses 0..n-1 once each, in order, with the writer's values."""
    assert len(ds) == n
    np.testing.assert_array_equal(ds.row, np.arange(1, n + 1))
    assert ds.extra["pose_id"].tolist() == [f"pose{i:04d}" for i in range(n)]
    expected = np.array([q_of(i) for i in range(n)]).reshape(n, 6)
    np.testing.assert_array_equal(ds.q_deg, expected)
    np.testing.assert_array_equal(ds.L_mm, 1000.0 + np.arange(n))
    np.testing.assert_array_equal(ds.D_mm, np.arange(n) / 100.0)
    np.testing.assert_array_equal(ds.order, 1.7e9 + np.arange(n))


# ------------------------------------------------------------------------------------------------ ids, root


@pytest.mark.parametrize("sid", ["a", "S1", "20260101-120000-abc123", "run_2.v3", "x" * 64, "9-._z"])
def test_valid_ids(sid: str) -> None:
    assert store.validate_id(sid) == sid


@pytest.mark.parametrize(
    "sid",
    [
        "",
        ".",
        "..",
        "../x",
        "../../etc/passwd",
        "a/b",
        "a\\b",
        "/abs",
        "a..b",
        ".hidden",
        "-x",
        "_x",
        "x" * 65,
        "a b",
        "é",
        "a\n",
        "a\x00",
        5,
        None,
    ],
)
def test_invalid_ids_exact_message(sid: object) -> None:
    with pytest.raises(ValueError) as exc:
        store.validate_id(sid)
    assert str(exc.value) == f"invalid session id {sid!r}: {ID_MESSAGE}"


def test_path_traversal_never_leaves_root(root: Path, session: store.Session, tmp_path: Path) -> None:
    for bad in ("../escape", "../../escape", "..", "x/../../escape"):
        with pytest.raises(ValueError, match="invalid session id"):
            store.create_session(root, session_id=bad)
        with pytest.raises(ValueError, match="invalid session id"):
            store.open_session(bad, root)
    with pytest.raises(ValueError) as exc:
        store.save_result(session, "../../escape", {"method": "lm"})
    assert str(exc.value) == f"invalid run name '../../escape': {ID_MESSAGE}"
    assert not (tmp_path / "escape").exists() and not (root / "escape").exists()
    assert not (root / "escape.json").exists()


def test_data_root_resolution(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("ROBOCAL_DATA", raising=False)
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert store.data_root() == (tmp_path / "home" / ".local" / "share" / "robocal").resolve()
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert store.data_root() == (tmp_path / "xdg" / "robocal").resolve()
    monkeypatch.setenv("XDG_DATA_HOME", "relative/ignored")
    assert store.data_root() == (tmp_path / "home" / ".local" / "share" / "robocal").resolve()
    monkeypatch.setenv("ROBOCAL_DATA", str(tmp_path / "env"))
    assert store.data_root() == (tmp_path / "env").resolve()
    assert store.sessions_dir(tmp_path / "given") == (tmp_path / "given" / "sessions").resolve()
    with pytest.raises(ValueError, match="inside the source package"):
        store.data_root(REPO / "sessions" / "data")


# ---------------------------------------------------------------------------------------- create, manifest


def test_create_manifest_and_status_flow(root: Path, session: store.Session) -> None:
    m = store.read_manifest(session)
    assert m["id"] == "s1" and m["status"] == "new" and m["operator"] == "ana"
    assert m["robot"]["name"] == "HSR-JR680" and len(m["robot"]["dh"]) == 6
    assert m["planes"] == PLANES and m["devices"][0]["kind"] == "drawstring"
    assert m["versions"]["format"] == store.FORMAT_VERSION and m["versions"]["numpy"] == np.__version__
    assert session.samples_path.read_text() == ",".join(store.SAMPLE_COLUMNS) + "\n"
    assert (session.path / "results").is_dir() and (session.path / "exports").is_dir()
    assert not [p for p in session.path.parent.iterdir() if p.name.startswith(".")]  # temp folder renamed away
    with pytest.raises(FileExistsError, match="already exists"):
        store.create_session(root, session_id="s1")

    assert store.append_sample(session, q_of(0), 1000, 0, "P1") == 0
    assert store.read_manifest(session)["status"] == "capturing"
    store.mark_captured(session)
    assert store.read_manifest(session)["status"] == "captured"
    store.save_result(session, "lm", {"method": "lm"})
    assert store.read_manifest(session)["status"] == "calibrated"
    store.archive_session(session)
    assert store.read_manifest(session)["status"] == "archived"
    for call in (
        lambda: store.append_sample(session, q_of(1), 1, 1, "P1"),
        lambda: store.save_result(session, "lm2", {}),
        lambda: store.save_selection(session, {"indices": [0]}),
        lambda: store.resume_session(session),
    ):
        with pytest.raises(ValueError) as exc:
            call()
        assert str(exc.value) == "session 's1' is archived; it is read-only"
    assert [e["id"] for e in store.list_sessions(root, include_archived=False)] == []
    assert [e["id"] for e in store.list_sessions(root)] == ["s1"]


def test_update_manifest_is_checked(session: store.Session) -> None:
    m = store.update_manifest(session, notes="hello", operator="bo")
    assert store.read_manifest(session)["notes"] == "hello" and m["operator"] == "bo"
    with pytest.raises(ValueError, match="unknown status 'done'"):
        store.update_manifest(session, status="done")
    with pytest.raises(ValueError, match="cannot be changed"):
        store.update_manifest(session, id="other")
    assert store.read_manifest(session)["status"] == "new"


def test_session_at_exact_folder(tmp_path: Path) -> None:
    s = store.session_at(tmp_path / "cli-run-1", create=True, robot="UR5")
    assert s.id == "cli-run-1" and store.read_manifest(s)["robot"]["name"] == "UR5"
    assert store.session_at(tmp_path / "cli-run-1") == s
    with pytest.raises(FileNotFoundError):
        store.session_at(tmp_path / "missing")
    with pytest.raises(ValueError, match="invalid session id"):
        store.session_at(tmp_path / "bad name", create=True)


# ---------------------------------------------------------------------------------------------- samples


def test_append_and_dataset_roundtrip(session: store.Session) -> None:
    rng = np.random.default_rng(7)
    n = 25
    q = rng.normal(0.0, 60.0, (n, 6))
    L = rng.uniform(500.0, 1500.0, n)
    D = rng.normal(0.0, 2.0, n)
    planes = np.where(rng.random(n) < 0.5, "P1", "P2")
    ts = 1.7e9 + np.cumsum(rng.uniform(0.5, 2.0, n))
    for i in range(n):
        idx = store.append_sample(
            session, q[i], L[i], D[i], planes[i], timestamp=ts[i], source="live", pose_id=f"p{i}", temp_c=20.0 + i
        )
        assert idx == i
    ds = store.samples_dataset(session)
    np.testing.assert_array_equal(ds.q_deg, q)  # repr() floats round-trip exactly
    np.testing.assert_array_equal(ds.L_mm, L)
    np.testing.assert_array_equal(ds.D_mm, D)
    np.testing.assert_array_equal(ds.plane, planes)
    np.testing.assert_array_equal(ds.order, ts)
    np.testing.assert_array_equal(ds.row, np.arange(1, n + 1))
    np.testing.assert_array_equal(ds.extra["temp_c"], 20.0 + np.arange(n))
    assert ds.extra["source"].tolist() == ["live"] * n and ds.issues == ()
    assert ds.source == str(session.samples_path) and ds.planes == tuple(dict.fromkeys(planes.tolist()))
    header = session.samples_path.read_text().splitlines()[0].split(",")
    assert header == [*store.SAMPLE_COLUMNS, "temp_c"]
    assert store.sample_count(session) == n
    assert store.done_pose_ids(session) == {f"p{i}" for i in range(n)}
    # duplicate pose_id: nothing written, the existing index comes back
    assert store.append_sample(session, q[0], 1.0, 1.0, "P1", pose_id="p3") == 3
    assert store.sample_count(session) == n


def test_new_extra_column_widens_header(session: store.Session) -> None:
    store.append_sample(session, q_of(0), 1, 2, "P1", timestamp=1.0)
    store.append_sample(session, q_of(1), 3, 4, "P1", timestamp=2.0, temp_c=21.5)
    store.append_sample(session, q_of(2), 5, 6, "P2", timestamp=3.0, note="ok, fine")
    lines = session.samples_path.read_text().splitlines()
    assert lines[0].split(",")[-2:] == ["temp_c", "note"]
    ds = store.samples_dataset(session)
    assert len(ds) == 3 and ds.issues == ()
    np.testing.assert_array_equal(ds.extra["temp_c"], [np.nan, 21.5, np.nan])
    assert ds.extra["note"].tolist() == ["", "", "ok, fine"]
    np.testing.assert_array_equal(ds.L_mm, [1, 3, 5])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"q": [1, 2, 3, 4, 5]}, "q: expected 6 joint angles, got 5"),
        ({"L": float("nan")}, "L must be a finite number, got nan"),
        ({"D": "x"}, "D must be a finite number, got 'x'"),
        ({"plane": ""}, "plane: label must not be empty"),
        ({"plane": "P\n1"}, "plane must not contain line breaks"),
        ({"source": "a\rb"}, "source must not contain line breaks"),
        ({"timestamp": float("inf")}, "timestamp must be a finite number, got inf"),
        (
            {"bad-col": 1},
            "invalid sample column name 'bad-col': use letters, digits and '_', not starting with a digit",
        ),
        ({"L_extra": 1, "pose_id": "a\nb"}, "pose_id must not contain line breaks"),
    ],
)
def test_append_validation(session: store.Session, kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"q": q_of(0), "L": 1.0, "D": 2.0, "plane": "P1"}
    args.update(kwargs)
    with pytest.raises(ValueError) as exc:
        store.append_sample(session, **args)  # type: ignore[arg-type]
    assert str(exc.value) == message
    assert store.sample_count(session) == 0


def test_bad_lines_are_reported_not_fatal(session: store.Session) -> None:
    for i in range(3):
        store.append_sample(session, q_of(i), 1000.0 + i, 0.0, "P1", timestamp=10.0 + i)
    with open(session.samples_path, "a") as fh:
        fh.write("1,2,3\n")  # wrong field count
        fh.write("a,b,c,d,e,f,g,h,P1,1,,\n")  # not numbers
        fh.write('"unbalanced,1,2,3,4,5,6,7,P1,1,,\n')
    store.append_sample(session, q_of(9), 2000.0, 0.0, "P2", timestamp=99.0)
    ds = store.samples_dataset(session)
    assert len(ds) == 4
    np.testing.assert_array_equal(ds.row, [1, 2, 3, 7])
    np.testing.assert_array_equal(ds.L_mm, [1000.0, 1001.0, 1002.0, 2000.0])
    by_row = {i.row: i for i in ds.issues}
    assert by_row[4].message == "expected 12 fields, found 3: row ignored" and by_row[4].excluded
    assert by_row[5].column == "q1" and by_row[5].message == "not a finite number: 'a'"
    assert 6 in by_row
    entry = store.list_sessions(session.path.parents[1])[0]
    assert entry["error"] is None and entry["n_samples"] == 7


# ----------------------------------------------------------------------------------- crash, resume, concurrency


def test_kill9_mid_capture_then_resume(root: Path, session: store.Session, tmp_path: Path) -> None:
    writer = _script(tmp_path, "writer.py", WRITER)
    proc = _spawn(writer, str(root), "s1", "slow", "500")
    acked = [int(_read_line(proc)) for _ in range(25)]  # each printed index was fsynced before printing
    _kill9(proc)
    assert acked == list(range(25))
    ds = store.samples_dataset(session)
    n = len(ds)
    assert n >= 25
    assert all("incomplete last line" in i.message for i in ds.issues)
    _check_rows(ds, n)
    # resume: ask what is done, capture the rest, never duplicate
    info = store.resume_session("s1", root)
    assert info.n_samples == n and info.pose_ids == {f"pose{i:04d}" for i in range(n)}
    assert info.status == "capturing"
    todo = [i for i in range(60) if f"pose{i:04d}" not in info.pose_ids]
    for i in todo:
        store.append_sample(
            session,
            q_of(i),
            1000.0 + i,
            i / 100.0,
            "P1" if i % 2 else "P2",
            timestamp=1.7e9 + i,
            source="sim",
            pose_id=f"pose{i:04d}",
        )
    for i in range(60):  # replaying the whole pose list again writes nothing
        assert store.append_sample(session, q_of(i), 0, 0, "P1", pose_id=f"pose{i:04d}") == i
    final = store.samples_dataset(session)
    _check_rows(final, 60)
    assert final.issues == ()


def test_torn_last_line_detected_reported_and_repaired(root: Path, session: store.Session, tmp_path: Path) -> None:
    writer = _script(tmp_path, "writer.py", WRITER)
    proc = _spawn(writer, str(root), "s1", "torn", "12")
    lines = [_read_line(proc) for _ in range(13)]
    assert lines[-1] == "torn"
    _kill9(proc)
    # readers: the torn line is reported and ignored, nothing crashes
    ds = store.samples_dataset(session)
    _check_rows(ds, 12)
    assert len(ds.issues) == 1
    issue = ds.issues[0]
    assert issue.row == 13 and issue.excluded
    assert issue.message == "incomplete last line (10 bytes; a write in progress or torn by a crash): ignored"
    entry = store.list_sessions(root)[0]
    assert entry["n_samples"] == 12 and entry["error"] is None
    assert store.done_pose_ids(session) == {f"pose{i:04d}" for i in range(12)}
    # resume repairs: the fragment is cut off (kept aside), appends continue on a fresh line
    with pytest.warns(SessionWarning, match="torn last line"):
        info = store.resume_session(session)
    assert info.n_samples == 12 and info.repaired is not None and info.repaired.row == 13
    assert "9.5,8.25,7" in session.torn_path.read_text()
    for i in range(12, 20):
        assert (
            store.append_sample(
                session, q_of(i), 1000.0 + i, i / 100.0, "P1", timestamp=1.7e9 + i, pose_id=f"pose{i:04d}"
            )
            == i
        )
    final = store.samples_dataset(session)
    _check_rows(final, 20)
    assert final.issues == ()
    text = session.samples_path.read_text()
    assert text.endswith("\n") and "9.5,8.25,7" not in text


def test_append_repairs_torn_line_without_explicit_resume(session: store.Session) -> None:
    store.append_sample(session, q_of(0), 1000.0, 0.0, "P2", timestamp=1.7e9, pose_id="pose0000")
    with open(session.samples_path, "ab") as fh:
        fh.write(b"1.0,2.0")
    with pytest.warns(SessionWarning):
        assert store.append_sample(session, q_of(1), 1001.0, 0.01, "P1", timestamp=1.7e9 + 1, pose_id="pose0001") == 1
    _check_rows(store.samples_dataset(session), 2)


def test_reader_while_writer_appends(root: Path, session: store.Session, tmp_path: Path) -> None:
    writer = _script(tmp_path, "writer.py", WRITER)
    proc = _spawn(writer, str(root), "s1", "fast", "300")
    seen: list[int] = []
    while proc.poll() is None or not seen:
        ds = store.samples_dataset(session)
        assert all("incomplete last line" in i.message for i in ds.issues)
        _check_rows(ds, len(ds))
        assert not seen or len(ds) >= seen[-1]
        seen.append(len(ds))
        store.list_sessions(root)
    assert proc.wait(timeout=60) == 0
    _check_rows(store.samples_dataset(session), 300)
    assert len(seen) >= 2


def test_two_writers_same_poses_never_duplicate(root: Path, session: store.Session, tmp_path: Path) -> None:
    writer = _script(tmp_path, "writer.py", WRITER)
    procs = [_spawn(writer, str(root), "s1", "fast", "80") for _ in range(2)]
    for p in procs:
        assert p.wait(timeout=60) == 0
    ds = store.samples_dataset(session)
    _check_rows(ds, 80)
    assert ds.issues == ()


def test_threads_share_the_lock(session: store.Session) -> None:
    def work(offset: int) -> None:
        for i in range(40):
            store.append_sample(session, q_of(i), 1.0, 2.0, "P1", pose_id=f"t{offset}-{i}", thread=offset)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ds = store.samples_dataset(session)
    assert len(ds) == 120 and ds.issues == ()
    assert sorted(ds.extra["pose_id"].tolist()) == sorted(f"t{k}-{i}" for k in range(3) for i in range(40))


def test_lock_held_by_other_process_times_out(root: Path, session: store.Session, tmp_path: Path) -> None:
    holder = _spawn(_script(tmp_path, "hold.py", LOCK_HOLDER), str(root), "s1")
    try:
        assert _read_line(holder) == "locked"
        with pytest.raises(TimeoutError) as exc:
            with store.session_lock(session, timeout=0.2):
                pass
        assert str(exc.value) == "session 's1' is locked by another writer (waited 0.2 s)"
    finally:
        _kill9(holder)
    with store.session_lock(session, timeout=5.0):  # released when the holder died
        with store.session_lock(session):  # re-entrant
            pass


# --------------------------------------------------------------------------------------------------- JSON


def test_atomic_json_failure_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "x.json"
    store.atomic_write_json(target, {"v": 1})

    def boom(src: object, dst: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        store.atomic_write_json(target, {"v": 2})
    monkeypatch.undo()
    assert json.loads(target.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_atomic_json_readers_never_see_partial_file(tmp_path: Path) -> None:
    target = tmp_path / "big.json"
    proc = _spawn(_script(tmp_path, "jw.py", JSON_WRITER), str(target))
    try:
        assert _read_line(proc) == "started"
        values = set()
        for _ in range(300):
            obj = store.read_json(target)  # would raise on a half-written file
            assert len(obj["payload"]) == 20000 + 7 * (obj["i"] % 3)
            values.add(obj["i"])
        assert len(values) > 1
    finally:
        _kill9(proc)
    obj = store.read_json(target)
    assert obj["payload"] == [obj["i"]] * (20000 + 7 * (obj["i"] % 3))


def test_jsonable_conversions() -> None:
    out = store.jsonable(
        {
            "a": np.float64(1.5),
            "b": np.arange(3),
            "c": (1, float("nan")),
            4: np.bool_(True),
            "p": Path("/x"),
            "inf": np.inf,
        }
    )
    assert out == {"a": 1.5, "b": [0, 1, 2], "c": [1, None], "4": True, "p": "/x", "inf": None}
    with pytest.raises(TypeError, match="cannot store a object in JSON"):
        store.jsonable(object())


def test_results_and_selection_roundtrip(session: store.Session) -> None:
    result = {
        "dh": PRESETS["UR5"].to_dict()["dh"],
        "metrics": {"test": {"rmse_mm": np.float64(0.25)}},
        "residuals": {"before": np.array([1.0, np.nan])},
        "unknown_key": {"kept": True},
    }
    path = store.save_result(session, "lm.v1", result)
    assert path == session.results_dir / "lm.v1.json"
    back = store.load_result(session, "lm.v1")
    assert back["metrics"]["test"]["rmse_mm"] == 0.25 and back["residuals"]["before"] == [1.0, None]
    assert back["unknown_key"] == {"kept": True} and back["dh"] == result["dh"]
    time.sleep(0.01)
    store.save_result(session, "admm", {"method": "admm"})
    assert store.list_runs(session) == ["lm.v1", "admm"]
    assert store.load_selection(session) is None
    store.save_selection(session, {"indices": np.array([3, 1]), "k": [1, 2], "values": [0.5, 0.75]})
    assert store.load_selection(session) == {"indices": [3, 1], "k": [1, 2], "values": [0.5, 0.75]}
    with pytest.raises(ValueError, match="expected a dict"):
        store.save_result(session, "x", [1, 2])  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------- listing, corruption


def test_listing_reports_corrupt_sessions(root: Path, session: store.Session) -> None:
    store.append_sample(session, q_of(0), 1.0, 2.0, "P1")
    base = store.sessions_dir(root)
    good2 = store.create_session(root, session_id="s2")
    cases = {
        "c-garbage": b"{not json",
        "c-partial": json.dumps(store.read_manifest(good2)).encode()[:40],
        "c-list": b"[1, 2]",
        "c-status": None,
        "c-binary": b"\xff\xfe\x00",
    }
    for name, content in cases.items():
        s = store.create_session(root, session_id=name)
        if content is None:
            m = store.read_manifest(s)
            m["status"] = "exploded"
            s.manifest_path.write_text(json.dumps(m))
        else:
            s.manifest_path.write_bytes(content)
    (base / "c-missing").mkdir()
    (base / "bad name").mkdir()
    (base / ".s9.abc.creating").mkdir()  # a creation interrupted by a crash: invisible
    entries = {e["id"]: e for e in store.list_sessions(root)}
    assert set(entries) == {"s1", "s2", *cases, "c-missing", "bad name"}
    assert entries["s1"]["error"] is None and entries["s1"]["n_samples"] == 1 and entries["s1"]["status"] == "capturing"
    assert entries["s2"]["error"] is None and entries["s2"]["robot"] is None
    assert entries["c-garbage"]["error"].startswith("manifest.json: not valid JSON (line 1, column 2:")
    assert entries["c-partial"]["error"].startswith("manifest.json: not valid JSON")
    assert entries["c-list"]["error"] == "manifest.json: expected a JSON object"
    assert entries["c-status"]["error"].startswith("manifest.json: unknown status 'exploded'")
    assert entries["c-binary"]["error"].startswith("manifest.json: not UTF-8 text")
    assert entries["c-missing"]["error"] == "session 'c-missing': manifest.json missing"
    assert entries["bad name"]["error"].startswith("invalid session id 'bad name'")
    for name in ("c-garbage", "c-list"):
        with pytest.raises(ValueError):
            store.open_session(name, root)
        opened = store.open_session(name, root, check=False)  # recovery path: samples stay readable
        assert len(store.samples_dataset(opened)) == 0


def test_manifest_id_mismatch(root: Path, session: store.Session) -> None:
    m = store.read_manifest(session)
    m["id"] = "other"
    session.manifest_path.write_text(json.dumps(m))
    with pytest.raises(ValueError) as exc:
        store.open_session("s1", root)
    assert str(exc.value) == "manifest.json: id 'other' does not match the folder name 's1'"


def test_list_missing_root_is_empty(tmp_path: Path) -> None:
    assert store.list_sessions(tmp_path / "nowhere") == []


# ---------------------------------------------------------------------------------------------------- export


def test_export_zip_contents(session: store.Session, tmp_path: Path) -> None:
    store.append_sample(session, q_of(0), 1.0, 2.0, "P1")
    store.save_result(session, "lm", {"method": "lm"})
    store.save_selection(session, {"indices": [0]})
    session.recording_path.write_bytes(b"RRD-bytes")
    with store.session_lock(session):
        pass  # make sure .lock exists
    first = store.export_zip(session)
    assert first.parent == session.exports_dir and first.name.startswith("s1-") and first.suffix == ".zip"
    out = store.export_zip(session, tmp_path / "out" / "s1.zip")
    with zipfile.ZipFile(out) as zf:
        names = sorted(zf.namelist())
        assert names == [
            "s1/manifest.json",
            "s1/recording.rrd",
            "s1/results/lm.json",
            "s1/samples.csv",
            "s1/selection.json",
        ]
        assert zf.read("s1/samples.csv") == session.samples_path.read_bytes()
        assert json.loads(zf.read("s1/manifest.json")) == store.read_manifest(session)
        assert zf.read("s1/recording.rrd") == b"RRD-bytes"
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]


# --------------------------------------------------------------------------------------------------------- CLI


def test_cli_list_show_export(
    root: Path, session: store.Session, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for i in range(4):
        store.append_sample(session, q_of(i), 1.0 + i, 2.0, "P1" if i < 3 else "P2")
    store.save_result(session, "lm", {"method": "lm", "iterations": 7, "metrics": {"test": {"rmse_mm": 0.125}}})
    (store.sessions_dir(root) / "broken").mkdir()
    assert cli.main(["--data-dir", str(root), "list"]) == 0
    out = capsys.readouterr().out
    assert "s1" in out and "calibrated" in out and "broken" in out and "manifest.json missing" in out
    assert cli.main(["--data-dir", str(root), "list", "--json"]) == 0
    entries = json.loads(capsys.readouterr().out)
    assert {e["id"]: e["n_samples"] for e in entries} == {"broken": 0, "s1": 4}
    assert cli.main(["--data-dir", str(root), "show", "s1"]) == 0
    out = capsys.readouterr().out
    assert "samples   4 (P1: 3, P2: 1)" in out and "lm: lm, 7 iterations, test RMSE 0.1250 mm" in out
    assert cli.main(["--data-dir", str(root), "show", "s1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"]["n"] == 4
    zpath = tmp_path / "e.zip"
    assert cli.main(["--data-dir", str(root), "export", "s1", "--out", str(zpath)]) == 0
    assert capsys.readouterr().out.strip() == str(zpath.resolve())
    assert "s1/samples.csv" in zipfile.ZipFile(zpath).namelist()
    assert cli.main(["--data-dir", str(root), "show", "../s1"]) == 2
    assert capsys.readouterr().err.strip() == f"error: invalid session id '../s1': {ID_MESSAGE}"
    assert cli.main(["--data-dir", str(root), "show", "nope"]) == 2
    assert "no session 'nope'" in capsys.readouterr().err


def test_cli_hooks_into_a_parent_parser(root: Path, session: store.Session, capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="robocal")
    sub = parser.add_subparsers(dest="command")
    cli.add_subparsers(sub)
    args = parser.parse_args(["sessions", "--data-dir", str(root), "list"])
    assert args.command == "sessions" and args.func is cli.run
    assert args.func(args) == 0
    assert "s1" in capsys.readouterr().out
    args = parser.parse_args(["sessions", "view", "s1", "--port", "1234"])
    assert args.sessions_cmd == "view" and args.port == 1234 and args.id == "s1"


def test_append_samples_batch(session: store.Session) -> None:
    n = 10
    q = np.array([q_of(i) for i in range(n)])
    pids = [f"pose{i:04d}" for i in range(n)]
    idx = store.append_samples(
        session,
        q[:6],
        1000.0 + np.arange(6),
        np.arange(6) / 100.0,
        ["P1" if i % 2 else "P2" for i in range(6)],
        timestamp=1.7e9 + np.arange(6),
        source="import",
        pose_id=pids[:6],
        batch=7,
    )
    np.testing.assert_array_equal(idx, np.arange(6))
    # overlapping batch: known pose_ids and in-batch repeats are skipped and get the existing index
    idx = store.append_samples(
        session,
        q[[4, 5, 6, 7, 7, 8, 9]],
        1000.0 + np.array([4, 5, 6, 7, 7, 8, 9]),
        np.array([4, 5, 6, 7, 7, 8, 9]) / 100.0,
        ["P2", "P1", "P2", "P1", "P1", "P2", "P1"],
        timestamp=1.7e9 + np.array([4, 5, 6, 7, 7, 8, 9]),
        pose_id=[pids[i] for i in (4, 5, 6, 7, 7, 8, 9)],
    )
    np.testing.assert_array_equal(idx, [4, 5, 6, 7, 7, 8, 9])
    ds = store.samples_dataset(session)
    _check_rows(ds, n)
    np.testing.assert_array_equal(ds.extra["batch"], [7.0] * 6 + [np.nan] * 4)
    with pytest.raises(ValueError) as exc:
        store.append_samples(session, q[:2], [1.0, 2.0], [1.0, float("nan")], "P1")
    assert str(exc.value) == "D must be a finite number, got nan"
    with pytest.raises(ValueError) as exc:
        store.append_samples(session, q[:2], [1.0], [1.0, 2.0], "P1")
    assert str(exc.value) == "L: expected 2 values, got 1"
    assert store.sample_count(session) == n  # nothing written by the failed batches
