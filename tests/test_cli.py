"""The robocal CLI end to end, in a subprocess like a user runs it."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from procutil import run_module

from robocal.io import write_csv
from robocal.sim import make_rig

REPO = Path(__file__).resolve().parents[1]


def robocal(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return run_module("app.cli", *args, timeout=300, cwd=cwd or REPO)


@pytest.fixture(scope="module")
def sim_csv(tmp_path_factory) -> Path:
    rig = make_rig(seed=21)
    ds, _ = rig.dataset(50, seed=4)
    path = tmp_path_factory.mktemp("cli") / "rig.csv"
    write_csv(ds, path)
    return path


def test_calibrate_writes_result(sim_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / "RESULT.json"
    p = robocal("calibrate", str(sim_csv), "--robot", "HSR-JR680", "--method", "lm", "--test-fraction", "0.2",
                "--seed", "3", "--out", str(out))
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    # the report is the shared renderer's text of the written result: verdict first, the held-out error in mm
    lines = p.stdout.splitlines()
    assert lines[3] == "Verdict" and lines[4].startswith("  ✓ kinematics corrected (expected gain ")
    held_out = next(ln for ln in lines if ln.strip().startswith("after: held-out samples"))
    assert held_out.split()[3] == f"{res['metrics']['test']['rmse_mm']:.3f}"
    assert "RMS (mm)" in p.stdout and "None" not in p.stdout and "ftol" not in p.stdout
    for key in ("dh", "anchors", "planes", "fixed_parameters", "metrics", "iterations", "time_s", "data_issues"):
        assert key in res
    assert res["metrics"]["test"]["rmse_mm"] < res["metrics"]["before"]["rmse_mm"]
    assert res["n_test"] == 30
    assert res["final_fit"]["fitted_on"] == "train+test" and "exported model" in p.stdout
    alone = tmp_path / "ALONE.json"
    q = robocal("calibrate", str(sim_csv), "--seed", "3", "--train-only", "--quiet", "--out", str(alone))
    assert q.returncode == 0, q.stderr
    a = json.loads(alone.read_text())
    assert a["final_fit"]["fitted_on"] == "train" and a["dh"] == res["final_fit"]["validation_dh"]


def test_predict_scores_result(sim_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / "RESULT.json"
    assert robocal("calibrate", str(sim_csv), "--out", str(out), "--quiet", "--test-fraction", "0").returncode == 0
    pred = tmp_path / "pred.csv"
    p = robocal("predict", str(out), str(sim_csv), "--out", str(pred))
    assert p.returncode == 0, p.stderr
    df = pd.read_csv(pred)
    assert {"L_pred", "D_pred"} <= set(df.columns) and len(df) == 150
    # the fitted model predicts the cable lengths to the noise level (the rig's gross glitches, which the result
    # lists, aside), the dial readings too
    res = json.loads(out.read_text())
    glitch_rows = {i["row"] for i in res["data_issues"] if i["kind"] == "glitch"}
    assert 1 <= len(glitch_rows) <= 5  # the simulated rig's 1 % glitches
    clean = ~df.row.isin(glitch_rows)
    assert np.sqrt(np.mean((df.L_pred - df.L)[clean] ** 2)) < 0.1
    # the dial residual is the rig's repeatability (0.002° per joint ≈ 0.05 mm at the TCP) on top of its 0.005 mm noise
    assert np.sqrt(np.mean((df.D_pred - df.D) ** 2)) < 0.08


def test_select_plans_poses(tmp_path: Path) -> None:
    rig = make_rig(seed=2)
    q, lab = rig.plan_poses(30, np.random.default_rng(1))
    cands = tmp_path / "cands.csv"
    df = pd.DataFrame(q, columns=[f"q{i}" for i in range(1, 7)])
    df["plane"] = lab
    df.to_csv(cands, index=False)
    out = tmp_path / "sel.json"
    p = robocal("select", str(cands), "--k", "12", "--index", "O6", "--out", str(out))
    assert p.returncode == 0, p.stderr
    sel = json.loads(out.read_text())
    assert len(sel["selected_rows"]) == 36 and len(set(sel["selected_rows"])) == 36
    assert all(1 <= r <= 90 for r in sel["selected_rows"])
    assert sel["value"] > 0 and "a2" in sel["predicted_std"]


@pytest.mark.parametrize(
    "content, args, needle",
    [
        ("q1,q2\n1,2\n", [], "missing columns"),
        (None, [], "file not found"),
        ("q1,q2,q3,q4,q5,q6,L,D,plane\n" + "1,2,3,4,5,6,100,2,P1\n" * 3, ["--robot", "KR6"], "unknown robot preset"),
        ("q1,q2,q3,q4,q5,q6,L,D,plane\n" + "1,2,3,4,5,6,100,2,P1\n" * 30, ["--drift", "poly:99"], "--drift must be"),
    ],
)
def test_bad_input_one_line_no_traceback(tmp_path: Path, content, args, needle) -> None:
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_text(content)
    p = robocal("calibrate", str(path), *args)
    assert p.returncode == 2
    assert needle in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_hsrp_end_to_end(hsrp_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    p = robocal("calibrate", str(hsrp_path), "--per-plane", "200", "--seed", "0", "--exclude-outliers", "--out", str(out))
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    assert res["model_selection"]["anchor"] == "per-plane"
    assert any(i["sheet"] == "HSR-P1" and i["row"] == 144 and i["column"] == "D" for i in res["data_issues"])
    assert res["metrics"]["test"]["rmse_mm"] <= res["metrics"]["before"]["rmse_mm"] + 1e-9
