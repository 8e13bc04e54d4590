"""The Dockerfile without a Docker engine: its instructions, the .dockerignore, and (slow) the same install steps in a
fresh venv from a copy of the build context, then the image's CMD and HEALTHCHECK against the running app."""

from __future__ import annotations

import fnmatch
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from procutil import stop_group, wait_healthy

REPO = Path(__file__).resolve().parents[1]


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined, comments dropped."""
    out: list[tuple[str, str]] = []
    buf = ""
    for raw in (REPO / "Dockerfile").read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        buf += line
        word, _, rest = buf.partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    return out


def ignored(rel: str, patterns: list[str]) -> bool:
    parts = Path(rel).parts
    for pat in patterns:
        pat = pat.rstrip("/")
        if pat.startswith("**/"):
            if any(fnmatch.fnmatch(p, pat[3:]) for p in parts):
                return True
        elif fnmatch.fnmatch(rel, pat) or fnmatch.fnmatch(parts[0], pat):
            return True
    return False


def dockerignore() -> list[str]:
    lines = (REPO / ".dockerignore").read_text(encoding="utf-8").splitlines()
    return [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]


def copies() -> list[tuple[str, str]]:
    """(source, destination) per COPY source; with several sources the destination is a folder."""
    out = []
    for ins, args in instructions():
        if ins == "COPY":
            *srcs, dest = args.split()
            for src in srcs:
                out.append((src, dest if len(srcs) == 1 and not dest.endswith("/") else f"{dest.rstrip('/')}/{src}"))
    return out


def test_dockerfile_instructions() -> None:
    ins = instructions()
    kinds = [k for k, _ in ins]
    frm = [a for k, a in ins if k == "FROM"]
    assert len(frm) == 1 and frm[0].startswith("python:3.11") and frm[0].endswith("-slim")
    env = " ".join(a for k, a in ins if k == "ENV")
    assert "ROBOCAL_DATA=/data" in env and "OPENBLAS_NUM_THREADS=1" in env
    # the Rerun viewer binds all addresses inside the container (127.0.0.1 there is unreachable from the host) on
    # fixed ports that are published like 8501
    assert "ROBOCAL_VIEWER_BIND=0.0.0.0" in env
    assert "ROBOCAL_VIEWER_PORT=9090" in env and "ROBOCAL_VIEWER_GRPC_PORT=9876" in env
    assert [a for k, a in ins if k == "VOLUME"] == ['["/data"]']
    assert [a for k, a in ins if k == "EXPOSE"] == ["8501 9090 9876"]
    users = [a for k, a in ins if k == "USER"]
    assert users == ["robocal"] and kinds.index("USER") > max(i for i, (k, a) in enumerate(ins) if "pip install" in a)
    run_all = " ".join(a for k, a in ins if k == "RUN")
    assert "useradd" in run_all and "--uid 10001" in run_all and "dialout" in run_all and "chown robocal" in run_all
    hc = [a for k, a in ins if k == "HEALTHCHECK"]
    assert len(hc) == 1 and "http://127.0.0.1:8501/_stcore/health" in hc[0]
    cmd = json.loads([a for k, a in ins if k == "CMD"][0])
    assert cmd == ["python", "-m", "app.launch", "--server.address", "0.0.0.0", "--server.port", "8501"]
    text = (REPO / "Dockerfile").read_text(encoding="utf-8")
    assert "--device /dev/ttyUSB0" in text and "-p 127.0.0.1:8501:8501" in text and "-v robocal-data:/data" in text
    assert "-p 127.0.0.1:9090:9090 -p 127.0.0.1:9876:9876" in text


def test_dockerignore_keeps_the_sources_and_drops_the_rest() -> None:
    pats = dockerignore()
    for src, _ in copies():
        assert (REPO / src).exists(), src
        assert not ignored(src, pats), f"{src} is excluded by .dockerignore but COPY needs it"
    for rel in (".venv/bin/python", ".git/HEAD", "tests/test_app_state.py", "data/sessions", "robocal/__pycache__/x.pyc",
                "docs/screenshots/1-session.png", "x.rrd", "robocal.egg-info/PKG-INFO"):
        assert ignored(rel, pats), rel
    for rel in ("robocal/kinematics.py", "app/steps/capture.py", ".streamlit/config.toml", "pyproject.toml"):
        assert not ignored(rel, pats), rel


def test_streamlit_config_is_hardened() -> None:
    import tomllib

    cfg = tomllib.loads((REPO / ".streamlit" / "config.toml").read_text(encoding="utf-8"))
    assert cfg["server"]["address"] == "127.0.0.1" and cfg["server"]["enableXsrfProtection"] is True
    assert cfg["server"]["maxUploadSize"] == 50 and cfg["browser"]["gatherUsageStats"] is False
    assert cfg["client"]["showErrorDetails"] == "type"
    from app.launch import HARDENED, streamlit_argv

    argv = streamlit_argv(["--server.port", "9999", "--server.address", "0.0.0.0"])
    assert argv[argv.index("--server.maxUploadSize") + 1] == "50" and argv.count("--server.address") == 1
    assert argv[-4:] == ["--server.port", "9999", "--server.address", "0.0.0.0"]
    assert HARDENED["server.enableXsrfProtection"] == "true"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _link_dependencies(venv: Path, into: Path) -> None:
    """Make the test venv's installed distributions visible to ``venv`` (a .pth line naming a folder of links), all
    but robocal's own (its editable install) and pip: ``pip install .`` then finds the dependencies satisfied and
    builds and installs the package itself, which is what the build context decides. Unpacking numpy, scipy,
    pandas, streamlit and rerun again (about 45 s) would test pip, not this project."""
    site = Path(sysconfig.get_paths()["purelib"])
    into.mkdir(parents=True)
    for entry in site.iterdir():
        name = entry.name.lower()
        if name.startswith(("robocal", "__editable__", "pip", "_distutils_hack", "__pycache__")) or name.endswith(".pth"):
            continue
        (into / entry.name).symlink_to(entry)
    (site_of(venv) / "_robocal_test_dependencies.pth").write_text(f"{into}\n", encoding="utf-8")


def site_of(venv: Path) -> Path:
    return next((venv / "lib").glob("python3*/site-packages"))


@pytest.mark.slow
def test_same_install_steps_in_a_fresh_venv(tmp_path: Path) -> None:
    """COPY the build context (honouring .dockerignore), `pip install .` into a fresh venv (its dependencies linked
    from the test venv), run the image's CMD from a working directory holding only .streamlit/ (as in the image),
    and its HEALTHCHECK."""
    ctx = tmp_path / "src"
    pats = dockerignore()
    for src, dest in copies():
        if dest.startswith("./.streamlit"):
            continue
        target = ctx / dest
        s = REPO / src
        if s.is_dir():
            shutil.copytree(s, target, ignore=lambda d, names: [n for n in names if ignored(
                str((Path(d) / n).relative_to(REPO)), pats)])
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(s, target)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    deps = tmp_path / "deps" / "site-packages"  # streamlit runs in development mode outside a "site-packages" path
    _link_dependencies(venv, deps)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "."], cwd=ctx, check=True, timeout=600)
    # installed into the fresh venv, not found in the linked test venv (its robocal is left out of the links)
    assert list(site_of(venv).glob("robocal-*.dist-info")) and not list(deps.glob("robocal*"))
    site = subprocess.run([str(py), "-c", "import app, pathlib; print(pathlib.Path(app.__file__).parent)"],
                          cwd=tmp_path, check=True, capture_output=True, text=True, timeout=60).stdout.strip()
    assert (Path(site) / "steps" / "capture.py").exists() and str(venv) in site  # the installed copy, not the repo
    work = tmp_path / "app"
    shutil.copytree(REPO / ".streamlit", work / ".streamlit")
    port = _free_port()
    cmd = [a for k, a in instructions() if k == "CMD"][0]
    argv = [str(py) if a == "python" else a for a in json.loads(cmd)]
    argv[argv.index("0.0.0.0")] = "127.0.0.1"  # no public bind in a test
    argv[argv.index("8501")] = str(port)
    env = dict(os.environ, ROBOCAL_DATA=str(tmp_path / "data"), HOME=str(tmp_path))
    env.pop("PYTHONPATH", None)
    log = tmp_path / "server.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(argv, cwd=work, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_healthy(f"http://127.0.0.1:{port}/_stcore/health", proc, log)
        hc = [a for k, a in instructions() if k == "HEALTHCHECK"][0]
        hc_argv = json.loads(hc[hc.index("CMD") + 3:].strip())
        hc_argv = [str(py) if a == "python" else a.replace(":8501/", f":{port}/") for a in hc_argv]
        assert subprocess.run(hc_argv, timeout=30, env=env).returncode == 0, shlex.join(hc_argv)
        assert (tmp_path / "data" / "sessions" / "demo-simulated-rig" / "manifest.json").exists()
    finally:
        stop_group(proc)
