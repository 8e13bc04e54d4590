"""Capture benchmark: 100 poses from the simulated rig through the real drivers (pymodbus RTU + line protocol).

Scenarios (the simulator runs as a separate process, ``robocal rig simulate``, as in a demo):

* ``no faults``: settle hold 0.02 s, robot move time 0.02 s; target ≤ 10 s for 100 poses;
* ``faults 0.05``: every fault kind (timeouts, CRC errors, garbage, unplug/replug, unstable readings) at rate
  0.05; target: every pose captured or explicitly marked failed, nothing lost, nothing duplicated.

Also the in-process variant (simulator threads in the capturing process). Medians of ``--repeat`` runs for the
no-fault case. Writes a markdown section to docs/benchmarks-capture.md (``--out``) and prints it.

    .venv/bin/python benchmarks/bench_capture.py [--repeat 3] [--out docs/benchmarks-capture.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers.capture import CsvFailureLog, CsvSink, capture_poses, load_captured_dataset  # noqa: E402
from drivers.config import RigConfig, build_rig, load_rig_config  # noqa: E402
from drivers.poses import plan_poses_for_config  # noqa: E402
from drivers.sim_server import SimulatedRigServer  # noqa: E402
from robocal.sim import make_rig  # noqa: E402

N_POSES = 100
SEED = 0
HOLD_S = 0.02
MOVE_S = 0.02


class SimProcess:
    """``python -m drivers.cli rig simulate`` in a subprocess; stopped with SIGTERM."""

    def __init__(self, workdir: Path, faults: float) -> None:
        self.config = workdir / "RIG.toml"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "drivers.cli", "rig", "simulate", "--seed", str(SEED), "--faults", str(faults),
             "--move-time", str(MOVE_S), "--config-out", str(self.config), "--dir", str(workdir / "dev")],
            cwd=REPO, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        t_end = time.monotonic() + 30
        while not self.config.exists():
            if time.monotonic() > t_end or self.proc.poll() is not None:
                raise RuntimeError("rig simulate did not start")
            time.sleep(0.05)

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=10)


def fast(cfg: RigConfig) -> RigConfig:
    return replace(cfg, capture=replace(cfg.capture, hold_s=HOLD_S))


def run_capture(cfg: RigConfig, session: Path) -> dict[str, Any]:
    poses = plan_poses_for_config(cfg, N_POSES, seed=0)
    sink = CsvSink(session / "samples.csv")
    fails = CsvFailureLog(session / "failures.csv")
    rig = build_rig(cfg)
    t0 = time.perf_counter()
    try:
        report = capture_poses(rig, poses, sink, fails, progress=False, log=lambda m: None)
    finally:
        elapsed = time.perf_counter() - t0
        rig.close()
        sink.close()
        fails.close()
    ids = [s.pose_id for s in CsvSink(session / "samples.csv", read_only=True).samples()]
    failed = [f.pose_id for f in CsvFailureLog(session / "failures.csv", read_only=True).failures()]
    for f in CsvFailureLog(session / "failures.csv", read_only=True).failures():
        print(f"  failed {f.pose_id} ({f.kind}, {f.attempts} attempts): {f.message}", file=sys.stderr)
    planned = {p.pose_id for p in poses}
    ds = load_captured_dataset(session)
    L, D = make_rig(SEED).true_readings(ds.q_deg, ds.plane)
    return {
        "elapsed": elapsed,
        "captured": len(ids),
        "failed": len(failed),
        "failed_kinds": Counter(f.kind for f in CsvFailureLog(session / "failures.csv", read_only=True).failures()),
        "duplicates": len(ids) - len(set(ids)),
        "lost": len(planned - set(ids) - set(failed)),
        "faults": report.fault_counts,
        "rms_L": float(np.sqrt(np.mean((ds.L_mm - L) ** 2))) if len(ds) else float("nan"),
        "rms_D": float(np.sqrt(np.mean((ds.D_mm - D) ** 2))) if len(ds) else float("nan"),
    }


def scenario_subprocess(faults: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-capture-") as tmp:
        sim = SimProcess(Path(tmp), faults)
        try:
            return run_capture(fast(load_rig_config(sim.config)), Path(tmp) / "session")
        finally:
            sim.stop()


def scenario_inprocess(faults: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-capture-") as tmp:
        with SimulatedRigServer(seed=SEED, faults=faults, move_time_s=MOVE_S) as srv:
            assert srv.config is not None
            return run_capture(fast(srv.config), Path(tmp) / "session")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(REPO / "docs" / "benchmarks-capture.md"))
    args = ap.parse_args()

    load0 = os.getloadavg()[0]
    clean = [scenario_subprocess(0.0) for _ in range(args.repeat)]
    inproc = [scenario_inprocess(0.0) for _ in range(args.repeat)]
    faulty = scenario_subprocess(0.05)
    t_clean = statistics.median(r["elapsed"] for r in clean)
    t_inproc = statistics.median(r["elapsed"] for r in inproc)
    ok_clean = t_clean <= 10.0 and all(r["captured"] == N_POSES for r in clean)
    ok_faulty = faulty["lost"] == 0 and faulty["duplicates"] == 0 and faulty["captured"] + faulty["failed"] >= N_POSES
    faults = ", ".join(f"{k} {v}" for k, v in sorted(faulty["faults"].items())) or "none"
    fkinds = ", ".join(f"{k} {v}" for k, v in sorted(faulty["failed_kinds"].items())) or "none"
    try:
        pymodbus_v = metadata.version("pymodbus")
    except metadata.PackageNotFoundError:
        pymodbus_v = "?"
    lines = [
        "## Capture from the simulated rig (benchmarks/bench_capture.py)",
        "",
        f"{N_POSES} poses (`rig poses` on seed {SEED}), simulator `rig simulate --seed {SEED} --move-time {MOVE_S}` in a "
        f"separate process, capture settle hold {HOLD_S} s, tolerances L 0.1 mm / D 0.03 mm / joints 0.001°, "
        "devices on ptys: cable and dial as Modbus RTU (pymodbus client), robot as the line protocol.",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, pymodbus {pymodbus_v}; load average {load0:.1f} at start, "
        f"{os.getloadavg()[0]:.1f} at the end (other jobs share the machine).",
        "",
        "| scenario | time (s) | s / pose | captured | failed | lost | duplicated | RMS L − truth (mm) | "
        "RMS D − truth (mm) | target |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| no faults, simulator subprocess (median of {args.repeat}) | {t_clean:.2f} | {t_clean / N_POSES:.3f} | "
        f"{clean[0]['captured']} | {clean[0]['failed']} | {clean[0]['lost']} | {clean[0]['duplicates']} | "
        f"{clean[0]['rms_L']:.4f} | {clean[0]['rms_D']:.4f} | ≤ 10 s: {'met' if ok_clean else 'NOT met'} |",
        f"| no faults, simulator in-process threads (median of {args.repeat}) | {t_inproc:.2f} | "
        f"{t_inproc / N_POSES:.3f} | {inproc[0]['captured']} | {inproc[0]['failed']} | {inproc[0]['lost']} | "
        f"{inproc[0]['duplicates']} | {inproc[0]['rms_L']:.4f} | {inproc[0]['rms_D']:.4f} | (info) |",
        f"| `--faults 0.05`, all kinds | {faulty['elapsed']:.2f} | {faulty['elapsed'] / N_POSES:.3f} | "
        f"{faulty['captured']} | {faulty['failed']} | {faulty['lost']} | {faulty['duplicates']} | "
        f"{faulty['rms_L']:.4f} | {faulty['rms_D']:.4f} | all accounted for: {'met' if ok_faulty else 'NOT met'} |",
        "",
        f"Faults retried in the 0.05 run: {faults}; poses marked failed by kind: {fkinds}. "
        "(Counts are failed requests seen by the drivers: one unplug costs several failed reconnects.)",
        "Per-reading noise is σ_L 0.02 mm, σ_D 0.005 mm; a sample is the mean of its settled run.",
        "",
    ]
    text = "\n".join(lines)
    Path(args.out).write_text(text, encoding="utf-8")
    print(text)
    return 0 if ok_clean and ok_faulty else 1


if __name__ == "__main__":
    sys.exit(main())
