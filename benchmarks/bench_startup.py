"""Start-up of ``robocal calibrate`` (issue 21.9): the command's wall time against the plain fit's process.

On the CSV files of benchmarks/bench_accuracy.py (its rig, seeds 0..S-1, clean / 2 % / 5 % glitches), each run
as bench_accuracy runs it: ``robocal calibrate DATA.csv --robot R --out R.json --quiet`` (default flags) and
``benchmarks/plain_fit.py DATA.csv`` (the plain SciPy fit as its own process: start-up, imports, CSV read, fit).
With ``--before DIR`` (another checkout, e.g. ``git worktree add /tmp/before <commit>``) that checkout's command
runs too. The commands take turns (the order rotates every repeat), so a load from other jobs falls on each alike;
medians per file, then the median over files. Last, the heaviest top-level imports of each command
(``python -X importtime``, one run).

    .venv/bin/python benchmarks/bench_startup.py [--before DIR] [--seeds 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_accuracy import CONDITIONS, data_for, rig_for, write_csv  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _env(tree: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}  # as installed: bytecode cached
    return {**env, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": env.get("OPENBLAS_NUM_THREADS", "1")}


def command(kind: str, tree: Path, csv: Path, robot: str, out: Path) -> list[str]:
    if kind == "plain":
        return [sys.executable, str(REPO / "benchmarks" / "plain_fit.py"), str(csv), "--robot", robot, "--out",
                str(out / "plain.json")]
    return [sys.executable, "-m", "app.cli", "calibrate", str(csv), "--robot", robot, "--out",
            str(out / f"R-{kind}.json"), "--quiet"]


def timed(cmd: list[str], tree: Path) -> float:
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} failed: {p.stderr.strip()}")
    return wall


def heaviest_imports(cmd: list[str], tree: Path, n: int = 6) -> str:
    """The ``n`` top-level imports of the command taking longest (cumulative ms, ``-X importtime``)."""
    p = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], cwd=tree, env=_env(tree), capture_output=True,
                       text=True, timeout=600)
    top = []
    for line in p.stderr.splitlines():
        parts = line.split("|")
        if line.startswith("import time:") and len(parts) == 3 and parts[1].strip().isdigit():
            name = parts[2].rstrip()
            if len(name) - len(name.lstrip()) == 1:
                top.append((int(parts[1]) / 1000, name.strip()))
    return ", ".join(f"{m} {ms:.0f}" for ms, m in sorted(top, reverse=True)[:n])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", type=Path, help="another checkout whose robocal calibrate runs too")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    trees = {"plain": REPO, "after": REPO, **({"before": args.before.resolve()} if args.before else {})}
    kinds = list(trees)
    tmp = Path(tempfile.mkdtemp(prefix="robocal-bench-startup-"))
    per_file: dict[str, dict[str, float]] = {}
    for seed in range(args.seeds):
        for name, rate in CONDITIONS:
            rig = rig_for(seed, rate)
            csv = tmp / f"s{seed}-{rate}.csv"
            write_csv(data_for(rig, seed)[0], csv)
            walls: dict[str, list[float]] = {k: [] for k in kinds}
            for r in range(args.repeats):
                for kind in kinds[r % len(kinds):] + kinds[:r % len(kinds)]:
                    walls[kind].append(timed(command(kind, trees[kind], csv, rig.nominal.name, tmp), trees[kind]))
            per_file[f"seed {seed} {name}"] = {k: statistics.median(v) for k, v in walls.items()}
            print(f"seed {seed} {name:12s} " + " ".join(f"{k} {statistics.median(v):.2f}" for k, v in walls.items()),
                  flush=True)
    med = {k: statistics.median(f[k] for f in per_file.values()) for k in kinds}
    ratio = {k: statistics.median(f[k] / f["plain"] for f in per_file.values()) for k in kinds if k != "plain"}
    rows = ["| command | wall time, median (s) | / the plain fit's process, median per file | heaviest imports (ms) |",
            "|---|---|---|---|"]
    csv0 = tmp / "s0-0.0.csv"
    for k in kinds:
        label = {"plain": "plain fit (process)", "after": "robocal calibrate (this checkout)",
                 "before": f"robocal calibrate ({args.before})"}[k]
        imports = heaviest_imports(command(k, trees[k], csv0, rig_for(0, 0.0).nominal.name, tmp), trees[k])
        rows.append(f"| {label} | {med[k]:.2f} | {'—' if k == 'plain' else f'{ratio[k]:.2f}×'} | {imports} |")
    load = os.getloadavg()[0]
    print(f"\n{len(per_file)} files × {args.repeats} repeats, load average {load:.1f} at the end "
          f"({os.cpu_count()} cores)\n")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
