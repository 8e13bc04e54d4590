"""Pose planning (``robocal select``) at scale: time and memory for 480, 3,000 and 10,000 candidate poses.

Candidates are planned on the simulated HSR-JR680 rig (three planes, tool tilted up to ±20°); k = 20 poses per
plane are selected by O6 with the exchange optimiser (robocal.mcs.select, the one selection path). Each size runs
in a fresh process (peak resident memory from getrusage), three times; medians. Targets: 480 candidates ≤ 0.5 s
of work, 10,000 candidates ≤ 2 s and ≤ 300 MB. The whole command (Python start-up and imports included) is timed
too. Writes docs/benchmarks-planning.md.

    .venv/bin/python benchmarks/bench_planning.py
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy (an explicit setting in the environment wins)

import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-planning.md"
SIZES = (480, 3000, 9999)
K = 20

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
t0 = time.perf_counter()
from robocal.kinematics import PRESETS
from robocal.planning import plan_selection
t1 = time.perf_counter()
out = plan_selection(Path(sys.argv[1]), PRESETS["HSR-JR680"], k=int(sys.argv[2]))
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "work_s": t2 - t1, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "selected": len(out["selected_rows"]), "value": out["value"]}))
"""


def candidates(n: int, path: Path) -> None:
    from robocal.sim import make_rig

    rig = make_rig(0)
    q, lab = rig.plan_poses(n // 3, np.random.default_rng(1), tilt_deg=20.0)
    with path.open("w", encoding="utf-8") as f:
        f.write("q1,q2,q3,q4,q5,q6,plane\n")
        for qi, li in zip(q, lab, strict=True):
            f.write(",".join(f"{v:.6f}" for v in qi) + f",{li}\n")


def main() -> int:
    tmp = Path(tempfile.mkdtemp(prefix="robocal-bench-plan-"))
    rows = []
    for n in SIZES:
        path = tmp / f"c{n}.csv"
        candidates(n, path)
        runs, walls = [], []
        for _ in range(3):
            p = subprocess.run([sys.executable, "-c", CHILD, str(path), str(K)], capture_output=True, text=True,
                               cwd=REPO, timeout=600, check=True)
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "app.cli", "select", str(path), "--k", str(K), "--quiet",
                            "--out", str(tmp / "sel.json")], cwd=REPO, timeout=600, check=True, capture_output=True)
            walls.append(time.perf_counter() - t)
        work = statistics.median(r["work_s"] for r in runs)
        rss = statistics.median(r["rss_mb"] for r in runs)
        rows.append((n, work, rss, statistics.median(walls), runs[0]["selected"]))
        print(f"{n} candidates: work {work:.2f} s, peak {rss:.0f} MB, command {statistics.median(walls):.2f} s", flush=True)
    lines = [
        "## Pose planning at scale (benchmarks/bench_planning.py)",
        "",
        f"`robocal select CANDIDATES.csv --k {K}` (k per plane, O6, exchange) on candidates planned on the simulated "
        "HSR-JR680 rig; fresh process per run, medians of 3. `.venv/bin/python benchmarks/bench_planning.py`",
        "",
        "| candidates | selected | selection work (s) | peak memory (MB) | whole command incl. start-up (s) | target |",
        "|---|---|---|---|---|---|",
    ]
    for n, work, rss, wall, sel in rows:
        target = "≤ 0.5 s" if n == 480 else ("≤ 2 s, ≤ 300 MB" if n >= 9999 else "")
        lines.append(f"| {n} | {sel} | {work:.2f} | {rss:.0f} | {wall:.2f} | {target} |")
    lines.append("")
    md = "\n".join(lines)
    print(md)
    OUT.write_text(md + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
