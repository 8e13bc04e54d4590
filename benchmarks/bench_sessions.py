"""Session archive and Rerun recording benchmark.

A 2,400-sample session with 9 solver runs (50 iterations each, residuals per sample): listing time (target
≤ 0.2 s), recording size (target ≤ 20 MB); and the recording overhead of a 480-sample run (log_setup +
log_samples + 20 iterations + result + close), to compare with the LM time. Medians of ``--repeat`` runs.
Writes a markdown section to docs/benchmarks-sessions.md (``--out``).

    .venv/bin/python benchmarks/bench_sessions.py [--repeat 7] [--out docs/benchmarks-sessions.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robocal.kinematics import PRESETS, fk  # noqa: E402
from robocal.solvers.base import IterationRecord  # noqa: E402
from sessions import store  # noqa: E402
from sessions.recorder import Recorder  # noqa: E402

ROBOT = PRESETS["HSR-JR680"]
PLANES = [
    {"label": "P1", "normal": [0.0, 0.0, 1.0], "offset_mm": 150.0},
    {"label": "P2", "normal": [1.0, 0.0, 0.0], "offset_mm": 1700.0},
    {"label": "P3", "normal": [0.0, 1.0, 0.0], "offset_mm": -900.0},
]
ANCHORS = [
    {"planes": ["P1"], "position_mm": [1300.0, 0.0, 0.0], "cable_offset_mm": 0.0},
    {"planes": ["P2", "P3"], "position_mm": [1500.0, -700.0, 600.0], "cable_offset_mm": 0.0},
]


def median_time(fn: Callable[[], Any], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = ROBOT.home_deg + rng.normal(0.0, 15.0, (n, 6))
    tcp = fk(ROBOT, q)[:, :3, 3]
    plane = np.array(["P1", "P2", "P3"])[np.arange(n) % 3]
    anchor = np.where((plane == "P1")[:, None], ANCHORS[0]["position_mm"], ANCHORS[1]["position_mm"])
    L = np.linalg.norm(tcp - anchor, axis=1)
    D = rng.normal(0.0, 0.5, n)
    return q, L, D, plane, tcp


def history(n_iter: int, rng: np.random.Generator) -> list[IterationRecord]:
    cost = 1e4 * np.exp(-np.arange(n_iter) / 8.0) + rng.uniform(0, 1, n_iter)
    return [
        IterationRecord(
            nit=k,
            cost=float(cost[k]),
            block_rms={"cable": float(np.sqrt(cost[k]) / 50), "plane": float(np.sqrt(cost[k]) / 80)},
            step=float(1.0 / (k + 1)),
            time_s=0.02 * k,
            extra={"mu": float(10.0 ** (-k / 10))},
        )
        for k in range(n_iter)
    ]


def result(n: int, hist: list[IterationRecord], rng: np.random.Generator) -> dict[str, Any]:
    return {
        "method": "lm",
        "dh": ROBOT.to_dict()["dh"],
        "anchors": ANCHORS,
        "planes": PLANES,
        "fixed_parameters": [{"name": "theta1", "reason": "base rotation"}, {"name": "d1", "reason": "plane offset"}],
        "metrics": {k: {"rmse_mm": 0.1, "mean_mm": 0.08, "max_mm": 0.3} for k in ("before", "train", "test")},
        "iterations": len(hist) - 1,
        "time_s": 1.0,
        "data_issues": [],
        "history": [h.to_dict() for h in hist],
        "residuals": {"before": rng.normal(0, 2, n).tolist(), "after": rng.normal(0, 0.1, n).tolist()},
    }


def build_big(root: Path, n: int, runs: int, n_iter: int) -> tuple[store.Session, float]:
    s = store.create_session(root, session_id="big", robot=ROBOT, planes=PLANES, anchors=ANCHORS, operator="bench")
    q, L, D, plane, _ = samples(n, 1)
    t0 = time.perf_counter()
    for i in range(n):
        store.append_sample(s, q[i], L[i], D[i], plane[i], timestamp=1.7e9 + i, source="sim", pose_id=f"p{i:05d}")
    append_s = (time.perf_counter() - t0) / n
    rng = np.random.default_rng(2)
    for r in range(runs):
        store.save_result(s, f"run{r + 1}", result(n, history(n_iter, rng), rng))
    store.save_selection(
        s, {"indices": list(range(0, n, 5)), "k": list(range(1, 101)), "values": np.linspace(0.1, 0.9, 100).tolist()}
    )
    return s, append_s


def overhead_480(root: Path, k: int) -> float:
    s = store.create_session(root, session_id=f"r480-{k}", robot=ROBOT, planes=PLANES, anchors=ANCHORS)
    q, L, D, plane, tcp = samples(480, 10 + k)
    for i in range(480):
        store.append_sample(s, q[i], L[i], D[i], plane[i], timestamp=1.7e9 + i)
    ds = store.samples_dataset(s)
    rng = np.random.default_rng(k)
    hist = history(21, rng)
    res = result(480, hist, rng)
    t = time.perf_counter()
    rec = Recorder(s, replay=False)
    rec.log_setup(ROBOT, PLANES, ANCHORS)
    rec.log_samples(ds, tcp)
    for h in hist:
        rec.log_iteration("lm", h)
    rec.log_result("lm", res)
    rec.close()
    dt = time.perf_counter() - t
    assert rec.errors == 0
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--samples", type=int, default=2400)
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--copies", type=int, default=20, help="extra copies of the big session for a scaling figure")
    ap.add_argument("--out", default=str(REPO / "docs" / "benchmarks-sessions.md"), help="'' to only print")
    args = ap.parse_args()
    warnings.simplefilter("error")
    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="robocal-bench-sessions-"))
    try:
        root = tmp / "data"
        big, append_s = build_big(root, args.samples, args.runs, args.iterations)
        folder_mb = sum(p.stat().st_size for p in big.path.rglob("*") if p.is_file()) / 1e6
        entries = store.list_sessions(root)
        assert len(entries) == 1 and entries[0]["n_samples"] == args.samples and len(entries[0]["runs"]) == args.runs
        t_list = median_time(lambda: store.list_sessions(root), args.repeat)
        t_dataset = median_time(lambda: store.samples_dataset(big), args.repeat)
        t_open = median_time(lambda: store.resume_session("big", root), args.repeat)

        rec_times = []
        for _ in range(max(3, args.repeat // 2)):
            t = time.perf_counter()
            rec = Recorder(big)  # full replay: setup, 2,400 samples, selection, 9 results with histories
            rec.close()
            rec_times.append(time.perf_counter() - t)
            assert rec.errors == 0
        t_replay = statistics.median(rec_times)
        rrd_mb = big.recording_path.stat().st_size / 1e6

        for c in range(args.copies):
            shutil.copytree(big.path, root / "sessions" / f"copy{c:03d}")
        t_list_many = median_time(lambda: store.list_sessions(root), args.repeat)

        t_480 = statistics.median(overhead_480(root, k) for k in range(args.repeat))

        s_it = store.create_session(root, session_id="iter")
        with Recorder(s_it, replay=False) as rec:
            rng = np.random.default_rng(5)
            hs = history(200, rng)
            t = time.perf_counter()
            for h in hs:
                rec.log_iteration("lm", h)
            t_iter = (time.perf_counter() - t) / len(hs)
            q, L, D, plane, tcp = samples(200, 7)
            rec.log_setup(ROBOT, PLANES, ANCHORS)
            t = time.perf_counter()
            for i in range(200):
                rec.log_sample(i, q[i], L[i], D[i], plane[i])
            t_sample = (time.perf_counter() - t) / 200
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    def ok(v: float, limit: float) -> str:
        return "✅" if v <= limit else "❌"

    lines = [
        "## Sessions and Rerun recording (`benchmarks/bench_sessions.py`)",
        "",
        f"Measured {time.strftime('%Y-%m-%d')} with `.venv/bin/python benchmarks/bench_sessions.py` on "
        f"{os.cpu_count()} cores ({platform.machine()}), Python {platform.python_version()}, "
        f"rerun-sdk {metadata.version('rerun-sdk')}, pandas {metadata.version('pandas')}; load average at start "
        f"{' / '.join(f'{x:.2f}' for x in load0)} (the machine was shared). Wall-clock medians of {args.repeat} runs "
        f"(recording rebuild: {len(rec_times)} runs); data in a temp folder on the local disk.",
        "",
        f"Session: {args.samples} samples, {args.runs} solver runs × {args.iterations} iterations "
        f"(results with history and per-sample residuals), a selection; folder {folder_mb:.2f} MB without the recording.",
        "",
        "| figure | value | target |",
        "|---|---:|---:|",
        f"| `list_sessions` (1 session) | {t_list * 1e3:.2f} ms | ≤ 200 ms {ok(t_list, 0.2)} |",
        f"| `list_sessions` ({args.copies + 1} such sessions) | {t_list_many * 1e3:.2f} ms | — |",
        f"| `recording.rrd` size (full session) | {rrd_mb:.2f} MB | ≤ 20 MB {ok(rrd_mb, 20.0)} |",
        f"| rebuild the recording from the session files (`Recorder(session)` + `close`) | {t_replay:.3f} s | — |",
        f"| recording overhead, 480-sample run (setup + samples + 21 iterations + result + close) | {t_480:.3f} s "
        "| compare with LM time |",
        f"| `log_iteration` (live, per iteration) | {t_iter * 1e3:.3f} ms | — |",
        f"| `log_sample` (live, per sample) | {t_sample * 1e3:.3f} ms | — |",
        f"| `append_sample` (lock + write + fsync, per sample, {args.samples} appends) | {append_s * 1e3:.3f} ms | — |",
        f"| `samples_dataset` ({args.samples} rows) | {t_dataset * 1e3:.2f} ms | — |",
        f"| `resume_session` (lock + incremental scan) | {t_open * 1e3:.2f} ms | — |",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")  # a section; benchmarks/run_all.py assembles docs/benchmarks.md
        print(f"written to {out}")
    return 0 if t_list <= 0.2 and rrd_mb <= 20.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
