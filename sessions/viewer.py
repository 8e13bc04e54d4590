"""Start the Rerun web viewer (the ``rerun`` binary shipped with rerun-sdk), bound to 127.0.0.1 by default.

``start_viewer(source)`` serves an ``.rrd`` file (or connects to a live ``rerun+http://…/proxy`` URL) and
returns the child process and the URL to open in a browser. Everything is served locally; no network.

Where it listens (read when a viewer starts):

* ``ROBOCAL_VIEWER_BIND`` — the address it binds (default ``127.0.0.1``). The Docker image sets ``0.0.0.0``:
  inside a container 127.0.0.1 is unreachable from the host, and ``docker run -p 127.0.0.1:P:P`` keeps the
  published port local to the host.
* ``ROBOCAL_VIEWER_HOST`` — the host name put in the URLs the browser opens (default: the bind address, or
  ``127.0.0.1`` when binding all addresses).
* ``ROBOCAL_VIEWER_PORT``, ``ROBOCAL_VIEWER_GRPC_PORT`` — fixed web-viewer and data ports (default: free
  ones), so that a container can publish them.

The viewer runs under :mod:`sessions.viewer_guard`, so it never outlives the process that started it (not even
after ``kill -9`` of the app).
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

DEFAULT_HOST = "127.0.0.1"
START_TIMEOUT_S = 30.0
BIND_ENV = "ROBOCAL_VIEWER_BIND"
URL_HOST_ENV = "ROBOCAL_VIEWER_HOST"
PORT_ENV = "ROBOCAL_VIEWER_PORT"
GRPC_PORT_ENV = "ROBOCAL_VIEWER_GRPC_PORT"
GUARD = Path(__file__).resolve().with_name("viewer_guard.py")


def viewer_bind() -> str:
    """The address the viewer binds: ``$ROBOCAL_VIEWER_BIND`` (an IP address) or 127.0.0.1."""
    value = os.environ.get(BIND_ENV, "").strip() or DEFAULT_HOST
    try:
        ipaddress.ip_address(value)
    except ValueError:
        raise ValueError(f"{BIND_ENV}={value!r}: not an IP address (e.g. 127.0.0.1, or 0.0.0.0 in a container)") from None
    return value


def url_host(bind: str) -> str:
    """The host for browser URLs: ``$ROBOCAL_VIEWER_HOST``, else ``bind`` (127.0.0.1 for 0.0.0.0 / ::)."""
    env = os.environ.get(URL_HOST_ENV, "").strip()
    if env:
        return env
    return DEFAULT_HOST if ipaddress.ip_address(bind).is_unspecified else bind


def _env_port(name: str) -> int | None:
    value = os.environ.get(name, "").strip()
    if not value:
        return None
    if not value.isdigit() or not 0 < int(value) < 65536:
        raise ValueError(f"{name}={value!r}: not a TCP port number (1-65535)")
    return int(value)


def rerun_executable() -> str:
    """Path of the native ``rerun`` binary: ``$RERUN_CLI_PATH``, the one bundled in the ``rerun_cli`` package,
    or ``rerun`` on PATH. The binary itself, not the Python wrapper, so terminating it stops the server."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env:
        return env
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).resolve().parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found:
        return found
    raise FileNotFoundError("rerun executable not found (install rerun-sdk)")


def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def port_is_free(host: str, port: int) -> bool:
    """True if nothing listens on ``host:port`` and it can be bound now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _drain(stream: object, tail: collections.deque[str]) -> None:
    with contextlib.suppress(Exception):
        for line in stream:  # type: ignore[attr-defined]
            tail.append(line.rstrip("\n"))


def _http_ok(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1.0) as resp:
            return int(resp.status) == 200
    except (urllib.error.URLError, OSError, ValueError):
        return False


def viewer_url(host: str, web_port: int, data_url: str) -> str:
    """``http://host:port/?url=<data_url>`` — what to open in the browser."""
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(data_url, safe='')}"


def stop_viewer(proc: subprocess.Popen[str], timeout: float = 5.0) -> int | None:
    """Terminate a viewer started by :func:`start_viewer` (SIGTERM, then SIGKILL after ``timeout``)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout)
    return proc.returncode


def _launch(
    source: str, host: str, port: int, grpc_port: int | None, timeout: float
) -> tuple[subprocess.Popen[str], str]:
    exe = rerun_executable()
    public = url_host(host)
    cmd = [sys.executable, str(GUARD), str(os.getpid()), "--",
           exe, "--serve-web", "--bind", host, "--web-viewer-port", str(port)]  # fmt: skip
    if grpc_port is not None:
        cmd += ["--port", str(grpc_port)]
        data_url = f"rerun+http://{public}:{grpc_port}/proxy"
    else:
        data_url = source
    cmd.append(source)
    env = dict(os.environ)
    env.setdefault("RUST_LOG", "warn")
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    tail: collections.deque[str] = collections.deque(maxlen=50)
    proc.log_tail = tail  # type: ignore[attr-defined]
    threading.Thread(target=_drain, args=(proc.stdout, tail), daemon=True).start()
    probe = f"http://{DEFAULT_HOST if ipaddress.ip_address(host).is_unspecified else host}:{port}/"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        if _http_ok(probe):
            return proc, viewer_url(public, port, data_url)
        time.sleep(0.1)
    stop_viewer(proc)
    log = "\n".join(tail)
    raise RuntimeError(
        f"rerun web viewer did not start on {host}:{port} within {timeout:g} s (exit code "
        f"{proc.returncode}); its output:\n{log}"
    )


def start_viewer(
    rrd_path: str | Path,
    host: str | None = None,
    port: int | None = None,
    *,
    grpc_port: int | None = None,
    timeout: float = START_TIMEOUT_S,
) -> tuple[subprocess.Popen[str], str]:
    """Start ``rerun --serve-web`` on ``host`` for a recording; return ``(proc, url)`` once it answers HTTP.

    ``rrd_path``: an ``.rrd`` file (served through a gRPC port, ``grpc_port`` or a free one) or a live
    ``rerun+http://…/proxy`` URL (e.g. ``Recorder.live_url``), which the browser connects to directly.
    ``host`` is the bind address (default :func:`viewer_bind`); ``port`` the web-viewer HTTP port (default
    ``$ROBOCAL_VIEWER_PORT``, else a free one, retried once on a port race), ``grpc_port`` likewise. Stop it with
    :func:`stop_viewer` (or ``proc.terminate()``). RuntimeError if it does not answer within ``timeout`` s.
    """
    host = viewer_bind() if host is None else host
    port = _env_port(PORT_ENV) if port is None else port
    grpc_port = _env_port(GRPC_PORT_ENV) if grpc_port is None else grpc_port
    src = str(rrd_path)
    is_url = src.startswith(("rerun://", "rerun+http://", "rerun+https://"))
    if not is_url:
        p = Path(src).expanduser().resolve()
        if not p.is_file():
            raise FileNotFoundError(f"recording not found: {p}")
        src = str(p)
    attempts = 2 if port is None else 1
    for attempt in range(attempts):
        web = port if port is not None else free_port(host)
        grpc = None if is_url else (grpc_port if grpc_port is not None else free_port(host))
        try:
            return _launch(src, host, web, grpc, timeout)
        except RuntimeError:
            if attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")
