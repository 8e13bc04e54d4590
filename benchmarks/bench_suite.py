"""Wall time of the test suite on a fresh clone, as CI runs it (issue 12.7).

Clones the committed tree (HEAD) into a temporary folder and runs `.ci/run` there (= `make test`: venv, install,
lint, pytest), timing each phase from the make output; the pytest line ("N passed in S s") gives the suite's own
time. Writes docs/benchmarks-suite.md.

    .venv/bin/python benchmarks/bench_suite.py [--keep]
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-suite.md"
BEFORE_S = 355.0  # the suite's wall time on a fresh clone when issue 12 was filed
BEFORE_TESTS = 521  # tests then (issue 14 item 20: "1 failed, 520 passed")
SERIAL_S, SERIAL_TESTS, SERIAL_AT = 562.0, 1273, "68420ab"  # the last fresh-clone run on one process (this script)


def load() -> str:
    return " / ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--keep", action="store_true", help="keep the clone")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="robocal-suite-"))
    clone = tmp / "robocal"
    subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
    shared = REPO.parent / "shared"
    if shared.exists() and not (tmp / "shared").exists():
        (tmp / "shared").symlink_to(shared)  # ../shared/data/HSR-P.xlsx, as next to the real checkout
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["CI"] = "true"
    load0 = load()
    t0 = time.perf_counter()
    marks: dict[str, float] = {}
    lines: list[str] = []
    pytest_cmd = ""
    proc = subprocess.Popen(["bash", ".ci/run"], cwd=clone, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        now = time.perf_counter() - t0
        if "ruff check" in line and "lint" not in marks:
            marks["lint"] = now
        if "-m pytest" in line and "pytest" not in marks:
            marks["pytest"] = now
            pytest_cmd = line.strip()
    rc = proc.wait()
    total = time.perf_counter() - t0
    (tmp / "make-test.log").write_text("".join(lines), encoding="utf-8")  # kept with --keep
    failed = [ln.strip() for ln in lines if ln.startswith(("FAILED ", "ERROR "))]
    load1 = load()
    m = None
    for line in reversed(lines):
        m = re.search(r"(\d+) passed.*? in ([\d.]+)s", line)
        if m:
            break
    summary = m.string.strip() if m else (lines[-1].strip() if lines else "")
    n_passed, pytest_s = (int(m.group(1)), float(m.group(2))) if m else (0, float("nan"))
    install_s = marks.get("lint", float("nan"))
    lint_s = marks.get("pytest", float("nan")) - install_s
    md = "\n".join([
        "## Test suite on a fresh clone (benchmarks/bench_suite.py)",
        "",
        f"Measured {date.today().isoformat()} on {os.cpu_count()} cores ({platform.machine()}), Python "
        f"{platform.python_version()}; commit {head} cloned afresh and `.ci/run` (= `make test`) run in it; load "
        f"average {load0} at the start, {load1} at the end. `.venv/bin/python benchmarks/bench_suite.py`",
        "",
        "| phase | wall time (s) |",
        "|---|---:|",
        f"| venv + install (incl. chromium check) | {install_s:.0f} |",
        f"| lint (ruff, mypy) | {lint_s:.0f} |",
        f"| pytest ({n_passed} tests passed) | {pytest_s:.0f} |",
        f"| total `make test` | {total:.0f} |",
        "",
        f"Exit status {rc}; pytest's last line: `{summary}`. When issue 12 was filed the suite took ≈ {BEFORE_S:.0f} s "
        f"with {BEFORE_TESTS} tests; pytest now takes {pytest_s / BEFORE_S:.2f}× that for {n_passed / BEFORE_TESTS:.1f}× the "
        f"tests ({pytest_s / max(n_passed, 1):.2f} s per test, then {BEFORE_S / BEFORE_TESTS:.2f} s).",
        "",
        *([f"Failed: {'; '.join(f'`{f}`' for f in failed)}", ""] if failed else []),
        f"pytest ran as `{pytest_cmd.replace('.venv/bin/python', 'python')}`. The last run on one process took "
        f"{SERIAL_S:.0f} s for {SERIAL_TESTS} tests (commit {SERIAL_AT}): now {pytest_s / SERIAL_S:.2f}× that. The "
        "machine is shared with other work: the load averages above say how busy it was.",
        "",
    ])
    print(md)
    if not args.no_write:
        OUT.write_text(md, encoding="utf-8")
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
