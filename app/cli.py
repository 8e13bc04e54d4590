"""The ``robocal`` command line: calibrate, select, predict, benchmark, and the hardware/session commands.

It lives in app/ (the outermost layer) because it wires robocal/ (numerics) to drivers/ and sessions/.
Bad input gives a non-zero exit and a one-line message, never a traceback.
"""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy: small dense problems run several times faster on one BLAS thread

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from robocal.jsonutil import json_default as _json_default  # noqa: E402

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


def format_report(res: dict[str, Any]) -> str:
    """Human-readable calibration report (stdout of ``robocal calibrate``)."""
    m = res["metrics"]
    lines = [
        f"robocal calibration — robot {res['robot']}, method {res['method']}",
        f"  samples: {res['n_train']} train, {res['n_test']} test; iterations {res['iterations']} "
        f"({res['message']}); {res['time_s']:.2f} s",
        f"  anchors: {res['model_selection']['anchor']}; kinematics: {res['model_selection']['kinematics']}; "
        f"drift order: {res['model_selection']['drift_order']}",
        "  cable-length residual (mm)      RMSE    mean     MAX",
    ]
    for key, label in (("before", "before (nominal kinematics)"), ("train", "train"), ("test", "test")):
        v = m[key]
        if v is None:
            lines.append(f"    {label:<28}   (no test set: --test-fraction 0)")
            continue
        lines.append(f"    {label:<28} {v['rmse_mm']:7.3f} {v['mean_mm']:7.3f} {v['max_mm']:7.3f}")
    lines.append("  " + res["summary"])
    if res["fixed_parameters"]:
        lines.append(f"  fixed at nominal: {', '.join(d['name'] for d in res['fixed_parameters'])}")
    issues = res.get("data_issues", [])
    if issues:
        n_ex = sum(1 for i in issues if i["excluded"])
        lines.append(f"  data issues: {len(issues)} ({n_ex} excluded); see data_issues in the result")
    return "\n".join(lines)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from robocal.calibrate import CalibrationOptions, calibrate

    robot = _robot(args.robot)
    ds = _load(args.data, args.exclude_outliers)
    try:
        opts = CalibrationOptions(
            method=args.method, anchor=args.anchor, drift=args.drift, kinematics=args.kinematics,
            test_fraction=args.test_fraction, seed=args.seed, per_plane=args.per_plane, select_k=args.select,
            index=args.index, selector=args.selector, loss=args.loss,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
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
        Path(args.out).write_text(json.dumps(res, indent=2, default=_json_default) + "\n", encoding="utf-8")
    if not args.quiet:
        print(format_report(res))
    return 0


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
    from robocal.planning import plan_selection

    robot = _robot(args.robot)
    try:
        out = plan_selection(Path(args.candidates), robot, k=args.k, index=args.index, method=args.selector,
                             seed=args.seed, per_plane=not args.pooled)
    except (ValueError, OSError) as exc:
        raise CliError(f"{args.candidates}: {exc}") from None
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2, default=_json_default) + "\n", encoding="utf-8")
    if not args.quiet:
        print(f"selected {len(out['selected_rows'])} of {out['n_candidates']} candidate poses by {out['index']} "
              f"({out['method']}): {out['index']} = {out['value']:.4g}")
        print("rows to measure (1-based data rows of the file): " + ", ".join(str(r) for r in out["selected_rows"]))
        worst = sorted(out["predicted_std"].items(), key=lambda kv: -kv[1])[:5]
        print("largest predicted parameter std: " + ", ".join(f"{k} {v:.3g}" for k, v in worst))
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from robocal.predict import predict_rows

    try:
        res = json.loads(Path(args.result).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CliError(f"{args.result}: file not found") from None
    except json.JSONDecodeError as exc:
        raise CliError(f"{args.result}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    ds = _load(args.data, False)
    try:
        table = predict_rows(res, ds)
    except (ValueError, KeyError) as exc:
        raise CliError(f"{args.result}: {exc}") from None
    text = table.to_csv(index=False)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="robocal", description="Robot calibration workbench")
    sub = ap.add_subparsers(dest="command", required=True)

    c = sub.add_parser("calibrate", help="calibrate from a CSV/XLSX recording")
    c.add_argument("data")
    c.add_argument("--robot", default="HSR-JR680", help="preset name or robot JSON file")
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
    c.add_argument("--loss", default="linear", choices=["linear", "huber", "soft_l1"])
    c.add_argument("--session-dir", default=None)
    c.add_argument("--run-name", default=None)
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("select", help="plan which candidate poses to measure (MCS)")
    s.add_argument("candidates")
    s.add_argument("--k", type=int, required=True)
    s.add_argument("--index", default="O6")
    s.add_argument("--robot", default="HSR-JR680")
    s.add_argument("--selector", default="exchange", choices=["exchange", "de"])
    s.add_argument("--pooled", action="store_true", help="select K in total instead of K per plane")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_select)

    p = sub.add_parser("predict", help="predicted L and D per row of a data file for a RESULT.json")
    p.add_argument("result")
    p.add_argument("data")
    p.add_argument("--out")
    p.set_defaults(func=cmd_predict)

    for modname in ("app.benchmark_cli", "drivers.cli", "sessions.cli"):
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
        from sessions.capture_sink import session_sink_factory

        sub.choices["capture"].set_defaults(sink_factory=session_sink_factory)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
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
