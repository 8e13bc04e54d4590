"""Start-up of the CSV commands (issue 21.9): ``robocal calibrate x.csv``, ``predict``, ``select`` and ``export``
import neither pandas nor anything else heavy that they do not use (pyarrow, openpyxl, the app, session and
hardware stacks). Each command runs in a fresh interpreter (not the tests' fork server, which has imported more)
and writes the names in ``sys.modules`` at exit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from robocal.io import write_csv
from robocal.sim import make_rig

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("pandas", "pyarrow", "openpyxl", "streamlit", "plotly", "rerun", "serial", "pymodbus", "sessions", "drivers",
         "matplotlib")
DRIVER = r"""
import atexit, json, sys
out = sys.argv.pop(1)
atexit.register(lambda: open(out, "w").write(json.dumps(sorted(sys.modules))))
from app.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


def run(tmp: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """``robocal ARGS`` in a fresh interpreter; (the process, the heavy packages it had imported at exit)."""
    mods = tmp / "modules.json"
    p = subprocess.run([sys.executable, "-c", DRIVER, str(mods), *args], capture_output=True, text=True, cwd=REPO,
                       timeout=300)
    loaded = json.loads(mods.read_text())
    return p, sorted({m.split(".")[0] for m in loaded} & set(HEAVY))


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("startup")
    rig = make_rig(seed=21)
    ds, _ = rig.dataset(50, seed=4)
    write_csv(ds, d / "x.csv")
    p, heavy = run(d, "calibrate", str(d / "x.csv"), "--out", str(d / "RESULT.json"), "--quiet", "--kinematics",
                   "identifiable")
    assert p.returncode == 0, p.stderr
    assert heavy == [], f"robocal calibrate x.csv imported {heavy}"
    return d


@pytest.mark.parametrize("args", [
    ("predict", "{d}/RESULT.json", "{d}/x.csv", "--out", "{d}/PRED.csv"),
    ("predict", "{d}/RESULT.json", "{d}/x.csv", "--tcp", "--out", "{d}/TCP.csv"),
    ("select", "{d}/x.csv", "--k", "8"),
    ("export", "{d}/RESULT.json", "--format", "urdf", "--out", "{d}/robot.urdf"),
    ("export", "{d}/RESULT.json", "--format", "dh-csv"),
], ids=lambda a: " ".join(a[:1] + tuple(x for x in a if x.startswith("--") and x != "--out")))
def test_csv_commands_import_nothing_heavy(work: Path, args: tuple[str, ...]) -> None:
    p, heavy = run(work, *(a.format(d=work) for a in args))
    assert p.returncode == 0, p.stderr
    assert heavy == [], f"robocal {args[0]} imported {heavy}"


def test_xlsx_still_reads_with_openpyxl(tmp_path: Path) -> None:
    """Only a workbook brings in openpyxl: the same rows as XLSX calibrate (and import openpyxl, nothing else)."""
    import openpyxl

    rig = make_rig(seed=21)
    ds, _ = rig.dataset(50, seed=4)
    wb = openpyxl.Workbook()
    ws = wb.active
    ws.title = "data"
    ws.append(["q1", "q2", "q3", "q4", "q5", "q6", "L", "D", "plane"])
    for i in range(len(ds)):
        ws.append([*map(float, ds.q_deg[i]), float(ds.L_mm[i]), float(ds.D_mm[i]), str(ds.plane[i])])
    wb.save(tmp_path / "x.xlsx")
    p, heavy = run(tmp_path, "select", str(tmp_path / "x.xlsx"), "--k", "8")
    assert p.returncode == 0, p.stderr
    assert heavy == ["openpyxl"]
