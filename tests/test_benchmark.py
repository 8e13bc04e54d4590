"""``robocal benchmark`` (app/benchmark.py): a small run on simulated data in the HSR-P layout, and on HSR-P.

Small protocol (H1 and H3, 2 repeats, fewer samples per plane than the paper) so the file stays fast; the full
protocol is benchmarks/bench_paper.py.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from app.benchmark import (
    BenchmarkOptions,
    best_methods,
    parse_markdown_table,
    resolve_methods,
    summarise,
    table3_markdown,
)
from app.cli import main
from robocal.sim import make_rig

PER_PLANE = 40
SELECT_K = 20
RECORD_KEYS = {"dataset": str, "method": str, "repeat": int, "rmse_mm": float, "mean_mm": float, "max_mm": float,
               "iterations": int, "time_s": float}
PM = re.compile(r"^(-?\d+\.\d+) ± (\d+\.\d+)$")


def _methods() -> list[str]:
    """lm plus every other registered paper method (M9 when AMPC and the selection bridge are there)."""
    specs, _ = resolve_methods(["M1", "M2", "M3", "M4", "M5", "M6", "M7", "M8", "M9"])
    return [s.id for s in specs]


def _run(data: Path, out: Path, extra: list[str] | None = None) -> tuple[int, Path]:
    argv = ["benchmark", "--data", str(data), "--datasets", "H1,H3", "--repeats", "2", "--methods",
            ",".join(_methods()), "--per-plane", str(PER_PLANE), "--select-k", str(SELECT_K), "--jobs", "2",
            "--out", str(out), "--quiet", *(extra or [])]
    return main(argv), out


@pytest.fixture(scope="module")
def sim_xlsx(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated rig (true DH errors ~1 mm / 0.1°) written as an HSR-P-style workbook: one sheet per plane."""
    ds, _ = make_rig(seed=3).dataset(PER_PLANE + 10, seed=3)
    path = tmp_path_factory.mktemp("sim") / "sim-hsrp.xlsx"
    with pd.ExcelWriter(path, engine="openpyxl") as xw:
        for pl in ds.planes:
            sel = ds.plane == pl
            frame = pd.DataFrame(ds.q_deg[sel], columns=[f"q{i}" for i in range(1, 7)])
            frame["L"] = ds.L_mm[sel]
            frame["D"] = ds.D_mm[sel]
            frame.to_excel(xw, sheet_name=f"HSR-{pl}", index=False)
    return path


