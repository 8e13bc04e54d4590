"""``make run`` / ``python -m app.launch``: the port (next free one, or the given one refused with one line when
busy), the printed URL; the Makefile's run and install targets (issue 13.11)."""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from app import launch

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def busy_8501() -> Iterator[int]:
    """Something listening on the first port the wizard would take (skipped if that port is taken already)."""
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", launch.DEFAULT_PORT))
    except OSError:
        s.close()
        pytest.skip(f"port {launch.DEFAULT_PORT} is in use on this machine")
    s.listen(1)
    try:
        yield launch.DEFAULT_PORT
    finally:
        s.close()


def test_busy_default_port_takes_the_next_free_one(busy_8501: int) -> None:
    """Issue 13.12: `make run` exited with "Port 8501 is not available" when that port was busy."""
    extra, port = launch.choose_port([])
    assert port > busy_8501 and extra == ["--server.port", str(port)] and launch.port_is_free("127.0.0.1", port)
    assert launch.browse_url(extra, port) == f"http://127.0.0.1:{port}"


def test_given_port_is_used_as_is_and_refused_when_busy(busy_8501: int, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    assert launch.choose_port(["--server.port", str(free)]) == (["--server.port", str(free)], free)
    assert launch.choose_port([f"--server.port={free}"])[1] == free
    with pytest.raises(ValueError, match=rf"^port {busy_8501} is busy .* make run PORT=8600"):
        launch.choose_port(["--server.port", str(busy_8501)])
    with pytest.raises(ValueError, match=r"^port must be a number, got 'x'$"):
        launch.choose_port(["--server.port", "x"])
    assert launch.main(["--server.port", str(busy_8501)]) == 2  # one line, no traceback, nothing started
    err = capsys.readouterr().err
    assert err.startswith(f"robocal: port {busy_8501} is busy") and err.count("\n") == 1


def test_docker_address_prints_a_local_url() -> None:
    assert launch.browse_url(["--server.address", "0.0.0.0"], 8501) == "http://127.0.0.1:8501"


def _make_n(*args: str) -> str:
    out = subprocess.run(["make", "-n", "-B", *args], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_make_run_installs_only_the_app_and_passes_the_port() -> None:
    run = _make_n("run", "PORT=8600")
    assert "-m app.launch --server.port 8600" in run
    assert "pip install -q -e ." in run and "[test]" not in run  # the app's dependencies only
    assert "--server.port" not in _make_n("run").split("app.launch", 1)[1].splitlines()[0]
    test = _make_n("test")
    assert "pip install -q -e '.[test]'" in test and "ruff check" in test and "mypy robocal" in test
    assert "pytest" in test and "chromium" in test
    assert "docs/screenshots" not in test and "ROBOCAL_SCREENSHOTS" in _make_n("screenshots")
