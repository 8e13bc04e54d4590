"""The CLI never destroys its inputs and gives one clear line, exit 2, for every bad input (issue 14 items 2, 5, 11,
12, 13, 15), run in a subprocess like a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import openpyxl
import pytest
from procutil import run_module

from robocal.io import load_dataset, write_csv
from robocal.kinematics import PRESETS
from robocal.sim import make_rig

REPO = Path(__file__).resolve().parents[1]


def robocal(*args: str) -> subprocess.CompletedProcess[str]:
    return run_module("app.cli", *args, timeout=300, cwd=REPO)


def one_line_error(p: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert p.returncode == 2, (p.returncode, p.stdout[-500:], p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    ds, _ = make_rig(seed=21).dataset(20, seed=4)
    write_csv(ds, d / "v.csv")
    p = robocal("calibrate", str(d / "v.csv"), "--out", str(d / "RESULT.json"), "--quiet", "--test-fraction", "0",
                "--kinematics", "nominal", "--drift", "none")
    assert p.returncode == 0, p.stderr
    (d / "robot.json").write_text(json.dumps(PRESETS["HSR-JR680"].to_dict()))
    q, lab = make_rig(seed=2).plan_poses(10, np.random.default_rng(1))
    lines = ["q1,q2,q3,q4,q5,q6,plane", *(",".join([*(repr(float(v)) for v in q[i]), str(lab[i])]) for i in range(len(q)))]
    (d / "cands.csv").write_text("\n".join(lines) + "\n")
    return d


# ------------------------------------------------------------------------------------------------ item 2: --out


@pytest.mark.parametrize("form", ["same", "spelled", "symlink", "hardlink"])
def test_calibrate_refuses_out_that_is_the_data(work: Path, tmp_path: Path, form: str) -> None:
    data = tmp_path / "v.csv"
    data.write_bytes((work / "v.csv").read_bytes())
    before = data.read_bytes()
    out = {"same": str(data), "spelled": str(tmp_path / "sub" / ".." / "v.csv"), "symlink": str(tmp_path / "l.csv"),
           "hardlink": str(tmp_path / "h.csv")}[form]
    (tmp_path / "sub").mkdir()
    if form == "symlink":
        os.symlink(data, out)
    if form == "hardlink":
        os.link(data, out)
    one_line_error(robocal("calibrate", str(data), "--out", out), f"--out {out}: is the input file", "refusing")
    assert data.read_bytes() == before


def test_calibrate_refuses_out_that_is_the_robot_file(work: Path) -> None:
    one_line_error(robocal("calibrate", str(work / "v.csv"), "--robot", str(work / "robot.json"), "--out",
                           str(work / "robot.json")), "is the input file")
    assert json.loads((work / "robot.json").read_text())["name"] == "HSR-JR680"


@pytest.mark.parametrize("target", ["RESULT.json", "v.csv"])
def test_predict_refuses_out_that_is_an_input(work: Path, target: str) -> None:
    before = (work / target).read_bytes()
    one_line_error(robocal("predict", str(work / "RESULT.json"), str(work / "v.csv"), "--out", str(work / target)),
                   "is the input file")
    assert (work / target).read_bytes() == before


def test_select_refuses_out_that_is_the_candidates(work: Path) -> None:
    before = (work / "cands.csv").read_bytes()
    one_line_error(robocal("select", str(work / "cands.csv"), "--k", "4", "--out", str(work / "cands.csv")),
                   "is the input file")
    assert (work / "cands.csv").read_bytes() == before


def test_unwritable_out_refused_before_the_solve(work: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    line = one_line_error(robocal("calibrate", str(work / "v.csv"), "--out", str(blocker / "r.json")), "--out")
    assert "does not exist" in line
    sess = tmp_path / "S"
    one_line_error(robocal("calibrate", str(work / "v.csv"), "--session-dir", str(sess), "--out",
                           str(sess / "samples.csv")), "is inside the session directory")
    one_line_error(robocal("calibrate", str(work / "v.csv"), "--out", str(tmp_path)), "is a directory")


def test_predict_output_is_written_atomically_over_an_old_file(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "pred.csv"
    out.write_text("old\n")
    p = robocal("predict", str(work / "RESULT.json"), str(work / "v.csv"), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert out.read_text().splitlines()[0].startswith("row,line,plane,q1")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["pred.csv"]  # no temporary file left


# ------------------------------------------------------------------------------------------------ item 5: warnings


def test_calibrate_prints_data_warnings_on_stderr(work: Path, tmp_path: Path) -> None:
    ds = load_dataset(work / "v.csv")
    rad = type(ds)(np.deg2rad(ds.q_deg), ds.L_mm, ds.D_mm, ds.plane, ds.order, ds.row, ds.sheet)
    write_csv(rad, tmp_path / "rad.csv")
    p = robocal("calibrate", str(tmp_path / "rad.csv"), "--quiet", "--kinematics", "nominal", "--drift", "none")
    warns = [x for x in p.stderr.splitlines() if "warning" in x]
    assert len(warns) == 1, p.stderr
    assert warns[0].startswith("robocal calibrate: warning: rad.csv: all joint values are within ±6.60: they look "
                               "like radians, but degrees are expected")


# ------------------------------------------------------------------------------------------------ items 11, 12: JSON


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"null", "R.json: expected a JSON object (a robocal RESULT.json), got null"),
        (b"5", "R.json: expected a JSON object (a robocal RESULT.json), got 5"),
        (b"\xff\xfe{}", "R.json: not UTF-8 text"),
        (b"{", "R.json: not valid JSON (line 1, column 2"),
        ("anchors=5", "R.json: 'anchors' must be a non-empty list of objects, got 5"),
        ("drift=x", "R.json: 'drift' must be an object or null, got 'x'"),
        ("no-normal", "R.json: planes[0] missing key 'normal'"),
        ("no-label", "R.json: planes[1] missing key 'label'"),
        ("position", "R.json: anchors[0].position_mm must be 3 finite numbers, got a list of 2"),
        ("dh", "R.json: dh[2].a_mm must be a finite number, got 'x'"),
    ],
)
def test_predict_bad_result_json_is_one_line(work: Path, tmp_path: Path, content: bytes | str, needle: str) -> None:
    res = json.loads((work / "RESULT.json").read_text())
    if isinstance(content, str):
        if content == "anchors=5":
            res["anchors"] = 5
        elif content == "drift=x":
            res["drift"] = "x"
        elif content == "no-normal":
            del res["planes"][0]["normal"]
        elif content == "no-label":
            del res["planes"][1]["label"]
        elif content == "position":
            res["anchors"][0]["position_mm"] = [1.0, 2.0]
        else:
            res["dh"][2]["a_mm"] = "x"
        content = json.dumps(res).encode()
    bad = tmp_path / "R.json"
    bad.write_bytes(content)
    one_line_error(robocal("predict", str(bad), str(work / "v.csv")), needle)


def test_robot_json_faults_name_file_and_field(work: Path, tmp_path: Path) -> None:
    r = PRESETS["HSR-JR680"].to_dict()
    r["home_deg"] = {"a": 1}
    (tmp_path / "home.json").write_text(json.dumps(r))
    one_line_error(robocal("calibrate", str(work / "v.csv"), "--robot", str(tmp_path / "home.json")),
                   "home.json: 'home_deg' must be a list of 6 finite joint angles (deg), got an object")
    (tmp_path / "latin.json").write_bytes(json.dumps(PRESETS["UR5"].to_dict()).replace("UR5", "UR\xe9").encode("latin-1"))
    one_line_error(robocal("calibrate", str(work / "v.csv"), "--robot", str(tmp_path / "latin.json")),
                   "latin.json: not UTF-8 text")


# ------------------------------------------------------------------------------------------------ item 13: select


def _cands(work: Path) -> list[str]:
    return (work / "cands.csv").read_text().splitlines()


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("empty", "x.csv: file is empty"),
        ("dup-q1", "x.csv: duplicate column 'q1' (columns 1 and 2)"),
        ("missing", "x.csv: missing columns: q1 (found: q2, q3, q4, q5, q6, plane)"),
        ("all-inf", "x.csv: no valid rows (30 data rows; first problem: line 2 (data row 1), column q1: "
                    "not a finite number ('inf'))"),
    ],
)
def test_select_refuses_bad_candidates_with_one_line(work: Path, tmp_path: Path, case: str, needle: str) -> None:
    lines = _cands(work)
    p = tmp_path / "x.csv"
    if case == "empty":
        p.write_bytes(b"")
    elif case == "dup-q1":
        p.write_text("\n".join(["q1," + lines[0], *("0," + x for x in lines[1:])]) + "\n")
    elif case == "missing":
        p.write_text("\n".join(x.split(",", 1)[1] for x in lines) + "\n")
    else:
        p.write_text("\n".join([lines[0], *("inf," + x.split(",", 1)[1] for x in lines[1:])]) + "\n")
    line = one_line_error(robocal("select", str(p), "--k", "4"), needle)
    assert "x.csv: x.csv" not in line


def test_select_excludes_bad_candidate_rows_with_a_warning(work: Path, tmp_path: Path) -> None:
    lines = _cands(work)
    lines[3] = "inf," + lines[3].split(",", 1)[1]  # data row 3
    c = lines[5].split(",")
    c[2] = "1e308"  # data row 5
    lines[5] = ",".join(c)
    lines[7] = ",".join(lines[7].split(",")[:6] + [""])  # data row 7: empty plane label
    p = tmp_path / "c.csv"
    p.write_bytes(("\ufeff" + "\n".join(lines) + "\n").encode())  # with a UTF-8 BOM
    out = tmp_path / "sel.json"
    r = robocal("select", str(p), "--k", "8", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip().splitlines() == [
        "robocal select: warning: c.csv: 3 rows excluded as invalid (first: line 4 (data row 3), column q1: "
        "not a finite number ('inf'))"
    ]
    sel = json.loads(out.read_text())
    assert sel["n_candidates"] == 27 and not {3, 5, 7} & set(sel["selected_rows"])


@pytest.mark.parametrize("fmt", ["utf-16", "xlsx"])
def test_select_reads_utf16_and_xlsx(work: Path, tmp_path: Path, fmt: str) -> None:
    lines = _cands(work)
    if fmt == "utf-16":
        p = tmp_path / "c.csv"
        p.write_bytes(("\n".join(lines) + "\n").encode("utf-16"))
    else:
        p = tmp_path / "c.xlsx"
        wb = openpyxl.Workbook()
        ws = wb.active
        assert ws is not None
        ws.append(lines[0].split(","))
        for x in lines[1:]:
            c = x.split(",")
            ws.append([*(float(v) for v in c[:6]), c[6]])
        wb.save(p)
    out = tmp_path / "sel.json"
    r = robocal("select", str(p), "--k", "8", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["n_candidates"] == 30


# ------------------------------------------------------------------------------------------------ item 15: names


def test_robot_fault_blames_the_robot_file_not_the_data(work: Path, tmp_path: Path) -> None:
    r = PRESETS["HSR-JR680"].to_dict()
    r["dh"][0]["alpha_deg"] = 1e308
    (tmp_path / "alpha.json").write_text(json.dumps(r))
    line = one_line_error(robocal("calibrate", str(work / "v.csv"), "--robot", str(tmp_path / "alpha.json")),
                          "alpha.json: dh[0].alpha_deg = 1e+308 is out of range")
    assert "v.csv" not in line


def test_select_count_message_shows_the_given_number(work: Path) -> None:
    one_line_error(robocal("calibrate", str(work / "v.csv"), "--select", "-3"),
                   "--select must be a positive number of configurations per plane, got -3")
    one_line_error(robocal("select", str(work / "cands.csv"), "--k", "0"), "--k must be a positive number of poses, got 0")


def test_utf16_without_bom_calibrates(work: Path, tmp_path: Path) -> None:
    p = tmp_path / "u.csv"
    p.write_bytes((work / "v.csv").read_text().encode("utf-16-le"))
    r = robocal("calibrate", str(p), "--quiet", "--kinematics", "nominal", "--drift", "none")
    assert r.returncode == 0, r.stderr


def test_one_sample_plane_is_named_as_such(work: Path, tmp_path: Path) -> None:
    """A plane with too few poses is left out of the fit, said on the console and recorded (issue 14.3)."""
    lines = (work / "v.csv").read_text().splitlines()
    c = lines[1].split(",")
    c[8] = "P9"
    lines[1] = ",".join(c)
    p = tmp_path / "p9.csv"
    p.write_text("\n".join(lines) + "\n")
    out = tmp_path / "R.json"
    r = robocal("calibrate", str(p), "--quiet", "--out", str(out))
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "P9" in ln]
    assert len(warn) == 1 and "1 sample;" in warn[0] and "left out" in warn[0] and "not in the calibration data" not in warn[0]
    res = json.loads(out.read_text())
    assert "P9" not in [pl["label"] for pl in res["planes"]]
    assert any(i["kind"] == "plane_left_out" and "P9" in i["message"] for i in res["data_issues"])
