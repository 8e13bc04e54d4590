"""App targets, measured by the Playwright end-to-end run in Debian's Chromium: launch to health, step response,
live plot rate, HSR-P calibration after the click. Writes docs/benchmarks-app.md.

    .venv/bin/python benchmarks/bench_app.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from robocal.threads import blas_thread_env

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "benchmarks-app.md"


def main() -> int:
    with tempfile.TemporaryDirectory() as d:
        tfile = Path(d) / "timings.json"
        env = dict(blas_thread_env(1), ROBOCAL_E2E_TIMINGS=str(tfile))
        rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "e2e",
                              "tests/e2e"], cwd=REPO, env=env)
        t = json.loads(tfile.read_text()) if tfile.exists() else {}
    load = os.getloadavg()

    def fmt(v: object) -> str:
        if isinstance(v, dict):
            return ", ".join(f"{k} {val}" for k, val in v.items())
        return str(v)

    rows = [
        ("App ready (health ok) after launch", "≤ 10 s", t.get("launch_to_health_s")),
        ("Each wizard step: click Next → page drawn (s)", "≤ 1 s", t.get("step_response_s")),
        ("Live convergence plot refresh during a solve (Hz)", "≥ 2 Hz", t.get("live_plot_refresh_hz")),
        ("Full HSR-P calibration (AMPC), click → done (s)", "≤ 5 s", t.get("hsrp_ampc_click_to_done_s")),
        ("Full HSR-P calibration (LM), click → done (s)", "≤ 5 s", t.get("hsrp_lm_click_to_done_s")),
        ("HSR-P upload (s)", "—", t.get("hsrp_upload_s")),
        ("90 simulated samples, MCS + AMPC, click → done (s)", "—", t.get("calibration_90_samples_mcs_click_to_done_s")),
    ]
    lines = ["## App (benchmarks/bench_app.py: the Playwright end-to-end run in Chromium)", "",
             f"Command: `.venv/bin/python benchmarks/bench_app.py`; e2e exit code {rc}; load average at the end "
             f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}. The HSR-P click-to-done time includes the model choice when "
             "it was not finished in the background yet (it starts at upload).", "",
             "| target | goal | measured |", "|---|---|---|"]
    lines += [f"| {name} | {goal} | {fmt(v) if v is not None else 'not measured'} |" for name, goal, v in rows]
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
