"""CLI subcommands of the drivers: ``devices list|read``, ``rig simulate|poses``, ``capture``.

Hooked into ``robocal`` by ``robocal.cli`` (``add_subparsers`` + ``run``); also runnable standalone:
``python -m drivers.cli devices list``. Exit codes: 0 ok, 2 bad input (a RIG.toml, pose file or argument that is
wrong, a device that cannot be opened, a session another capture is writing into: one line ``error: …`` on
stderr), 1 a device of ``devices read`` did not answer, 3 capture finished with failed poses (listed in
failures.csv), 130 capture stopped (Ctrl-C / SIGTERM / stdin closed; run again to resume).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from robocal.kinematics import DEFAULT_ROBOT

from .base import DeviceFault
from .config import FAULT_KINDS, RigConfigError, build_rig, load_rig_config

COMMANDS = ("devices list", "devices read", "rig simulate", "rig poses", "capture")


def add_subparsers(subparsers: Any) -> None:
    """Register ``devices``, ``rig`` and ``capture`` on an argparse subparsers object; ``run(args)`` executes."""
    dev = subparsers.add_parser("devices", help="serial ports and one reading of each rig device")
    dsub = dev.add_subparsers(dest="devices_command", metavar="{list,read}")
    dsub.required = True
    p = dsub.add_parser("list", help="list serial ports (serial.tools.list_ports)")
    p.set_defaults(drivers_command="devices list")
    p = dsub.add_parser("read", help="one reading of each device of a rig")
    p.add_argument("--rig", required=True, metavar="RIG.toml", help="rig configuration")
    p.set_defaults(drivers_command="devices read")

    rig = subparsers.add_parser("rig", help="simulated rig and pose planning")
    rsub = rig.add_subparsers(dest="rig_command", metavar="{simulate,poses}")
    rsub.required = True
    p = rsub.add_parser("simulate", help="serve a simulated rig on ptys until stopped (Ctrl-C / SIGTERM)")
    p.add_argument("--seed", type=int, default=0, help="seed of the hidden true robot (robocal.sim.make_rig: random DH errors and "
                   "0.2-0.4° axis tilts at the nominally parallel joints)")
    p.add_argument("--faults", type=float, default=0.0, metavar="RATE", help="fault rate per request / move (0-1)")
    p.add_argument("--config-out", required=True, metavar="RIG.toml", help="where to write the rig configuration")
    p.add_argument("--fault-kinds", default=",".join(FAULT_KINDS), help=f"comma list of {', '.join(FAULT_KINDS)}")
    p.add_argument("--dir", default=None, help="folder for the device symlinks (default: a temporary folder)")
    p.add_argument("--move-time", type=float, default=0.05, metavar="S", help="simulated robot move time (s)")
    p.add_argument("--repeatability", type=float, default=None, metavar="DEG",
                   help="the simulated robot's repeatability per joint (deg; default 0.002, 0: exact)")
    p.add_argument("--robot", default=DEFAULT_ROBOT,
                   help=f"nominal robot of the simulated rig: preset name, robot JSON or URDF file (default {DEFAULT_ROBOT}); "
                   "its planes, anchor and start pose come from its work zone")
    p.set_defaults(drivers_command="rig simulate")
    p = rsub.add_parser("poses", help="plan N reachable poses over the rig's planes")
    p.add_argument("--config", required=True, metavar="RIG.toml", help="rig configuration")
    p.add_argument("--n", type=int, required=True, metavar="N", help="number of poses")
    p.add_argument("--out", required=True, metavar="POSES.csv", help="output CSV (q1..q6, plane, pose_id)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pose sampler")
    p.set_defaults(drivers_command="rig poses")

    p = subparsers.add_parser("capture", help="capture a settled sample at each pose (resumable)")
    p.add_argument("--rig", required=True, metavar="RIG.toml", help="rig configuration")
    p.add_argument("--poses", required=True, metavar="POSES.csv", help="poses to visit (q1..q6, plane, pose_id)")
    p.add_argument("--session-dir", required=True, metavar="DIR", help="session folder (samples.csv, failures.csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-screen", action="store_true",
                   help="do not screen each cable reading for glitches (no immediate re-measure prompt)")
    p.set_defaults(drivers_command="capture")


EXIT_BAD_INPUT = 2


def _err(msg: str) -> int:
    """Print ``error: msg`` as one line on stderr; the exit code for bad input."""
    print(f"error: {' '.join(str(msg).split())}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _devices_list(args: argparse.Namespace) -> int:
    from serial.tools import list_ports

    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    if not ports:
        print("no serial ports found")
    for p in ports:
        print(f"{p.device}\t{p.description or '-'}\t{p.hwid or '-'}")
    return 0


def _devices_read(args: argparse.Namespace) -> int:
    cfg = load_rig_config(args.rig)
    rig = build_rig(cfg)
    ok = True
    try:
        for name, dev, what in (("cable", rig.cable, cfg.cable), ("dial", rig.dial, cfg.dial)):
            label = f"{name} ({what.driver} {what.serial.port})"
            try:
                r = dev.read()
                raw = r.raw.hex(" ") if what.driver == "modbus" else repr(r.raw)
                print(f"{label}: {r.value:.4f} mm  raw {raw}")
            except DeviceFault as exc:
                ok = False
                print(f"{label}: FAILED ({exc.kind}): {exc}")
        j = cfg.joints
        if j.driver == "manual":
            print("joints (manual): typed by the operator during capture, nothing to read")
        elif j.driver == "csv":
            n = len(getattr(rig.joints, "poses", {}))
            print(f"joints (csv {cfg.resolve(j.path)}): {n} poses exported from the pendant")
        else:
            assert j.serial is not None
            label = f"joints (line {j.serial.port})"
            try:
                r = rig.joints.read()
                print(f"{label}: {' '.join(f'{v:.4f}' for v in r.value)} deg  raw {r.raw!r}")
            except DeviceFault as exc:
                ok = False
                print(f"{label}: FAILED ({exc.kind}): {exc}")
    finally:
        rig.close()
    return 0 if ok else 1


def _rig_simulate(args: argparse.Namespace) -> int:
    from .sim_server import SimulatedRigServer

    kinds = tuple(k.strip() for k in args.fault_kinds.split(",") if k.strip())
    server = SimulatedRigServer(
        seed=args.seed,
        faults=args.faults,
        dir=args.dir,
        fault_kinds=kinds,
        config_path=args.config_out,
        move_time_s=args.move_time,
        repeatability_deg=args.repeatability,
        robot=args.robot,
    )
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.start()
        print(
            f"simulated rig ({server.rig.nominal.name}, seed {args.seed}, faults {args.faults:g}) running; devices in "
            f"{server.dir}; "
            f"config {server.config_path}. Stop with Ctrl-C.",
            file=sys.stderr,
            flush=True,
        )
        while not stop.wait(0.2):
            pass
    finally:
        server.stop()
        for s, h in old.items():
            signal.signal(s, h)
    print("simulated rig stopped", file=sys.stderr)
    return 0


def _rig_poses(args: argparse.Namespace) -> int:
    from .joints import write_poses
    from .poses import plan_poses_for_config

    cfg = load_rig_config(args.config)
    poses = plan_poses_for_config(cfg, args.n, seed=args.seed)
    write_poses(args.out, poses)
    per: dict[str, int] = {}
    for p in poses:
        per[p.plane] = per.get(p.plane, 0) + 1
    print(f"{len(poses)} poses written to {args.out} ({', '.join(f'{k}: {v}' for k, v in per.items())})", file=sys.stderr)
    return 0


def _capture(args: argparse.Namespace) -> int:
    from .capture import CsvFailureLog, CsvSink, capture_poses, session_files
    from .joints import read_poses

    cfg = load_rig_config(args.rig)
    poses = read_poses(args.poses)
    if cfg.planes:
        unknown = sorted({p.plane for p in poses} - set(cfg.plane_labels))
        if unknown:
            return _err(f"{args.poses}: plane(s) {', '.join(unknown)} not in {args.rig} ({', '.join(cfg.plane_labels)})")
    samples_path, failures_path = session_files(args.session_dir)
    factory = getattr(args, "sink_factory", None)  # the robocal CLI plugs in the session store here
    sink: Any
    if factory is not None:
        sink, failures_path = factory(args.session_dir, cfg.robot)
    else:
        sink = CsvSink(samples_path)
    try:
        failures = CsvFailureLog(failures_path)
    except BaseException:
        sink.close()
        raise
    note = getattr(sink, "repair_message", "") or (
        f"dropped a torn last line ({sink.repaired_bytes} bytes) from an interrupted run" if sink.repaired_bytes else "")
    if note:
        print(f"{samples_path}: {note}", file=sys.stderr)

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term) if threading.current_thread() is threading.main_thread() else None
    try:
        rig = build_rig(cfg)
    except BaseException:
        sink.close()
        failures.close()
        if old is not None:
            signal.signal(signal.SIGTERM, old)
        raise
    try:
        screen = None
        if not getattr(args, "no_screen", False):
            from robocal.kinematics import get_robot

            from .screening import GlitchScreen

            screen = GlitchScreen(get_robot(cfg.robot))
        report = capture_poses(rig, poses, sink, failures, progress=not args.no_progress, screen=screen)
    finally:
        rig.close()
        sink.close()
        failures.close()
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    print(report.summary(), file=sys.stderr)
    if report.remeasured:
        print(f"re-measured at once (first reading looked like a glitch): {', '.join(report.remeasured)}"
              + (f"; still off after re-measuring (kept): {', '.join(report.still_flagged)}" if report.still_flagged
                 else ""), file=sys.stderr)
    if report.failed:
        print(f"failed poses are listed in {failures_path}; run the same command again to retry them", file=sys.stderr)
    if report.aborted:
        return 130
    return 3 if report.failed else 0


_HANDLERS = {
    "devices list": _devices_list,
    "devices read": _devices_read,
    "rig simulate": _rig_simulate,
    "rig poses": _rig_poses,
    "capture": _capture,
}


def run(args: argparse.Namespace) -> int:
    """Execute a parsed drivers subcommand; returns the exit code (errors are printed, not raised)."""
    cmd = getattr(args, "drivers_command", None)
    if cmd not in _HANDLERS:
        return _err(f"not a drivers command: {cmd!r} (one of {', '.join(COMMANDS)})")
    try:
        return _HANDLERS[cmd](args)
    except (RigConfigError, ValueError, OSError, RuntimeError, TimeoutError, DeviceFault) as exc:
        return _err(str(exc))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m drivers.cli", description="robocal rig drivers")
    sub = parser.add_subparsers(dest="command", metavar="{devices,rig,capture}")
    sub.required = True
    add_subparsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
