"""DNS rebinding (issue 14 item 8): the app's websocket refuses a Host that is not this machine's.

A page on attacker.example whose DNS is re-pointed at 127.0.0.1 reaches the local server with Host = Origin =
attacker.example; Streamlit's same-origin check alone accepts that (HTTP 101). ``server.allowedHosts`` (set by
app/launch.py and .streamlit/config.toml) makes the handshake fail with 403 instead.
"""

from __future__ import annotations

import base64
import os
import socket
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest
from procutil import stop_group, wait_healthy

from app.launch import ALLOWED_HOSTS, streamlit_argv

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def handshake(port: int, host: str) -> str:
    """Status line of a websocket upgrade of /_stcore/stream sent to 127.0.0.1 with the given Host (= Origin)."""
    key = base64.b64encode(os.urandom(16)).decode()
    req = (f"GET /_stcore/stream HTTP/1.1\r\nHost: {host}\r\nOrigin: http://{host}\r\nUpgrade: websocket\r\n"
           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
        s.sendall(req.encode())
        return s.recv(4096).decode("latin-1").split("\r\n")[0]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    data = tmp_path_factory.mktemp("robocal-data")
    port = free_port()
    env = dict(os.environ, ROBOCAL_DATA=str(data))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROBOCAL_ALLOWED_HOSTS", "workbench.example, lab-pc")
        argv = streamlit_argv(["--server.port", str(port)])
    log = data / "server.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_healthy(f"http://127.0.0.1:{port}/_stcore/health", proc, log)
        yield port
    finally:
        stop_group(proc)


@pytest.mark.parametrize("host", ["127.0.0.1:{port}", "localhost:{port}", "[::1]:{port}", "workbench.example:{port}",
                                  "LAB-PC:{port}"])
def test_local_and_configured_hosts_are_accepted(server: int, host: str) -> None:
    assert handshake(server, host.format(port=server)).startswith("HTTP/1.1 101")


@pytest.mark.parametrize("host", ["attacker.example:{port}", "attacker.example", "localhost.attacker.example:{port}",
                                  "127.0.0.1.nip.io:{port}", "localhost@attacker.example:{port}"])
def test_foreign_host_is_refused(server: int, host: str) -> None:
    assert handshake(server, host.format(port=server)).startswith("HTTP/1.1 403")


def test_allowed_hosts_are_in_the_config_and_the_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = tomllib.loads((REPO / ".streamlit" / "config.toml").read_text(encoding="utf-8"))
    assert cfg["server"]["allowedHosts"] == list(ALLOWED_HOSTS)
    monkeypatch.setenv("ROBOCAL_ALLOWED_HOSTS", "a.example,,b.example ")
    argv = streamlit_argv(["--server.port", "9999"])
    given = [argv[i + 1] for i, a in enumerate(argv) if a == "--server.allowedHosts"]
    assert given == [*ALLOWED_HOSTS, "a.example", "b.example"]
    argv = streamlit_argv(["--server.allowedHosts", "*"])  # an explicit flag wins
    assert argv.count("--server.allowedHosts") == 1 and argv[-1] == "*"
    assert sys.executable == argv[0]