@pytest.fixture(scope="module")
def sim_run(sim_xlsx: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    return _run(sim_xlsx, tmp_path_factory.mktemp("bench-sim"))


@pytest.fixture(scope="module")
def hsrp_run(hsrp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    return _run(hsrp_path, tmp_path_factory.mktemp("bench-hsrp"), ["--no-figures"])


def _records(out: Path) -> list[dict[str, Any]]:
    recs = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert isinstance(recs, list)
    return recs


def _check_results(out: Path) -> list[dict[str, Any]]:
    recs = _records(out)
    methods = _methods()
    for r in recs:
        for key, typ in RECORD_KEYS.items():
            assert isinstance(r[key], typ), (key, r)
        assert np.isfinite([r["rmse_mm"], r["mean_mm"], r["max_mm"], r["time_s"]]).all(), r
        # RMSE lies between the mean absolute error and the maximum
        assert r["mean_mm"] <= r["rmse_mm"] + 1e-12 <= r["max_mm"] + 2e-12, r
        assert r["time_s"] > 0
        assert r["n_test"] == round(0.2 * PER_PLANE) * int(r["dataset"][1:]), r
    keys = sorted((r["dataset"], r["repeat"], r["method"]) for r in recs)
    want = sorted((d, rep, m) for d in ("H1", "H3") for rep in (0, 1) for m in ["Before", *methods])
    assert keys == want
    return recs


def _check_tables(out: Path, recs: list[dict[str, Any]]) -> None:
    rows = parse_markdown_table((out / "table3.md").read_text(encoding="utf-8"))
    assert rows[0] == ["Algorithm"] + [f"{d} {c}" for d in ("H1", "H3") for c in ("RMSE/mm", "Mean/mm", "MAX/mm")]
    assert [r[0] for r in rows[1:]] == ["Before", *_methods()]
    s = summarise(recs)
    for row in rows[1:]:
        for j, cell in enumerate(row[1:]):
            m = PM.match(cell)
            assert m, cell
            d, f = ("H1", "H3")[j // 3], ("rmse_mm", "mean_mm", "max_mm")[j % 3]
            assert float(m.group(1)) == pytest.approx(s[(d, row[0])][f][0], abs=6e-4)
            assert float(m.group(2)) == pytest.approx(s[(d, row[0])][f][1], abs=6e-4)
    t4 = parse_markdown_table((out / "table4.md").read_text(encoding="utf-8"))
    assert t4[0] == ["Dataset", "Item", *_methods()]
    assert [r[1] for r in t4[1:]] == ["Iteration", "Time/s"] * 2
    t5 = parse_markdown_table((out / "table5.md").read_text(encoding="utf-8"))
    assert t5[0][:3] == ["Joint", "α/°", "Δα/°"]
    assert [r[0] for r in t5[1:]] == ["1", "2", "3", "4", "5", "6"]
    assert all(np.isfinite(float(c)) for r in t5[1:] for c in r[1:])
    meta = json.loads((out / "meta.json").read_text(encoding="utf-8"))
    assert meta["errors"] == []
    assert meta["n_fits"] == 2 * 2 * len(_methods())
    assert set(meta["model_choices"]) == {"H1/0", "H1/1", "H3/0", "H3/1"}


def test_sim_results_schema_and_before_rows(sim_run: tuple[int, Path]) -> None:
    code, out = sim_run
    assert code == 0
    recs = _check_results(out)
    before = [r for r in recs if r["method"] == "Before"]
    assert len(before) == 4 and all(r["kinematics"] for r in before)


def test_sim_tables_parse_and_match_records(sim_run: tuple[int, Path]) -> None:
    _, out = sim_run
    _check_tables(out, _records(out))


def test_sim_calibration_beats_before(sim_run: tuple[int, Path]) -> None:
    """The simulated rig has real DH errors: the model choice takes a kinematic model and LM lowers the test RMSE
    clearly below nominal kinematics on H3."""
    _, out = sim_run
    recs = _records(out)
    s = summarise(recs)
    assert all(r["kinematics"] != "nominal" for r in recs if r["dataset"] == "H3" and r["method"] != "Before")
    assert s[("H3", "M3")]["rmse_mm"][0] < 0.7 * s[("H3", "Before")]["rmse_mm"][0]
    best = best_methods(recs)
    assert best["H3"][1] <= s[("H3", "M3")]["rmse_mm"][0]
    assert all(s[("H3", m)]["rmse_mm"][0] <= best["H3"][1] + 5e-4 for m in best["H3"][0])


def test_sim_figures(sim_run: tuple[int, Path]) -> None:
    _, out = sim_run
    for name in ("fig2", "fig3", "fig4", "fig5"):
        png = (out / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000, name
        html = (out / f"{name}.html").read_text(encoding="utf-8")
        assert "plotly" in html.lower() and "Plotly.newPlot" in html, name
        assert len(html) > 1_000_000, f"{name}.html: plotly.js not inline"  # works offline
        assert not re.search(r"<script[^>]+src=", html), f"{name}.html loads a script from elsewhere"


def test_before_row_is_nominal_kinematics_with_fitted_setup(sim_xlsx: Path, sim_run: tuple[int, Path]) -> None:
    """The 'Before' record equals a direct calibrate() with nominal kinematics on the same split."""
    from robocal.calibrate import CalibrationOptions, ModelChoice, calibrate, choose_model, split_indices
    from robocal.io import load_dataset
    from robocal.kinematics import get_robot

    _, out = sim_run
    full = load_dataset(sim_xlsx, exclude_outliers=True)
    ds = full.plane_subset(full.planes[:1])
    robot = get_robot("HSR-JR680")
    opts = CalibrationOptions(per_plane=PER_PLANE, test_fraction=0.2, seed=1)
    tr, _ = split_indices(ds, 0.2, 1, PER_PLANE)
    choice = choose_model(ds.subset(tr), robot, opts)
    res = calibrate(ds, robot, opts, choice=ModelChoice(choice.config, "nominal", choice.evidence))
    rec = next(r for r in _records(out) if (r["dataset"], r["repeat"], r["method"]) == ("H1", 1, "Before"))
    assert rec["rmse_mm"] == pytest.approx(res["metrics"]["test"]["rmse_mm"], rel=1e-9)
    assert rec["max_mm"] == pytest.approx(res["metrics"]["test"]["max_mm"], rel=1e-9)


def test_hsrp_small_run(hsrp_run: tuple[int, Path]) -> None:
    code, out = hsrp_run
    assert code == 0
    recs = _check_results(out)
    _check_tables(out, recs)
    before = {(r["dataset"], r["repeat"]): r["rmse_mm"] for r in recs if r["method"] == "Before"}
    # nominal kinematics with a fitted drawstring set-up already explain HSR-P to a few tenths of a mm
    assert all(0.1 < v < 1.0 for v in before.values()), before
    assert not (out / "fig3.png").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--methods", "M3,XYZ"], "unknown method 'XYZ'"),
        (["--datasets", "H1,H9"], "H9 needs 9 planes"),
        (["--datasets", "P1"], "'P1' is not a dataset name"),
        (["--train-fraction", "1.0"], "--train-fraction must be between 0 and 1"),
    ],
)
def test_bad_input_exits_2(sim_xlsx: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str],
                           message: str) -> None:
    argv = ["benchmark", "--data", str(sim_xlsx), "--out", str(tmp_path / "o"), "--quiet", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_options_validation_and_protocol() -> None:
    o = BenchmarkOptions(data="x.xlsx", train_fraction=0.8, select_k=100)
    co = o.calibration_options(resolve_methods(["M9"])[0][0] if resolve_methods(["M9"])[0] else
                               resolve_methods(["M3"])[0][0], 4)
    assert co.per_plane == 200 and co.seed == 4 and co.test_fraction == pytest.approx(0.2)
    with pytest.raises(ValueError, match="--repeats must be at least 1"):
        BenchmarkOptions(data="x.xlsx", repeats=0)
    specs, _ = resolve_methods(["lm", "M3"])
    assert [s.id for s in specs] == ["M3"]  # lm is M3: listed once


def test_table3_layout_from_records() -> None:
    recs = [{"dataset": "H1", "method": m, "repeat": r, "rmse_mm": v, "mean_mm": v / 2, "max_mm": 2 * v,
             "iterations": 3, "time_s": 0.1, "cpu_s": 0.1, "solve_time_s": 0.05, "train_rmse_mm": v}
            for m, base in (("Before", 1.0), ("M3", 0.5)) for r, v in ((0, base), (1, base + 0.2))]
    rows = parse_markdown_table(table3_markdown(recs))
    assert rows[1] == ["Before", "1.100 ± 0.141", "0.550 ± 0.071", "2.200 ± 0.283"]
    assert rows[2][0] == "M3" and rows[2][1] == "0.600 ± 0.141"
