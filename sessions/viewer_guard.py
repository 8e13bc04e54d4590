"""Run a command (the Rerun web viewer) as a child that never outlives the process that started this guard.

``python viewer_guard.py PARENT_PID -- CMD ARGS…`` starts CMD, passes its exit code through, and ends it
(SIGTERM, then SIGKILL after 5 s) when the guard gets SIGTERM/SIGINT/SIGHUP or when PARENT_PID is gone (the
guard is re-parented: checked every 0.2 s) — so killing the app with ``kill -9`` does not leave a viewer
serving. On Linux the child also gets ``PR_SET_PDEATHSIG`` (SIGTERM when the guard itself dies), set in the
guard's main thread, which lives as long as the guard.

Run by file path (``sessions.viewer``), not ``-m``: it imports only the standard library, so it starts fast.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from types import FrameType

POLL_S = 0.2
KILL_AFTER_S = 5.0
_PR_SET_PDEATHSIG = 1


def _pdeathsig() -> Callable[[], None] | None:
    """A preexec function that asks Linux to SIGTERM the child when its parent dies; None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
    except (OSError, AttributeError):
        return None

    def preexec() -> None:
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)

    return preexec


def _stop(child: subprocess.Popen[bytes]) -> int:
    if child.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            child.terminate()
        try:
            return child.wait(timeout=KILL_AFTER_S)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                child.kill()
    return child.wait()


def main(argv: Sequence[str]) -> int:
    """Guard ``argv = [PARENT_PID, "--", CMD, ARGS…]``; returns CMD's exit code (143 when stopped)."""
    if len(argv) < 3 or argv[1] != "--" or not argv[0].isdigit():
        print("usage: viewer_guard.py PARENT_PID -- CMD [ARGS...]", file=sys.stderr)
        return 2
    parent = int(argv[0])
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)
    try:
        child = subprocess.Popen(list(argv[2:]), stdin=subprocess.DEVNULL, preexec_fn=_pdeathsig())  # noqa: PLW1509
    except OSError as exc:
        print(f"viewer_guard: cannot start {argv[2]}: {exc}", file=sys.stderr)
        return 127
    while True:
        rc = child.poll()
        if rc is not None:
            return rc if rc >= 0 else 128 - rc
        if stop or os.getppid() != parent:
            _stop(child)
            return 143
        time.sleep(POLL_S)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
