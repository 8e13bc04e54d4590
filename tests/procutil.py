"""Shared helpers of the tests that start servers and subprocesses: wait for a condition, for a health URL, stop a
process group (SIGTERM, then SIGKILL), and run a CLI module once (run_module, through a fork server)."""

from __future__ import annotations

import atexit
import json
import os
import select
import shutil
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

    def _request(self, req: dict[str, object]) -> subprocess.Popen[bytes]:
        proc = self._start()
        assert proc.stdin is not None
        proc.stdin.write(json.dumps(req).encode() + b"\n")
        return proc

    def start(self, module: str, args: list[str], cwd: Path, env: dict[str, str], tmp: Path, wait: bool,
              setsid: bool = False) -> int:
        """Fork ``python -m module args`` (stdout, stderr to files in ``tmp``); its pid."""
        proc = self._request({"module": module, "argv": args, "cwd": str(cwd), "env": env, "setsid": setsid,
                              "stdout": str(tmp / "stdout"), "stderr": str(tmp / "stderr"), "wait": wait})
        return self._answer(proc, 30.0)["pid"]

    def wait(self, pid: int, cmd: list[str], timeout: float, started: bool) -> int:
        """The exit status of child ``pid`` (a started one is asked for first); SIGKILL and TimeoutExpired after
        ``timeout`` s."""
        proc = self._request({"wait_pid": pid}) if started else self._start()
        try:
            return self._answer(proc, timeout)["returncode"]
        except TimeoutError:
            os.kill(pid, signal.SIGKILL)
            self._answer(proc, 30.0)
            raise subprocess.TimeoutExpired(cmd, timeout) from None

    def run(self, module: str, args: list[str], cwd: Path, env: dict[str, str], timeout: float, tmp: Path,
            ) -> tuple[int, str, str]:
        pid = self.start(module, args, cwd, env, tmp, wait=True)
        code = self.wait(pid, [module, *args], timeout, started=False)
        return code, _read(tmp / "stdout"), _read(tmp / "stderr")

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


def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8", errors="replace")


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


class StartedModule:
    """A CLI run started with :func:`start_module`, running beside the test, used like a ``subprocess.Popen``:
    ``pid``, ``returncode`` (None while it runs), ``send_signal``, ``kill``, ``wait`` and ``communicate``."""

    def __init__(self, module: str, args: tuple[str, ...], pid: int, tmp: Path) -> None:
        self.args, self.pid, self._tmp = [sys.executable, "-m", module, *args], pid, tmp
        self.returncode: int | None = None
        self._out = ("", "")

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the run (SIGKILL and TimeoutExpired after ``timeout`` s, default 300); its exit status."""
        if self.returncode is None:
            try:
                self.returncode = _FORK_SERVER.wait(self.pid, self.args, 300.0 if timeout is None else timeout,
                                                    started=True)
            except subprocess.TimeoutExpired:
                self.returncode = -signal.SIGKILL
                raise
            finally:
                if self.returncode is not None:
                    self._out = (_read(self._tmp / "stdout"), _read(self._tmp / "stderr"))
                    shutil.rmtree(self._tmp, ignore_errors=True)
        return self.returncode

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        """Wait as ``wait`` does; (stdout, stderr)."""
        self.wait(timeout)
        return self._out


def start_module(module: str, *args: str, cwd: Path, env: dict[str, str] | None = None,
                 start_new_session: bool = False) -> StartedModule:
    """``subprocess.Popen([sys.executable, "-m", module, *args])`` through the fork server (see run_module): the
    run goes on while the test does other things (other runs included: several started runs race for real).
    ``start_new_session``: the child calls setsid() (its pid is then its process group, for killpg)."""
    tmp = Path(tempfile.mkdtemp(prefix="robocal-cli-"))
    pid = _FORK_SERVER.start(module, list(args), Path(cwd), dict(os.environ if env is None else env), tmp, wait=False,
                             setsid=start_new_session)
    return StartedModule(module, args, pid, tmp)
