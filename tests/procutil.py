"""Shared helpers of the tests that start servers and subprocesses: wait for a condition, for a health URL, stop a
process group (SIGTERM, then SIGKILL), and run a CLI module once (run_module, through a fork server)."""

from __future__ import annotations

import atexit
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path


def wait_for(cond: Callable[[], object], timeout: float, what: str) -> None:
    """Poll ``cond`` every 50 ms; AssertionError naming ``what`` after ``timeout`` s."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def wait_healthy(url: str, proc: subprocess.Popen[bytes], log: Path, timeout: float = 90.0) -> None:
    """Wait until ``url`` answers 200; AssertionError with the log's tail if ``proc`` exits or time runs out."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=1) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")[-3000:]
        time.sleep(0.2)


def stop_group(proc: subprocess.Popen[bytes], timeout: float = 15.0) -> None:
    """SIGTERM the process group of ``proc`` (started with ``start_new_session``), SIGKILL if it lingers."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout)


# ------------------------------------------------------------------------- one-shot CLI runs through a fork server
class _ForkServer:
    """tests/cli_forkserver.py, started once per test process (the first run_module call), stopped at exit."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        self.buf = b""

    def _start(self) -> subprocess.Popen[bytes]:
        if self.proc is None or self.proc.poll() is not None:
            self.proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("cli_forkserver.py"))],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0)
            self.buf = b""
            atexit.register(self.stop)
        return self.proc

    def _answer(self, proc: subprocess.Popen[bytes], timeout: float) -> dict[str, int]:
        """The next JSON line from the server (its pipe read unbuffered, so that select sees what is pending)."""
        assert proc.stdout is not None
        fd, deadline = proc.stdout.fileno(), time.monotonic() + timeout
        while b"\n" not in self.buf:
            ready, _, _ = select.select([fd], [], [], max(deadline - time.monotonic(), 0.0))
            chunk = os.read(fd, 65536) if ready else b""
            if not ready:
                raise TimeoutError
            if not chunk:
                raise RuntimeError("the CLI fork server exited")
            self.buf += chunk
        line, _, self.buf = self.buf.partition(b"\n")
        return json.loads(line)  # type: ignore[no-any-return]

    def run(self, module: str, args: list[str], cwd: Path, env: dict[str, str], timeout: float, tmp: Path,
            ) -> tuple[int, str, str]:
        proc = self._start()
        assert proc.stdin is not None
        out, err = tmp / "stdout", tmp / "stderr"
        proc.stdin.write(json.dumps({"module": module, "argv": args, "cwd": str(cwd), "env": env,
                                     "stdout": str(out), "stderr": str(err)}).encode() + b"\n")
        pid = self._answer(proc, 30.0)["pid"]
        try:
            code = self._answer(proc, timeout)["returncode"]
        except TimeoutError:
            os.kill(pid, signal.SIGKILL)
            self._answer(proc, 30.0)
            raise subprocess.TimeoutExpired([module, *args], timeout) from None
        return code, out.read_text(encoding="utf-8", errors="replace"), err.read_text(encoding="utf-8",
                                                                                        errors="replace")

    def stop(self) -> None:
        """End of input: the server removes its bytecode cache and exits (SIGTERM if it does not)."""
        if self.proc is not None and self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                self.proc.wait(timeout=10)


_FORK_SERVER = _ForkServer()


def run_module(module: str, *args: str, cwd: Path, timeout: float = 300.0, env: dict[str, str] | None = None,
               ) -> subprocess.CompletedProcess[str]:
    """``subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True)``, in a process forked
    from a server that has numpy, scipy and pandas imported (tests/cli_forkserver.py): the same separate process,
    exit status, stdout and stderr, without the second of imports."""
    with tempfile.TemporaryDirectory(prefix="robocal-cli-") as tmp:
        code, out, err = _FORK_SERVER.run(module, list(args), Path(cwd), dict(os.environ if env is None else env),
                                          timeout, Path(tmp))
    return subprocess.CompletedProcess([sys.executable, "-m", module, *args], code, out, err)
