"""The ``robocal`` command line: calibrate, select, predict, benchmark, and the hardware/session commands.

It lives in app/ (the outermost layer) because it wires robocal/ (numerics) to drivers/ and sessions/.
Bad input gives a non-zero exit and a one-line message, never a traceback.
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy: small dense problems run several times faster on one BLAS thread

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from robocal.fileio import parse_json, read_input  # noqa: E402
from robocal.jsonutil import json_default as _json_default  # noqa: E402
from robocal.robots import DEFAULT_ROBOT  # noqa: E402

EXIT_BAD_INPUT = 2


class CliError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def _robot(spec: str) -> Any:
    from robocal.kinematics import get_robot

    try:
        return get_robot(spec)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _load(path: str, exclude_outliers: bool) -> Any:
    from robocal.io import load_dataset

    p = Path(path)
    if not p.exists():
        raise CliError(f"{path}: file not found")
    return load_dataset(p, exclude_outliers=exclude_outliers)


def _warn_data(command: str, ds: Any, exclude_outliers: bool | None = None) -> None:
    """Print the import warnings of weight (robocal.io.data_warnings) on stderr, one line each."""
    from robocal.io import data_warnings

    for w in data_warnings(ds):
        hint = "; --exclude-outliers drops them" if w.kind == "suspect" and exclude_outliers is False else ""
        print(f"robocal {command}: warning: {ds.source}: {w.message}{hint}", file=sys.stderr)


def _check_out(out: str | None, inputs: list[str], session_dir: str | None = None) -> None:
    """Refuse an ``--out`` that is an input (same path, symlink or hard link) or cannot be written — before any work.

    The directory is probed by creating (and removing) a temporary file in it, which also catches read-only file
    systems and permission rules that ``os.access`` does not see.
    """
    if not out:
        return
    real = os.path.realpath(out)
    if os.path.isdir(real):
        raise CliError(f"--out {out}: is a directory; give a file name")
    for src in inputs:
        if not src or not os.path.isfile(src):
            continue
        same = os.path.realpath(src) == real
        if not same and os.path.exists(real):
            try:
                same = os.path.samefile(src, real)
            except OSError:
                same = False
        if same:
            raise CliError(f"--out {out}: is the input file {src}; refusing to overwrite it (choose another output file)")
    if session_dir:
        sdir = os.path.realpath(session_dir)
        if os.path.commonpath([sdir, real]) == sdir:
            raise CliError(f"--out {out}: is inside the session directory {session_dir}; write it elsewhere "
                           "(the session keeps its own copy of the result)")
    parent = os.path.dirname(real) or "."
    if not os.path.isdir(parent):
        raise CliError(f"--out {out}: directory {os.path.dirname(out) or '.'} does not exist")
    if os.path.exists(real) and not os.access(real, os.W_OK):
        raise CliError(f"--out {out}: file is read-only")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".robocal-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CliError(f"--out {out}: cannot write in {os.path.dirname(out) or '.'} ({exc.strerror or exc})") from None


def _write_out(out: str, text: str) -> None:
    """Write an output file atomically (temp file in the same directory, fsync, rename)."""
    from robocal.io import write_text_atomic

    try:
        write_text_atomic(out, text)
    except OSError as exc:
        raise CliError(f"--out {out}: cannot write ({exc.strerror or exc})") from None


def _positive(value: int | None, flag: str, what: str) -> None:
    if value is not None and value < 1:
        raise CliError(f"{flag} must be a positive number of {what}, got {value}")


def format_report(res: dict[str, Any]) -> str:
    """Human-readable calibration report (stdout of ``robocal calibrate``): the shared renderer's summary
    (:func:`robocal.report.render_text`) of the typed result."""
    from robocal.report import render_text
    from robocal.result import CalibrationResult

    return render_text(CalibrationResult.from_json(res)).rstrip("\n")


def cmd_calibrate(args: argparse.Namespace) -> int:
    from robocal.calibrate import CalibrationOptions, calibrate

    _check_out(args.out, [args.data, args.robot], args.session_dir)
    _positive(args.select, "--select", "configurations per plane")
    _positive(args.per_plane, "--per-plane", "samples per plane")
    robot = _robot(args.robot)
    try:
        opts = CalibrationOptions(
            method=args.method, anchor=args.anchor, drift=args.drift, kinematics=args.kinematics,
            test_fraction=args.test_fraction, seed=args.seed, per_plane=args.per_plane, select_k=args.select,
            index=args.index, selector=args.selector, loss=args.loss, exclude_outliers=args.exclude_outliers,
            max_excluded=args.max_excluded, prior=args.prior, vce=args.vce, refit_all=not args.train_only,
            config=_noise_config(args),
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    ds = _load(args.data, args.exclude_outliers)
    _warn_data("calibrate", ds, args.exclude_outliers)
    from robocal.calibrate import screen_planes

    try:
        for issue in screen_planes(ds)[1]:
            print(f"robocal calibrate: warning: {ds.source}: {issue.message}", file=sys.stderr)
    except ValueError as exc:
        raise CliError(f"{args.data}: {exc}") from None
    recorder = None
    session = None
    if args.session_dir:
        session, recorder = _open_session(args.session_dir, robot, ds)
    callback = None
    if recorder is not None:
        run = args.run_name or args.method

        def callback(rec: Any) -> None:
            recorder.log_iteration(run, rec)

    try:
        res = calibrate(ds, robot, opts, callback=callback)
    except ValueError as exc:
        raise CliError(f"{args.data}: {exc}") from None
    if session is not None:
        _save_session_result(session, recorder, args.run_name or args.method, res)
    if args.out:
        _write_out(args.out, json.dumps(res, indent=2, default=_json_default) + "\n")
    if not args.quiet:
        print(format_report(res))
    return 0


def _noise_config(args: argparse.Namespace) -> Any:
    """ProblemConfig with the stated sensor noise and repeatability of the command line (defaults otherwise)."""
    from robocal.problem import ProblemConfig

    kw: dict[str, Any] = {}
    for flag, key, value in (("--sigma-L", "sigma_L_mm", args.sigma_L), ("--sigma-D", "sigma_D_mm", args.sigma_D)):
        if value is not None:
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{flag} must be a positive number of mm, got {value:g}")
            kw[key] = value
    if args.sigma_q is not None:
        try:
            vals = [float(v) for v in args.sigma_q.split(",")]
        except ValueError:
            raise ValueError(f"--sigma-q must be one number or six comma-separated numbers (deg), got {args.sigma_q!r}") from None
        if len(vals) not in (1, 6) or not all(np.isfinite(v) and v > 0 for v in vals):
            raise ValueError(f"--sigma-q must be one or six positive numbers (deg per joint), got {args.sigma_q!r}")
        kw["sigma_q_deg"] = vals[0] if len(vals) == 1 else tuple(vals)
    return ProblemConfig(**kw)


def _open_session(session_dir: str, robot: Any, ds: Any) -> tuple[Any, Any]:
    try:
        from sessions import calibration_io as bridge
    except ImportError as exc:  # pragma: no cover - sessions is part of the package
        raise CliError(f"sessions package unavailable: {exc}") from None
    return bridge.open_for_calibration(Path(session_dir), robot, ds)


def _save_session_result(session: Any, recorder: Any, run: str, res: dict[str, Any]) -> None:
    from sessions import calibration_io as bridge

    bridge.save_calibration(session, recorder, run, res)


def cmd_select(args: argparse.Namespace) -> int:
    from robocal.io import DataFormatError
    from robocal.planning import plan_selection, read_candidates

    _check_out(args.out, [args.candidates, args.robot])
    _positive(args.k, "--k", "poses")
    robot = _robot(args.robot)
    if not Path(args.candidates).exists():
        raise CliError(f"{args.candidates}: file not found")
    try:
        _warn_data("select", read_candidates(Path(args.candidates)))  # the same reader plan_selection uses
        out = plan_selection(Path(args.candidates), robot, k=args.k, index=args.index, method=args.selector,
                             seed=args.seed, per_plane=not args.pooled)
    except DataFormatError as exc:
        raise CliError(str(exc)) from None
    except (ValueError, OSError) as exc:
        raise CliError(f"{args.candidates}: {exc}") from None
    if args.out:
        _write_out(args.out, json.dumps(out, indent=2, default=_json_default) + "\n")
    if not args.quiet:
        print(f"selected {len(out['selected_rows'])} of {out['n_candidates']} candidate poses by {out['index']} "
              f"({out['method']}): {out['index']} = {out['value']:.4g}")
        print("rows to measure (1-based data rows of the file): " + ", ".join(str(r) for r in out["selected_rows"]))
        worst = sorted(out["predicted_std"].items(), key=lambda kv: -kv[1])[:5]
        print("largest predicted parameter std: " + ", ".join(f"{k} {v:.3g}" for k, v in worst))
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from robocal.io import columns_csv
    from robocal.predict import prediction_columns

    _check_out(args.out, [args.result, args.data])
    res = _read_json(args.result)
    if args.tcp:
        text = _predict_tcp(res, args)
    else:
        ds = _load(args.data, False)
        try:
            columns = prediction_columns(res, ds, where=args.result)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        text = columns_csv(columns)
    if args.out:
        _write_out(args.out, text)
    else:
        sys.stdout.write(text)
    return 0


def _predict_tcp(res: Any, args: argparse.Namespace) -> str:
    """POSES.csv (q1..q6, deg) → CSV of the calibrated TCP (x_mm, y_mm, z_mm, base frame) and its 1σ (sx_mm...)."""
    from robocal.accuracy import predict_tcp
    from robocal.io import load_candidates
    from robocal.predict import check_result

    try:
        check_result(res, args.result)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    p = Path(args.data)
    if not p.exists():
        raise CliError(f"{args.data}: file not found")
    poses = load_candidates(p)
    try:
        xyz, sig = predict_tcp(res, poses.q_deg, where=args.result)
    except (ValueError, KeyError) as exc:
        raise CliError(f"{args.result}: {exc}") from None
    if sig is None:
        reason = ((res.get("accuracy") or {}).get("reason") or "the result carries no covariance")
        print(f"robocal predict: warning: no 1σ: {reason}", file=sys.stderr)
    cols = ["line", "row"] + [f"q{i}" for i in range(1, 7)] + ["x_mm", "y_mm", "z_mm", "sx_mm", "sy_mm", "sz_mm"]
    out = [",".join(cols)]
    for i in range(len(poses)):
        vals = [str(int(poses.line[i])), str(int(poses.row[i]))] + [f"{v:.9g}" for v in poses.q_deg[i]]
        vals += [f"{v:.6f}" for v in xyz[i]]
        vals += [f"{v:.6f}" for v in sig[i]] if sig is not None else ["", "", ""]
        out.append(",".join(vals))
    return "\n".join(out) + "\n"


def _read_json(path: str) -> Any:
    """A JSON file (UTF-8, optional BOM) with one-line messages naming the file."""
    try:
        data = read_input(path, "JSON file")
        return parse_json(data, path, hint="; not a RESULT.json?")
    except ValueError as exc:
        raise CliError(str(exc)) from None


CORE_COMMANDS = ("calibrate", "select", "predict")
# the modules adding the other commands; ``export`` and ``compensate`` need only theirs (no session or hardware
# modules, which import pandas and the serial stack)
EXTRA_COMMAND_MODULES = ("app.benchmark_cli", "drivers.cli", "sessions.cli", "app.cli_export")
LIGHT_COMMANDS = {"export": ("app.cli_export",), "compensate": ("app.cli_export",)}


def _sink_factory(*args: Any, **kwargs: Any) -> Any:
    """The session sink of ``capture`` (imported when a capture runs: it pulls in the Rerun recorder)."""
    from sessions.capture_sink import session_sink_factory

    return session_sink_factory(*args, **kwargs)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; for one of the core commands (or ``export`` / ``compensate``) the hardware, session and
    benchmark commands (and their imports) are left out, which keeps ``robocal calibrate`` quick to start."""
    ap = argparse.ArgumentParser(prog="robocal", description="Robot calibration workbench")
    sub = ap.add_subparsers(dest="command", required=True)

    c = sub.add_parser("calibrate", help="calibrate from a CSV/XLSX recording")
    c.add_argument("data")
    c.add_argument("--robot", default=DEFAULT_ROBOT, help="preset name, robot JSON or URDF file (.urdf)")
    c.add_argument("--method", default="lm", help="lm, ampc, pso, ekf, sa, ukf, ls, pf or M1..M9")
    c.add_argument("--test-fraction", type=float, default=0.2)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--exclude-outliers", action="store_true")
    c.add_argument("--out")
    c.add_argument("--anchor", default="auto", choices=["shared", "per-plane", "auto"])
    c.add_argument("--drift", default="auto", help="none, auto (by cross-validation; default) or poly:K")
    c.add_argument("--kinematics", default="auto", choices=["auto", "nominal", "strong", "identifiable"])
    c.add_argument("--select", type=int, default=None, metavar="K", help="MCS: keep K configurations per plane")
    c.add_argument("--index", default="O6", help="observability index for --select (O1..O6)")
    c.add_argument("--selector", default="exchange", choices=["exchange", "de"])
    c.add_argument("--per-plane", type=int, default=None, help="draw N samples per plane first")
    c.add_argument("--loss", default="tukey", choices=["linear", "huber", "soft_l1", "tukey"],
                   help="robust loss on the standardised residuals (default tukey: soft-L1, then Tukey's biweight)")
    c.add_argument("--sigma-L", type=float, default=None, metavar="MM",
                   help="stated cable sensor noise, the floor of the estimated one (default 0.02)")
    c.add_argument("--sigma-D", type=float, default=None, metavar="MM",
                   help="stated dial indicator noise, the floor of the estimated one (default 0.005)")
    c.add_argument("--sigma-q", default=None, metavar="DEG[,DEG×5]",
                   help="robot repeatability per joint in degrees, one value or six (default 0.001)")
    c.add_argument("--max-excluded", type=float, default=0.1, metavar="FRACTION",
                   help="--exclude-outliers leaves out at most this share of the training samples (default 0.1)")
    c.add_argument("--prior", default="fixed", choices=["auto", "fixed"],
                   help="DH prior spread: the configured 2 mm / 0.5° (fixed, the default) or estimated from the data "
                        "(auto, empirical Bayes)")
    c.add_argument("--vce", default="forstner", choices=["forstner", "ml"],
                   help="variance component estimator of the noise model")
    c.add_argument("--train-only", action="store_true",
                   help="export the fit on the training samples alone (default: after the held-out check, the "
                        "chosen model is refit on every sample for the exported kinematics)")
    c.add_argument("--session-dir", default=None)
    c.add_argument("--run-name", default=None)
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("select", help="plan which candidate poses to measure (MCS)")
    s.add_argument("candidates")
    s.add_argument("--k", type=int, required=True)
    s.add_argument("--index", default="O6")
    s.add_argument("--robot", default=DEFAULT_ROBOT, help="preset name, robot JSON or URDF file (.urdf)")
    s.add_argument("--selector", default="exchange", choices=["exchange", "de"])
    s.add_argument("--pooled", action="store_true", help="select K in total instead of K per plane")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_select)

    p = sub.add_parser("predict", help="predicted L and D per row of a data file for a RESULT.json; with --tcp the "
                                          "calibrated TCP position and its 1σ per pose")
    p.add_argument("result")
    p.add_argument("data", help="DATA.csv (q1..q6, L, D, plane) or, with --tcp, POSES.csv (q1..q6)")
    p.add_argument("--tcp", action="store_true",
                   help="write x_mm, y_mm, z_mm (robot base frame) and sx_mm, sy_mm, sz_mm (1σ) per pose")
    p.add_argument("--out")
    p.set_defaults(func=cmd_predict)

    modules = () if command in CORE_COMMANDS else LIGHT_COMMANDS.get(command or "", EXTRA_COMMAND_MODULES)
    for modname in modules:
        try:
            mod = __import__(modname, fromlist=["add_subparsers"])
        except ImportError:
            continue
        before = set(sub.choices)
        mod.add_subparsers(sub)
        for name in set(sub.choices) - before:
            parser = sub.choices[name]
            if parser.get_default("func") is None and hasattr(mod, "run"):
                parser.set_defaults(func=mod.run)
    if "capture" in sub.choices:
        sub.choices["capture"].set_defaults(sink_factory=_sink_factory)
    return ap


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    first = next((w for w in words if not w.startswith("-")), None)
    light = (first in CORE_COMMANDS or first in LIGHT_COMMANDS) and "-h" not in words and "--help" not in words
    ap = build_parser(first if light else None)
    args = ap.parse_args(argv)
    try:
        func = args.func
        return int(func(args) or 0)
    except CliError as exc:
        print(f"robocal {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"robocal {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, no traceback
        from robocal.io import DataFormatError

        if isinstance(exc, (DataFormatError, ValueError, OSError)):
            print(f"robocal {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"robocal {args.command}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
