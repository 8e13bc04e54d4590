"""``python -m app.launch`` (``make run``): make sure a demo session exists, then run the wizard on 127.0.0.1.

Data root: ``$ROBOCAL_DATA`` if set, else ``$XDG_DATA_HOME/robocal`` or ``~/.local/share/robocal``
(``sessions.store.data_root``). Extra arguments are passed to ``streamlit run``. Port: ``--server.port N`` (``make
run PORT=N``) is used as given (refused with one line when it is busy); without it the first free port from 8501 on
is taken, so a second wizard (or anything else on 8501) does not stop this one. The URL is printed.
No hardware is needed: the capture step offers the simulated rig, and the demo session holds simulated samples.

DNS rebinding: the app's websocket (everything the wizard does goes through it) is accepted only with a ``Host``
header in ``server.allowedHosts``: localhost, 127.0.0.1 and ::1, plus the names in ``$ROBOCAL_ALLOWED_HOSTS``
(comma-separated, e.g. the machine's LAN name when the Docker image is reached from another computer). A web page
whose domain an attacker re-points at 127.0.0.1 sends its own name as Host and is refused (HTTP 403).
"""

from __future__ import annotations

import os
import socket
import sys
from pathlib import Path

from robocal.threads import limit_blas_threads

from .demo import DEMO_ID, demo_ready

REPO = Path(__file__).resolve().parents[1]
MAIN = Path(__file__).resolve().parent / "main.py"
# One BLAS thread per solve: the server also runs the UI threads (and, locally, the browser). Measured on the
# 2-core box with HSR-P + AMPC: 0.9 s single-threaded vs 1.8 s with OpenBLAS's default 2 threads, and 1.8 s vs
# 3.1 s with one busy core; multi-threaded OpenBLAS spinning against the UI made solves in the app 7-10x slower.
# (robocal.threads sets it; main() applies it to the streamlit process it execs.)


# The security-relevant settings of .streamlit/config.toml, also passed as flags so that they hold whatever the
# working directory (an installed package has no .streamlit/ next to it). ``extra`` arguments come later and win.
HARDENED = {
    "server.address": "127.0.0.1",
    "server.headless": "true",
    "server.maxUploadSize": "50",
    "server.enableXsrfProtection": "true",
    "server.fileWatcherType": "none",
    "server.runOnSave": "false",
    "browser.gatherUsageStats": "false",
    "client.showErrorDetails": "type",
}
# Host names the websocket accepts (server.allowedHosts, a list option: one flag per name).
ALLOWED_HOSTS = ("localhost", "127.0.0.1", "::1")


def allowed_hosts() -> list[str]:
    """ALLOWED_HOSTS plus the comma-separated names in ``$ROBOCAL_ALLOWED_HOSTS``."""
    extra = [h.strip() for h in os.environ.get("ROBOCAL_ALLOWED_HOSTS", "").split(",") if h.strip()]
    return list(dict.fromkeys([*ALLOWED_HOSTS, *extra]))


def streamlit_argv(extra: list[str]) -> list[str]:
    """The ``streamlit run`` command line: the hardened settings, then ``extra`` (e.g. ``--server.port 8600``)."""
    argv = [sys.executable, "-m", "streamlit", "run", str(MAIN)]
    given = {a.split("=")[0][2:] for a in extra if a.startswith("--")}
    for key, value in HARDENED.items():
        if key not in given:
            argv += [f"--{key}", value]
    if "server.allowedHosts" not in given:
        for host in allowed_hosts():
            argv += ["--server.allowedHosts", host]
    return argv + extra


DEFAULT_PORT = 8501
PORT_SEARCH = 100  # ports tried from DEFAULT_PORT on


def _flag(extra: list[str], name: str) -> str | None:
    """The value of ``--name V`` or ``--name=V`` in ``extra`` (the last one wins, as in streamlit), else None."""
    value = None
    for i, a in enumerate(extra):
        if a == f"--{name}" and i + 1 < len(extra):
            value = extra[i + 1]
        elif a.startswith(f"--{name}="):
            value = a.split("=", 1)[1]
    return value


def port_is_free(address: str, port: int) -> bool:
    """True when a listening socket can be bound to (address, port) now."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((address, port))
        except OSError:
            return False
    return True


def choose_port(extra: list[str]) -> tuple[list[str], int]:
    """``extra`` with a ``--server.port`` (the given one, else the first free one from 8501) and that port.
    Raises ValueError with the message for the operator when a given port is busy or not a port number."""
    address = _flag(extra, "server.address") or HARDENED["server.address"]
    given = _flag(extra, "server.port")
    if given is not None:
        try:
            port = int(given)
        except ValueError:
            raise ValueError(f"port must be a number, got {given!r}") from None
        if not 1 <= port <= 65535:
            raise ValueError(f"port must be between 1 and 65535, got {port}")
        if not port_is_free(address, port):
            raise ValueError(f"port {port} is busy (another program, or a wizard already running, uses it); "
                             "choose another one, e.g. make run PORT=8600, or leave PORT out to take a free one")
        return extra, port
    for port in range(DEFAULT_PORT, DEFAULT_PORT + PORT_SEARCH):
        if port_is_free(address, port):
            return [*extra, "--server.port", str(port)], port
    raise ValueError(f"no free port between {DEFAULT_PORT} and {DEFAULT_PORT + PORT_SEARCH - 1}; give one: "
                     "make run PORT=…")


def browse_url(extra: list[str], port: int) -> str:
    """The address to open in a browser (a wildcard bind is reached on this machine as 127.0.0.1)."""
    address = _flag(extra, "server.address") or HARDENED["server.address"]
    host = "127.0.0.1" if address in ("0.0.0.0", "", "::") else address
    return f"http://{'[' + host + ']' if ':' in host else host}:{port}"


def main(argv: list[str] | None = None) -> int:
    extra = list(sys.argv[1:] if argv is None else argv)
    try:
        extra, port = choose_port(extra)
    except ValueError as exc:
        print(f"robocal: {exc}", file=sys.stderr, flush=True)
        return 2
    from sessions.store import data_root

    root = data_root()
    try:
        if not demo_ready(root, DEMO_ID):
            from .services import ensure_demo_session

            ensure_demo_session()
        print(f"robocal: data in {root}; demo session {DEMO_ID!r} ready", file=sys.stderr, flush=True)
    except (OSError, ValueError) as exc:  # the wizard still works without the demo
        print(f"robocal: demo session not created ({exc})", file=sys.stderr, flush=True)
    if (REPO / ".streamlit" / "config.toml").exists():
        os.chdir(REPO)  # a source checkout: .streamlit/config.toml is read from the working directory
    limit_blas_threads(1)  # see the note on BLAS threads above; an explicit setting wins
    print(f"robocal: the wizard is starting at {browse_url(extra, port)} (open it in a browser; Ctrl+C stops it)",
          file=sys.stderr, flush=True)
    cmd = streamlit_argv(extra)
    os.execv(cmd[0], cmd)
    return 0  # pragma: no cover - execv does not return


if __name__ == "__main__":
    raise SystemExit(main())
