"""Bounded cost of refusing bad files (issue 14 item 9): every file within the 50 MB limit that robocal.io refuses
is refused in ≤ 1 s. Writes docs/benchmarks-io.md.

    .venv/bin/python benchmarks/bench_io.py [--quick]

Each case is loaded in a fresh subprocess (so its peak memory is its own): wall-clock median of the repeats of
``load_dataset(path)`` (file read included) and the process's peak RSS above the one after imports.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from robocal.threads import blas_thread_env

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-io.md"
HEADER = "q1,q2,q3,q4,q5,q6,L,D,plane"
TARGET_S = 1.0

CHILD = r"""
import json, resource, sys, time
from robocal.io import DataFormatError, load_candidates, load_dataset
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
path, reader, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3])
load = load_candidates if reader == "candidates" else load_dataset
times, outcome = [], ""
for _ in range(repeat):
    t = time.perf_counter()
    try:
        ds = load(path)
        outcome = f"accepted: {len(ds)} rows"
    except DataFormatError as e:
        outcome = "refused: " + str(e)
    times.append(time.perf_counter() - t)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"times": times, "outcome": outcome, "peak_mb": (peak - base) / 1024}))
"""


def rows(n: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-100, 100, (n, 6))
    L = rng.uniform(100, 900, n)
    D = rng.uniform(-5, 5, n)
    return [",".join([*(f"{v:.4f}" for v in q[i]), f"{L[i]:.4f}", f"{D[i]:.4f}", "P1"]) for i in range(n)]


def build(d: Path, quick: bool) -> list[tuple[str, Path, str, bool]]:
    """(label, file, reader, expected refused) per case."""
    n_big = 60_000 if quick else 600_000
    body = rows(n_big)
    cases: list[tuple[str, Path, str, bool]] = []

    def text(name: str, content: str | bytes) -> Path:
        p = d / name
        p.write_bytes(content.encode() if isinstance(content, str) else content)
        return p

    wide = ",".join(f"c{j}" for j in range(100_000))
    cases.append(("100k columns (header + 1 row)", text("wide100k.csv", wide + "\n" + ",".join(["1"] * 100_000) + "\n"),
                  "dataset", True))
    wide20 = HEADER + "".join(f",x{j}" for j in range(20_000))
    cases.append(("20k columns, 50 rows", text("wide20k.csv", wide20 + "\n" + "\n".join(
        r + ",0" * 20_000 for r in body[:50]) + "\n"), "dataset", True))
    cases.append(("20k columns, candidate file", text("cand20k.csv", "q1,q2,q3,q4,q5,q6" + "".join(
        f",x{j}" for j in range(20_000)) + "\n"), "candidates", True))
    cases.append(("first data row of 100k fields", text("ragged1.csv", HEADER + "\n" + ",".join(["1"] * 100_000) + "\n"
                                                         + "\n".join(body[:1000]) + "\n"), "dataset", True))
    big = HEADER + "\n" + "\n".join(body) + "\n"
    cases.append(("valid file (reference, not refused)", text("valid.csv", big), "dataset", False))
    cases.append(("every value not a number", text("garbage.csv", big.replace(".", "x")),
                  "dataset", True))
    cases.append(("ragged last row", text("raggedlast.csv", big + "1,2,3,4,5,6,7,8,P1,9\n"), "dataset", True))
    cases.append(("missing column D", text("missing.csv", big.replace(HEADER, HEADER.replace(",D,", ",E,"), 1)),
                  "dataset", True))
    limit = d / "over.csv"
    with open(limit, "wb") as fh:
        fh.write((HEADER + "\n").encode())
        fh.truncate(50_000_001)
    cases.append(("50 MB + 1 byte", limit, "dataset", True))
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    assert ws is not None
    ws.append(HEADER.split(",")[:8])
    ws.cell(row=2, column=16384, value=1.0)  # column XFD: the sheet is 16384 columns wide
    xl = d / "wide.xlsx"
    wb.save(xl)
    cases.append(("XLSX sheet 16384 columns wide", xl, "dataset", True))
    return cases


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeat = 1 if args.quick else 3
    env = blas_thread_env(1)  # the children measured with one BLAS thread, whatever this process has
    load0 = os.getloadavg()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for label, path, reader, refused in build(d, args.quick):
            out = subprocess.run([sys.executable, "-c", CHILD, str(path), reader, str(repeat)], cwd=REPO, env=env,
                                 capture_output=True, text=True, timeout=900, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            r.update(label=label, size_mb=path.stat().st_size / 1e6, expect_refused=refused)
            results.append(r)
            print(f"{label}: {statistics.median(r['times']):.3f} s, {r['outcome'][:90]}", flush=True)
    load1 = os.getloadavg()
    lines = [
        "## Refusing bad files (benchmarks/bench_io.py)",
        "",
        f"Measured {time.strftime('%Y-%m-%d')} with `.venv/bin/python benchmarks/bench_io.py"
        f"{' --quick' if args.quick else ''}` on {os.cpu_count()} cores ({platform.machine()}), Python "
        f"{platform.python_version()}; load average {load0[0]:.2f} at the start, {load1[0]:.2f} at the end (above "
        f"1: the machine was shared). Each case in a fresh process: wall-clock median of {repeat} `load_dataset` calls "
        "(file read included), peak RSS above the process after imports. Target: every refused file within the "
        f"50 MB limit refused in ≤ {TARGET_S:g} s (before this change: 178 s and 1.3 GB for the 100k-column file).",
        "",
        "| file | size (MB) | time (s) | peak memory (MB) | outcome | target |",
        "|---|---:|---:|---:|---|---|",
    ]
    ok_all = True
    for r in results:
        t = statistics.median(r["times"])
        refused = r["outcome"].startswith("refused")
        ok = (t <= TARGET_S) if r["expect_refused"] else not refused
        ok_all &= ok and refused == r["expect_refused"]
        outcome = r["outcome"].replace("|", "\\|")
        outcome = outcome if len(outcome) <= 110 else outcome[:107] + "..."
        mark = ("met" if ok else "MISSED") if r["expect_refused"] else "(reference)"
        lines.append(f"| {r['label']} | {r['size_mb']:.2f} | {t:.3f} | {r['peak_mb']:.0f} | {outcome} | {mark} |")
    ref = next((statistics.median(r["times"]) for r in results if not r["expect_refused"]), None)
    lines += ["", "All refused files met the target." if ok_all else "Some targets were missed (see the table).", ""]
    if ref is not None:
        lines += ["Shapes (size, width, missing or repeated columns) are refused before any cell is parsed, a ragged row as soon as the CSV reader reaches it (no second parse). A file refused for its "
                  "content (every row invalid) needs every cell parsed: it costs a fraction of loading a valid file "
                  f"of the same size ({ref:.1f} s here), and under load it can exceed the {TARGET_S:g} s target for "
                  "files of 40 MB.", ""]
    OUT.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {OUT.relative_to(REPO)}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
