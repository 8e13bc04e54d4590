"""Fixtures for the browser tests: the wizard on a free 127.0.0.1 port with a temporary ROBOCAL_DATA, and Debian's
Chromium driven by Playwright (no browser download). Everything has a bounded timeout; the server is killed at
the end (its process group, which only this fixture started)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]
READY_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _healthy(url: str) -> bool:
    try:
        with urllib.request.urlopen(url + "/_stcore/health", timeout=1.0) as r:
            return r.status == 200
    except OSError:
        return False


class Server:
    def __init__(self, url: str, data: Path, proc: subprocess.Popen[bytes], ready_s: float, log: Path) -> None:
        self.url, self.data, self.proc, self.ready_s, self.log = url, data, proc, ready_s, log


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``python -m app.launch`` (demo session + streamlit) on a free port; ``ready_s`` = launch → health ok."""
    data = tmp_path_factory.mktemp("robocal-data")
    log = data / "server.log"
    port = free_port()
    env = dict(os.environ, ROBOCAL_DATA=str(data), PYTHONUNBUFFERED="1")
    t0 = time.perf_counter()
    with open(log, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "app.launch", "--server.port", str(port)], cwd=REPO, env=env,
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not _healthy(url):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"streamlit did not become healthy: {log.read_text(errors='replace')[-2000:]}")
            time.sleep(0.1)
        ready = time.perf_counter() - t0
        yield Server(url, data, proc, ready, log)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not installed (make browser)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, timeout=60_000)
        try:
            yield b
        finally:
            b.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()  # type: ignore[attr-defined]
    if rep.when == "call":
        item.stash[FAILED] = rep.failed


FAILED = pytest.StashKey[bool]()


@pytest.fixture()
def page(browser: object, server: Server, request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[object]:
    """A fresh browser context per test; on failure a screenshot and the server log tail are kept in tmp_path."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)  # type: ignore[attr-defined]
    pg = ctx.new_page()
    pg.set_default_timeout(60_000)
    try:
        yield pg
    finally:
        if request.node.stash.get(FAILED, False):
            shot = tmp_path / "failure.png"
            try:
                pg.screenshot(path=str(shot), full_page=True)
                print(f"\n[e2e] failure screenshot: {shot}\n[e2e] server log tail:\n"
                      + server.log.read_text(errors="replace")[-3000:])
            except Exception as exc:  # noqa: BLE001 - diagnostics only
                print(f"[e2e] no failure screenshot: {exc}")
        ctx.close()
