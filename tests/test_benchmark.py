"""``robocal benchmark`` (robocal.bench, figures robocal_plots): a small run on simulated data in the HSR-P layout, and on HSR-P.

Small protocol so the file stays fast: H1 and H3, 2 repeats on the simulated rig (1 on HSR-P), 40 samples per plane
instead of 200; the full protocol is benchmarks/bench_paper.py.
"""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from app.cli import main
from robocal.bench import (
    PAPER_METHODS,
    BenchmarkOptions,
    best_methods,
    parse_markdown_table,
    resolve_methods,
    summarise,
    table3_markdown,
    table4_markdown,
)
from robocal.sim import make_rig

PER_PLANE = 40
SELECT_K = 20
RECORD_KEYS = {"dataset": str, "method": str, "repeat": int, "rmse_mm": float, "mean_mm": float, "max_mm": float,
               "iterations": int, "time_s": float}
PM = re.compile(r"^(-?\d+\.\d+) ± (\d+\.\d+)$")


def _methods() -> list[str]:
    """M1..M9, as the benchmark names them."""
    return [s.id for s in resolve_methods(PAPER_METHODS)]


def _run(data: Path, out: Path, extra: list[str] | None = None, repeats: int = 2) -> tuple[int, Path]:
    argv = ["benchmark", "--data", str(data), "--datasets", "H1,H3", "--repeats", str(repeats), "--methods",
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
    return _run(hsrp_path, tmp_path_factory.mktemp("bench-hsrp"), ["--no-figures"], repeats=1)


def _records(out: Path) -> list[dict[str, Any]]:
    recs = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert isinstance(recs, list)
    return recs


def _check_results(out: Path, repeats: int = 2) -> list[dict[str, Any]]:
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
    want = sorted((d, rep, m) for d in ("H1", "H3") for rep in range(repeats) for m in ["Before", *methods])
    assert keys == want
    return recs


def _check_tables(out: Path, recs: list[dict[str, Any]], repeats: int = 2) -> None:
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
    assert meta["n_fits"] == 2 * repeats * len(_methods())
    assert set(meta["model_choices"]) == {f"{d}/{r}" for d in ("H1", "H3") for r in range(repeats)}
    assert meta["protocol"]["scored_on"] == "test_all"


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
    """The 'Before' record equals a direct calibrate() with the shared model choice made nominal, on the same split,
    scored on every held-out row (metrics.test_all); the glitch-free score is kept beside it."""
    from dataclasses import replace

    from robocal.calibrate import CalibrationOptions, calibrate, choose_model, split_indices
    from robocal.io import load_dataset
    from robocal.kinematics import get_robot
    from robocal.problem import ProblemConfig

    _, out = sim_run
    full = load_dataset(sim_xlsx, exclude_outliers=True)
    ds = full.plane_subset(full.planes[:1])
    robot = get_robot("HSR-JR680")
    # the benchmark's model: the paper's standard DH
    opts = CalibrationOptions(per_plane=PER_PLANE, test_fraction=0.2, seed=1, config=ProblemConfig(tilts=False))
    tr, _ = split_indices(ds, 0.2, 1, PER_PLANE)
    choice = choose_model(ds.subset(tr), robot, opts)
    res = calibrate(ds, robot, opts, choice=replace(choice, kinematics="nominal"))
    rec = next(r for r in _records(out) if (r["dataset"], r["repeat"], r["method"]) == ("H1", 1, "Before"))
    for key in ("rmse_mm", "mean_mm", "max_mm"):
        assert rec[key] == pytest.approx(res["metrics"]["test_all"][key], rel=1e-9), key
    assert rec["rmse_without_glitches_mm"] == pytest.approx(res["metrics"]["test"]["rmse_mm"], rel=1e-9)
    assert rec["n_test_glitches"] == res["metrics"]["glitches_left_out"]["test"]


def test_hsrp_small_run(hsrp_run: tuple[int, Path]) -> None:
    code, out = hsrp_run
    assert code == 0
    recs = _check_results(out, repeats=1)
    _check_tables(out, recs, repeats=1)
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
    m9, m1, m3 = resolve_methods(["M9", "pso", "lm"], o.select_k)
    assert (m9.id, m9.solver, m9.select_k) == ("M9", "ampc", 100) and m1.id == "M1" and m3.select_k is None
    co = o.calibration_options(m9, 4)
    assert co.per_plane == 200 and co.seed == 4 and co.test_fraction == pytest.approx(0.2) and co.select_k == 100
    # every solver takes a seed (the stochastic ones use it): the repeat's
    assert co.method == "ampc" and co.solver_options == {"seed": 4}
    assert o.calibration_options(m1, 3).solver_options == {"seed": 3}
    with pytest.raises(ValueError, match="--repeats must be at least 1"):
        BenchmarkOptions(data="x.xlsx", repeats=0)
    assert [s.id for s in resolve_methods(["lm", "M3", "mcs-ampc", "m9"])] == ["M3", "M9"]  # one name, one method
    with pytest.raises(ValueError, match="--methods: unknown method 'XYZ'"):
        resolve_methods(["XYZ"])


def test_table3_layout_from_records() -> None:
    recs = [{"dataset": "H1", "method": m, "repeat": r, "rmse_mm": v, "mean_mm": v / 2, "max_mm": 2 * v,
             "iterations": 3, "time_s": 0.1, "cpu_s": 0.1, "solve_time_s": 0.05, "train_rmse_mm": v}
            for m, base in (("Before", 1.0), ("M3", 0.5)) for r, v in ((0, base), (1, base + 0.2))]
    rows = parse_markdown_table(table3_markdown(recs))
    assert rows[1] == ["Before", "1.100 ± 0.141", "0.550 ± 0.071", "2.200 ± 0.283"]
    assert rows[2][0] == "M3" and rows[2][1] == "0.600 ± 0.141"


def test_table4_markdown_lines() -> None:
    """The exact markdown of Table IV (render.md_table): text columns, the dataset cell only on its first row,
    '–' where a method has no fit on a dataset, and a dataset the paper has no time for."""
    recs = [{"dataset": d, "method": m, "repeat": 0, "rmse_mm": 1.0, "mean_mm": 0.8, "max_mm": 2.0,
             "iterations": 4, "time_s": 0.5, "cpu_s": 0.5, "solve_time_s": 0.2, "train_rmse_mm": 1.0}
            for d, m in (("H1", "M1"), ("H1", "M3"), ("X9", "M3"))]
    lines = table4_markdown(recs).splitlines()
    assert lines[:6] == ["| Dataset | Item | M1 | M3 |", "|---|---|---|---|",
                         "| H1 | Iteration | 4.0 ± 0.0 | 4.0 ± 0.0 |", "|  | Time/s | 0.5 ± 0 | 0.5 ± 0 |",
                         "| X9 | Iteration | – | 4.0 ± 0.0 |", "|  | Time/s | – | 0.5 ± 0 |"]
    assert lines[-5:] == ["| Dataset | Method | ours/s | paper/s | paper ÷ ours |", "|---|---|---|---|---|",
                          "| H1 | M1 | 0.5 | 75.8 | 152× |", "| H1 | M3 | 0.5 | 108.5 | 217× |",
                          "| X9 | M3 | 0.5 | – | – |"]


def test_table3_caption_says_what_is_scored() -> None:
    recs = [{"dataset": "H1", "method": "Before", "repeat": 0, "rmse_mm": 1.0, "mean_mm": 0.8, "max_mm": 2.0,
             "iterations": 0, "time_s": 0.1, "cpu_s": 0.1, "solve_time_s": 0.05, "train_rmse_mm": 1.0}]
    assert "metrics.test_all" in table3_markdown(recs) and "glitches included" in table3_markdown(recs)


def test_sim_run_scores_every_held_out_row(sim_run: tuple[int, Path]) -> None:
    """In the figure repeat the fits flag a held-out glitch that the 'Before' fit does not: the case in which
    Fig. 5 used to fail (before and after of different lengths). Scores keep every held-out row all the same."""
    _, out = sim_run
    recs = _records(out)
    h3 = {r["method"]: r for r in recs if (r["dataset"], r["repeat"]) == ("H3", 0)}
    assert any(r["n_test_glitches"] != h3["Before"]["n_test_glitches"] for r in h3.values())
    assert len({r["n_test"] for r in h3.values()}) == 1
    for r in recs:
        if r["n_test_glitches"]:  # the glitch is in RMSE/MAX, and not in the glitch-free RMSE
            assert r["rmse_without_glitches_mm"] < r["rmse_mm"], r


def test_held_out_residuals_are_metrics_test_all() -> None:
    """Fig. 5's per-row residuals (predicted from the result) are the rows metrics.test_all scores; the flagged
    rows are the held-out glitches metrics.test leaves out."""
    from robocal.bench.tasks import held_out_residuals
    from robocal.calibrate import CalibrationOptions, calibrate, split_indices
    from robocal.metrics import cable_metrics

    rig = make_rig(seed=5, glitch_rate=0.08, glitch_mm=10.0)
    ds, _ = rig.dataset(40, seed=5)
    opts = CalibrationOptions(test_fraction=0.3, seed=2, kinematics="nominal", drift="none", refit_all=False)
    res = calibrate(ds, rig.nominal, opts)
    _, test_idx = split_indices(ds, 0.3, 2)
    with pytest.raises(ValueError, match="refit on every sample"):
        held_out_residuals(calibrate(ds, rig.nominal, replace(opts, refit_all=True)), ds.subset(test_idx))
    got = held_out_residuals(res, ds.subset(test_idx))
    r, flagged = np.asarray(got["residual_mm"]), np.asarray(got["flagged"])
    assert r.size == res["n_test"] and flagged.sum() == res["metrics"]["glitches_left_out"]["test"] > 0
    for key, v in cable_metrics(r).items():
        assert v == pytest.approx(res["metrics"]["test_all"][key], rel=1e-6, abs=1e-9), key
    assert cable_metrics(r[~flagged])["rmse_mm"] == pytest.approx(res["metrics"]["test"]["rmse_mm"], rel=1e-6)


def test_png_export_without_chrome_writes_html_and_says_so(sim_run: tuple[int, Path], tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """No Chrome/Chromium for kaleido: one note, the interactive figures still written, no PNG."""
    from robocal.bench import BenchmarkRun
    from robocal_plots import write_benchmark_figures

    _, out = sim_run
    run = BenchmarkRun(_records(out), json.loads((out / "meta.json").read_text(encoding="utf-8")))
    monkeypatch.setenv("BROWSER_PATH", str(tmp_path / "no-such-chrome"))
    paths, notes = write_benchmark_figures(run, tmp_path)
    assert len(notes) == 1 and "PNG export skipped" in notes[0] and "chromium" in notes[0].lower(), notes
    assert sorted(paths) == ["fig3.html", "fig4.html", "fig5.html"] and not list(tmp_path.glob("*.png"))
