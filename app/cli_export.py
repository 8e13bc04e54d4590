"""``robocal export`` and ``robocal compensate``: what a controller can use from a RESULT.json.

    robocal export RESULT.json --format urdf|joint-offsets|dh-csv [--out FILE] [--robot ROBOT] [--gate K]
    robocal compensate RESULT.json TARGETS.csv [--out CORRECTED.csv] [--robot ROBOT] [--gate K]
                       [--base-frame nominal|calibrated] [--max-correction DEG]

Output goes to stdout without ``--out``; with it, the file is written atomically (never partially, and not at
all on an error). Bad input (a RESULT.json without calibrated kinematics, a malformed TARGETS.csv, an unwritable
``--out``, targets that cannot be compensated): message on stderr naming file, row and column, exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

EXIT_BAD_INPUT = 2
MAX_RESULT_BYTES = 200_000_000
MAX_FAILURES_SHOWN = 20


class ExportError(Exception):
    """A user-facing error: printed as ``robocal <command>: error: <message>``, exit 2."""


def add_subparsers(subparsers: Any) -> None:
    """Register ``export`` and ``compensate`` on the robocal CLI (``run(args)`` executes them)."""
    from robocal.export import FORMATS

    e = subparsers.add_parser(
        "export", help="calibrated robot as URDF, joint zero-offset corrections or DH table (CSV)",
        description="Export the calibrated kinematics of a RESULT.json: by default the calibrated model as it is "
                    "(every change). With --gate K, changes that are not significant (|delta| <= K sigma, from the "
                    "covariance or the dh_table std) are exported at nominal; the file says which.")
    e.add_argument("result", metavar="RESULT.json")
    e.add_argument("--format", required=True, choices=FORMATS)
    e.add_argument("--out", metavar="FILE", help="output file (default: stdout)")
    e.add_argument("--robot", metavar="ROBOT", help="robot JSON or URDF file (tool, limits_deg) or preset the calibration "
                   "used; its nominal DH must match RESULT.json")
    e.add_argument("--gate", type=float, default=0.0, metavar="K",
                   help="significance gate: export a change only if |delta| > K sigma (default 0: the calibrated "
                        "model, every change; the gate costs accuracy, docs/benchmarks-compensate.md)")
    e.set_defaults(export_command="export")

    c = subparsers.add_parser(
        "compensate", help="corrected joint targets for a program taught on the nominal model",
        description="TARGETS.csv: q1..q6 (deg, taught on the nominal model) and/or x_mm, y_mm, z_mm, rx_deg, ry_deg, "
                    "rz_deg (base frame, R = Rz(rz) Ry(ry) Rx(rx)). Output per row: corrected q1..q6, dq1..dq6, "
                    "residual_mm, residual_deg, uncorrected_mm, uncorrected_deg.")
    c.add_argument("result", metavar="RESULT.json")
    c.add_argument("targets", metavar="TARGETS.csv")
    c.add_argument("--out", metavar="CORRECTED.csv", help="output file (default: stdout)")
    c.add_argument("--robot", metavar="ROBOT", help="robot JSON or URDF file (tool, limits_deg) or preset the calibration "
                   "used; its nominal DH must match RESULT.json")
    c.add_argument("--gate", type=float, default=0.0, metavar="K",
                   help="compensate with the significance-gated model of `export --gate K` (default 0: the "
                        "calibrated model as it is)")
    c.add_argument("--base-frame", choices=("nominal", "calibrated"), default="nominal",
                   help="nominal (default): correct only the non-rigid part of the calibration, in the base frame "
                        "closest to the nominal one over the measured poses (a cable-and-dial rig cannot observe a "
                        "rigid offset of the base; it is printed, to register on the controller if needed); "
                        "calibrated: keep the calibrated model's own base frame")
    c.add_argument("--max-correction", type=float, default=5.0, metavar="DEG",
                   help="a target needing a larger joint change is reported as near a singularity (default 5)")
    c.set_defaults(export_command="compensate")


def run(args: argparse.Namespace) -> int:
    """Execute ``export`` or ``compensate``; errors are printed as one message and return 2."""
    command = getattr(args, "export_command", None)
    try:
        if command == "export":
            return cmd_export(args)
        if command == "compensate":
            return cmd_compensate(args)
        raise ExportError(f"not an export command: {command!r}")
    except (ExportError, ValueError, OSError) as exc:
        print(f"robocal {command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def load_kinematics(result_path: str, robot: str | None) -> Any:
    """RESULT.json (and optionally the robot file) → CalibratedKinematics, or ExportError with one line."""
    from robocal.export import NoCalibratedKinematics, ResultError, check_robot, parse_result, with_robot
    from robocal.fileio import parse_json, read_input
    from robocal.kinematics import PRESETS

    p = Path(result_path)
    try:
        obj = parse_json(read_input(p, "RESULT.json file", max_bytes=MAX_RESULT_BYTES,
                                    size_hint="; not a RESULT.json?"), str(p), hint="; not a RESULT.json?")
    except ValueError as exc:
        raise ExportError(str(exc)) from None
    try:
        kin = parse_result(obj, where=str(p))
        if robot:
            preset = next((m for k, m in PRESETS.items() if k.lower() == robot.lower()), None)
            if preset is not None:
                check_robot(kin, preset, f"robot {robot}")
            else:
                rp = Path(robot)
                if not rp.exists():
                    raise ExportError(f"{rp}: robot file not found (and not a preset: {', '.join(PRESETS)})")
                try:
                    if rp.suffix.lower() == ".urdf":  # its DH model, tool and joint limits (robocal.urdf_dh)
                        from robocal.kinematics import RobotModel
                        from robocal.urdf_dh import load_urdf

                        u = load_urdf(rp)
                        robj = {**RobotModel(**u.model_fields()).to_dict(), **u.limits_json()}
                    else:
                        robj = parse_json(read_input(rp, "robot JSON file", max_bytes=1_000_000), str(rp))
                except ValueError as exc:
                    raise ExportError(str(exc)) from None
                if not isinstance(robj, dict):
                    raise ExportError(f"{rp}: expected a robot JSON object with 'dh'")
                kin = with_robot(kin, robj, str(rp))
    except NoCalibratedKinematics as exc:
        raise ExportError(str(exc)) from None
    except ResultError as exc:
        raise ExportError(str(exc)) from None
    return kin


def _emit(text: str, out: str | None) -> None:
    if out:
        from robocal.targets_io import write_atomic

        write_atomic(out, text)
    else:
        sys.stdout.write(text)


def cmd_export(args: argparse.Namespace) -> int:
    from robocal.export import export_text, gate
    from robocal.targets_io import check_writable

    if args.out:
        check_writable(args.out)
    if not args.gate >= 0:
        raise ExportError(f"--gate must be 0 or a positive number of sigmas, got {args.gate}")
    kin = load_kinematics(args.result, args.robot)
    _emit(export_text(kin, args.format, args.gate), args.out)
    g = gate(kin, args.gate)
    if g.at_nominal and not g.adjusted:
        print(f"robocal export: warning: {args.result} has no covariance: {', '.join(g.at_nominal)} reset to nominal "
              "without re-adjusting the correlated parameters, which can cost much of the accuracy "
              "(docs/benchmarks-compensate.md); --gate 0 exports the calibrated model", file=sys.stderr)
    return 0


def cmd_compensate(args: argparse.Namespace) -> int:
    from robocal.compensate import IKOptions, compensate, corrected_csv, predicted_sigma_mm, summary
    from robocal.export import gate
    from robocal.targets_io import check_writable, read_targets

    if args.out:
        check_writable(args.out)
    if not args.gate >= 0:
        raise ExportError(f"--gate must be 0 or a positive number of sigmas, got {args.gate}")
    if not args.max_correction > 0:
        raise ExportError(f"--max-correction must be a positive angle in degrees, got {args.max_correction}")
    kin = load_kinematics(args.result, args.robot)
    targets = read_targets(args.targets)
    model = gate(kin, args.gate).model(kin) if args.gate > 0 else kin.calibrated
    comp = compensate(kin, targets, model, IKOptions(max_correction_deg=args.max_correction),
                      base=getattr(args, "base_frame", "nominal"))
    fails = comp.failures()
    if fails:
        shown = fails[:MAX_FAILURES_SHOWN]
        more = [f"  ... and {len(fails) - len(shown)} more"] if len(fails) > len(shown) else []
        raise ExportError("\n".join([f"{args.targets}: {len(fails)} of {len(comp.ok)} targets cannot be compensated "
                                     "(no output written):", *(f"  {f}" for f in shown), *more]))
    _emit(corrected_csv(comp, targets), args.out)
    note = "" if comp.limits_checked else "; joint limits not checked (no limits_deg in the robot file)"
    msg = (f"compensated {len(comp.ok)} targets: largest joint change {abs(comp.dq).max():.4f} deg, "
           f"largest residual {comp.residual_mm.max():.2g} mm / {comp.residual_deg.max():.2g} deg{note}")
    stream = sys.stderr if not args.out else sys.stdout
    print(msg, file=stream)
    for line in summary(comp, predicted_sigma_mm(kin, comp.q))[1:]:
        print(line, file=stream)
    return 0
