"""Run every benchmark and assemble docs/benchmarks.md from their sections.

    make bench            # or: .venv/bin/python benchmarks/run_all.py [--only NAME ...] [--assemble-only]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from robocal.threads import blas_thread_env

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
# (script, section file it writes)
BENCHES = [
    ("bench_foundation.py", "benchmarks-foundation.md"),
    ("bench_selection.py", "benchmarks-selection.md"),
    ("bench_paper.py", "benchmarks-paper.md"),
    ("bench_capture.py", "benchmarks-capture.md"),
    ("bench_sessions.py", "benchmarks-sessions.md"),
    ("bench_app.py", "benchmarks-app.md"),
    ("bench_compensate.py", "benchmarks-compensate.md"),
    ("bench_io.py", "benchmarks-io.md"),
    ("bench_accuracy.py", "benchmarks-accuracy.md"),
    ("bench_planning.py", "benchmarks-planning.md"),
    ("bench_suite.py", "benchmarks-suite.md"),  # last: it runs the whole test suite on a fresh clone
]

HEADER = """# Benchmarks

Every figure below comes from a script in `benchmarks/` that anyone can rerun (`make bench` reruns all of them
and rewrites this file; each section names its own command). Machine: 2 cores, no GPU; medians unless stated.
Performance targets live here, never in unit tests.
"""


def assemble() -> None:
    parts = [HEADER]
    for script, section in BENCHES:
        path = DOCS / section
        if path.exists():
            parts.append(path.read_text(encoding="utf-8").strip() + "\n")
        else:
            parts.append(f"## {script}\n\nNot run yet: `.venv/bin/python benchmarks/{script}`.\n")
    (DOCS / "benchmarks.md").write_text("\n".join(parts), encoding="utf-8")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--assemble-only", action="store_true")
    args = ap.parse_args()
    env = blas_thread_env(1)
    rc = 0
    if not args.assemble_only:
        for script, _ in BENCHES:
            if args.only and script not in args.only and script.removesuffix(".py") not in args.only:
                continue
            if not (REPO / "benchmarks" / script).exists():
                continue
            print(f"== {script}", flush=True)
            rc |= subprocess.call([sys.executable, str(REPO / "benchmarks" / script)], cwd=REPO, env=env)
    assemble()
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
