"""Paper benchmark: run ``robocal benchmark`` (full Section IV protocol) and write docs/benchmarks-paper.md.

    .venv/bin/python benchmarks/bench_paper.py [--data ../shared/data/HSR-P.xlsx] [--out DIR] [--kinematics K]
                                               [--doc docs/benchmarks-paper.md] [--repeats 10] [--jobs 2]

The section reports the wall time of the whole run (target ≤ 180 s on 2 cores), the time per fit of each
method next to the paper's Table IV (target: at least 50× below), and M9 against the 'Before' row (nominal
kinematics with fitted set-up). The machine load at start and end is printed too: wall times on a shared
machine are only as good as the cores one gets, so the CPU time per fit is reported next to them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robocal.bench import (  # noqa: E402 - after the path set-up
    PAPER_TABLE4,
    BenchmarkOptions,
    BenchmarkRun,
    best_methods,
    run_benchmark,
    summarise,
    write_outputs,
)
from robocal_plots import write_benchmark_figures  # noqa: E402

HSRP = REPO.parent / "shared" / "data" / "HSR-P.xlsx"
WALL_TARGET_S = 180.0
SPEEDUP_TARGET = 50.0


def section(run: BenchmarkRun, level: str = "##") -> str:
    """The markdown section for docs/benchmarks.md."""
    m = run.meta
    nan3 = [float("nan")] * 3
    load = (m["machine"].get("load_average_start", nan3), m["machine"].get("load_average_end", nan3))
    s = summarise(run.records)
    dsets = list(m["protocol"]["datasets"])
    methods = [x["id"] for x in m["methods"]]
    wall = m["wall_time_s"]
    lines = [
        f"{level} Paper benchmark (`robocal benchmark`, Section IV protocol), kinematics "
        f"{m['options'].get('kinematics', 'auto')}",
        "",
        f"Command: `{m['command']}`  ",
        f"Machine: {m['machine']['cpus']} CPUs, Python {m['machine']['python']}; load average (1/5/15 min) "
        f"{'/'.join(f'{v:.1f}' for v in load[0])} at start, {'/'.join(f'{v:.1f}' for v in load[1])} at end.",
        "",
        f"- Whole benchmark: {m['n_fits']} fits ({len(methods)} methods × {len(dsets)} datasets × "
        f"{len(m['protocol']['seeds'])} repeats) plus {len(m['model_choices'])} model choices and Fig. 2: "
        f"**{wall:.1f} s wall** on {m['jobs']} workers (target ≤ {WALL_TARGET_S:.0f} s: "
        f"{'met' if wall <= WALL_TARGET_S else 'NOT met'}); {m['cpu_time_s']:.1f} s CPU over all processes "
        f"(≈ {m['cpu_time_s'] / max(m['jobs'], 1):.0f} s wall on {m['jobs']} otherwise idle cores).",
        f"- Model choice (shared per dataset and repeat): mean "
        f"{_mean([v['cpu_s'] for v in m['model_choices'].values()]):.2f} s CPU, "
        f"{_mean([v['time_s'] for v in m['model_choices'].values()]):.2f} s wall.",
        "",
        "Time per fit (mean over repeats of one `calibrate` call in a worker: wall, and CPU of that process) "
        "against Table IV. On a shared machine the wall time includes waiting for a core; the CPU time does not.",
        "",
        "| Method | Dataset | wall/s | CPU/s | paper/s | paper ÷ wall | paper ÷ CPU |",
        "|---|---|---|---|---|---|---|",
    ]
    ratios: list[tuple[float, float, str, str]] = []
    for meth in methods:
        for d in dsets:
            st = s.get((d, meth))
            paper = PAPER_TABLE4.get(d, {}).get(meth)
            if st is None:
                continue
            wall_fit, cpu_fit = st["time_s"][0], st["cpu_s"][0]
            if paper:
                ratios.append((paper[1] / wall_fit, paper[1] / cpu_fit, meth, d))
                lines.append(f"| {meth} | {d} | {wall_fit:.3g} | {cpu_fit:.3g} | {paper[1]:g} | "
                             f"{paper[1] / wall_fit:.0f}× | {paper[1] / cpu_fit:.0f}× |")
            else:
                lines.append(f"| {meth} | {d} | {wall_fit:.3g} | {cpu_fit:.3g} | – | – | – |")
    if ratios:
        rw, _, mw, dw = min(ratios)
        rc, mc, dc = min((r[1], r[2], r[3]) for r in ratios)
        ok_w = all(r[0] >= SPEEDUP_TARGET for r in ratios)
        ok_c = all(r[1] >= SPEEDUP_TARGET for r in ratios)
        lines += ["", f"Smallest speed-up against the paper: by wall time {mw} on {dw}, {rw:.0f}×; by CPU time {mc} on "
                  f"{dc}, {rc:.0f}× (target ≥ {SPEEDUP_TARGET:.0f}× for every method: "
                  f"{'met' if ok_w else 'NOT met'} by wall time, {'met' if ok_c else 'NOT met'} by CPU time)."]
    lines += ["", "M9 (MCS + AMPC) against 'Before' (nominal kinematics, set-up fitted) and M8 (AMPC on all "
              "training samples), held-out RMSE / mm (every held-out row, `metrics.test_all`):", "",
              "| Dataset | Before | M8 | M9 | M9 − Before | best method |", "|---|---|---|---|---|---|"]
    best = best_methods(run.records)
    for d in dsets:
        b = s.get((d, "Before"), {}).get("rmse_mm")
        m8 = s.get((d, "M8"), {}).get("rmse_mm")
        m9 = s.get((d, "M9"), {}).get("rmse_mm")
        bm = best.get(d)
        lines.append(f"| {d} | {_pm(b)} | {_pm(m8)} | {_pm(m9)} | "
                     f"{(m9[0] - b[0]):+.3f} | " if b and m9 else f"| {d} | {_pm(b)} | {_pm(m8)} | {_pm(m9)} | – | ")
        lines[-1] += f"{', '.join(bm[0])} {bm[1]:.3f} ± {bm[2]:.3f} |" if bm else "– |"
    kin = sorted({v["kinematics"] for v in m["model_choices"].values()})
    lines += ["", f"Kinematic model used (shared model choice): {', '.join(kin)}.", ""]
    if m.get("skipped"):
        lines += ["Skipped: " + "; ".join(m["skipped"]), ""]
    if m.get("errors"):
        lines += [f"{len(m['errors'])} task(s) failed (see meta.json).", ""]
    return "\n".join(lines)


def _mean(v: list[float]) -> float:
    return sum(v) / len(v) if v else float("nan")


def _pm(v: tuple[float, float] | None) -> str:
    return f"{v[0]:.3f} ± {v[1]:.3f}" if v else "–"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(HSRP))
    ap.add_argument("--out", default=str(Path(os.environ.get("TMPDIR", "/tmp")) / "robocal-bench-paper"))
    ap.add_argument("--doc", default=str(REPO / "docs" / "benchmarks-paper.md"))
    ap.add_argument("--kinematics", default="auto,identifiable",
                    help="comma-separated kinematic models, one run each (default auto,identifiable: the CV choice, "
                         "and the identifiable DH subset forced so that the solvers have something to do)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--from-dir", default=None, help="only re-render the section from an earlier run's DIR")
    args = ap.parse_args(argv)
    if args.from_dir:
        texts = []
        for d in args.from_dir.split(","):
            p = Path(d)
            texts.append(section(BenchmarkRun(json.loads((p / "results.json").read_text(encoding="utf-8")),
                                              json.loads((p / "meta.json").read_text(encoding="utf-8")))))
        return _write(args.doc, texts)
    if not Path(args.data).exists():
        print(f"bench_paper: {args.data} not found; skipped (place HSR-P.xlsx there to run it)", file=sys.stderr)
        return 0
    texts, failed = [], 0
    t0 = time.perf_counter()
    for kin in [k.strip() for k in args.kinematics.split(",") if k.strip()]:
        out = str(Path(args.out) / kin)
        opts = BenchmarkOptions(data=args.data, out=out, kinematics=kin, repeats=args.repeats, jobs=args.jobs,
                                figures=not args.no_figures)
        run = run_benchmark(opts, progress=lambda n, kin=kin: tqdm(total=n, desc=f"bench_paper {kin}", file=sys.stderr))
        write_outputs(run, out, write_benchmark_figures)
        texts.append(section(run))
        failed += len(run.meta["errors"])
    _write(args.doc, texts)
    print(f"bench_paper: {time.perf_counter() - t0:.1f} s; wrote {args.doc} and {args.out}", file=sys.stderr)
    return 1 if failed else 0


def _write(doc: str, texts: list[str]) -> int:
    text = "\n".join(texts)
    Path(doc).write_text(text + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
