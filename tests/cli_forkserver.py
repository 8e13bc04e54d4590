"""Fork server for the tests' one-shot CLI runs (tests/procutil.py: run_module, start_module).

``python -m app.cli ...`` spends most of a short command importing numpy, scipy and pandas (about 0.8 s of CPU
each time, ~100 runs in the suite). This process imports those third-party libraries once, then for each request
forks a child that is set up as ``python -m MODULE ARGS`` would be: its own working directory, environment,
``sys.argv`` and ``sys.path[0]``, stdin from /dev/null, stdout and stderr to files, the module run as
``__main__`` (runpy), and the normal interpreter exit (exit status, atexit, flushed streams). The project's own
modules are imported afresh in each child (none is imported here), so what they read from the environment at
import is the request's. Requests and answers are JSON lines on stdin / stdout.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import sys
import tempfile

PRELOAD = ("numpy", "scipy.linalg", "scipy.optimize", "pandas", "openpyxl")  # third-party only, no threads of note


def _child(req: dict) -> None:
    """In the forked child: become ``python -m module argv...`` and exit with its status (never returns)."""
    import runpy

    if req.get("setsid"):
        os.setsid()  # as Popen(start_new_session=True)
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    fds = [os.open(os.devnull, os.O_RDONLY), os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600),
           os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)]
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
        os.close(fd)
    sys.path[0] = os.getcwd()  # as `python -m` sets it
    sys.argv = [req["module"], *req["argv"]]
    runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
    raise SystemExit(0)  # fell off the end of the module


def main() -> None:
    for name in PRELOAD:
        __import__(name)
    # Everything imported so far is kept out of the cyclic GC: a child's collections (and the one at interpreter
    # exit) then never touch these objects, so their pages are not copied on write in each child: without this a
    # child's normal exit took ~0.25 s (0.08 s with it), which every CLI run of the suite paid.
    gc.collect()
    gc.freeze()
    # The project's modules are compiled once for all children, into a private cache outside the work tree: with
    # PYTHONDONTWRITEBYTECODE set (as on the agents' machines) each child compiled every module it imported.
    server, pyc = os.getpid(), tempfile.mkdtemp(prefix="robocal-cli-pyc-")
    sys.dont_write_bytecode, sys.pycache_prefix = False, pyc
    try:
        serve(sys.stdin, sys.stdout)
    finally:
        if os.getpid() == server:  # a child's SystemExit passes through here too
            shutil.rmtree(pyc, ignore_errors=True)


def serve(proto_in, proto_out) -> None:  # type: ignore[no-untyped-def]
    """Fork a child per request line until stdin closes. A request with ``"wait": false`` is answered with the pid
    only (the child runs on while other requests are served: concurrent runs); ``{"wait_pid": pid}`` waits for
    such a child and answers its exit status."""
    for line in proto_in:
        req = json.loads(line)
        if "wait_pid" in req:
            pid = int(req["wait_pid"])
        else:
            proto_out.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                _child(req)  # SystemExit (or an uncaught exception) ends the child like any interpreter
            proto_out.write(json.dumps({"pid": pid}) + "\n")
            proto_out.flush()
            if not req.get("wait", True):
                continue
        _, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)  # -N when killed by signal N, as subprocess reports it
        proto_out.write(json.dumps({"returncode": code}) + "\n")
        proto_out.flush()


if __name__ == "__main__":
    main()
