"""``robocal sessions list | show ID | export ID [--out ZIP] | view ID [--port P]``.

Hook into the main parser with :func:`add_subparsers` and dispatch to :func:`run`; ``python -m sessions`` runs
the same commands standalone.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

from . import store


def add_subparsers(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sessions`` (with list/show/export/view) on an ``argparse`` subparsers object; the parser's
    default ``func`` is :func:`run`."""
    p = subparsers.add_parser(
        "sessions",
        help="list, show, export and view recorded calibration sessions",
        description=f"The session archive (data root: --data-dir, $ROBOCAL_DATA or {store.default_data_root()}).",
    )
    _fill(p)
    parser: argparse.ArgumentParser = p
    return parser


def _fill(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data-dir",
        default=None,
        metavar="DIR",
        help="data root (default: $ROBOCAL_DATA, else ~/.local/share/robocal)",
    )
    sub = p.add_subparsers(dest="sessions_cmd", metavar="COMMAND", required=True)
    ls = sub.add_parser("list", help="list sessions")
    ls.add_argument("--json", action="store_true", help="machine-readable output")
    ls.add_argument("--no-archived", action="store_true", help="hide archived sessions")
    show = sub.add_parser("show", help="manifest, samples and runs of one session")
    show.add_argument("id")
    show.add_argument("--json", action="store_true", help="machine-readable output")
    ex = sub.add_parser("export", help="zip a session folder")
    ex.add_argument("id")
    ex.add_argument("--out", default=None, metavar="ZIP", help="zip path (default: <session>/exports/<id>-<time>.zip)")
    view = sub.add_parser("view", help="serve the session's Rerun recording in the web viewer "
                          "(127.0.0.1, or $ROBOCAL_VIEWER_BIND)")
    view.add_argument("id")
    view.add_argument("--port", type=int, default=None, metavar="P", help="web viewer HTTP port (default: a free one)")
    view.add_argument("--rebuild", action="store_true", help="rebuild recording.rrd from the session files first")
    p.set_defaults(func=run)


def build_parser() -> argparse.ArgumentParser:
    """Standalone parser (``python -m sessions``)."""
    p = argparse.ArgumentParser(prog="robocal sessions", description="The robocal session archive.")
    _fill(p)
    return p


def _print_table(rows: list[list[str]]) -> None:
    if not rows:
        return
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())


def _cmd_list(args: argparse.Namespace) -> int:
    entries = store.list_sessions(args.data_dir, include_archived=not args.no_archived)
    if args.json:
        print(json.dumps(entries, indent=2))
        return 0
    if not entries:
        print(f"no sessions in {store.sessions_dir(args.data_dir)}")
        return 0
    rows = [["ID", "STATUS", "CREATED", "OPERATOR", "ROBOT", "SAMPLES", "RUNS", "ERROR"]]
    for e in entries:
        rows.append(
            [
                e["id"],
                str(e.get("status") or "?"),
                str(e.get("created") or ""),
                str(e.get("operator") or ""),
                str(e.get("robot") or ""),
                "" if e.get("n_samples") is None else str(e["n_samples"]),
                str(len(e.get("runs") or [])),
                e.get("error") or "",
            ]
        )
    _print_table(rows)
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    session = store.open_session(args.id, args.data_dir, check=False)
    info: dict[str, Any] = {"id": session.id, "path": str(session.path)}
    try:
        info["manifest"] = store.read_manifest(session)
    except (OSError, ValueError) as exc:
        info["manifest_error"] = str(exc)
    ds = store.samples_dataset(session)
    info["samples"] = {
        "n": len(ds),
        "planes": {p: int((ds.plane == p).sum()) for p in ds.planes},
        "issues": [i.to_dict() for i in ds.issues],
    }
    runs: dict[str, Any] = {}
    for run in store.list_runs(session):
        try:
            res = store.load_result(session, run)  # ValueError for a damaged file (bad JSON or shape)
            runs[run] = {
                "method": res.get("method"),
                "iterations": res.get("iterations"),
                "metrics": res.get("metrics"),
            }
        except (OSError, ValueError) as exc:
            runs[run] = {"error": str(exc)}
    info["runs"] = runs
    info["recording"] = str(session.recording_path) if session.recording_path.exists() else None
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    m = info.get("manifest", {})
    print(f"session   {session.id}")
    print(f"path      {session.path}")
    if "manifest_error" in info:
        print(f"manifest  ERROR: {info['manifest_error']}")
    else:
        robot = m.get("robot")
        print(f"status    {m.get('status')}")
        print(f"created   {m.get('created')}")
        print(f"operator  {m.get('operator') or ''}")
        print(f"robot     {robot.get('name') if isinstance(robot, dict) else robot or ''}")
        print(f"planes    {', '.join(str(p.get('label')) for p in m.get('planes') or [] if isinstance(p, dict))}")
    per_plane = ", ".join(f"{k}: {v}" for k, v in info["samples"]["planes"].items())
    print(f"samples   {len(ds)}" + (f" ({per_plane})" if per_plane else ""))
    for issue in ds.issues:
        print(f"  row {issue.row}: {issue.message}")
    print(f"recording {info['recording'] or '(none)'}")
    if runs:
        print("runs")
        for run, r in runs.items():
            if "error" in r:
                print(f"  {run}: DAMAGED: {' '.join(str(r['error']).split())}")
                continue
            test = (r.get("metrics") or {}).get("test") or {}
            rmse = test.get("rmse_mm")
            rmse_s = f", test RMSE {rmse:.4f} mm" if isinstance(rmse, (int, float)) else ""
            print(f"  {run}: {r.get('method') or '?'}, {r.get('iterations')} iterations{rmse_s}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    session = store.open_session(args.id, args.data_dir, check=False)  # export_zip refuses a folder without manifest
    out = store.export_zip(session, args.out)
    print(out)
    return 0


class _Stop(Exception):
    pass


def _cmd_view(args: argparse.Namespace) -> int:
    from . import viewer
    from .recorder import rebuild_recording, recording_stale

    session = store.open_session(args.id, args.data_dir, check=False)
    if args.rebuild or recording_stale(session):
        print(f"building {session.recording_path} from the session files", file=sys.stderr)
        rebuild_recording(session)
    proc, url = viewer.start_viewer(session.recording_path, port=args.port)  # bind: $ROBOCAL_VIEWER_BIND

    def on_term(signum: int, frame: FrameType | None) -> None:
        raise _Stop

    # the handler before the URL: whoever reads the URL may send SIGTERM at once
    previous = signal.signal(signal.SIGTERM, on_term) if threading.current_thread() is threading.main_thread() else None
    try:
        print(url, flush=True)
        print("serving the Rerun web viewer; press Ctrl-C to stop", file=sys.stderr, flush=True)
        return int(proc.wait() or 0)
    except (KeyboardInterrupt, _Stop):
        return 0
    finally:
        viewer.stop_viewer(proc)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


_COMMANDS = {"list": _cmd_list, "show": _cmd_show, "export": _cmd_export, "view": _cmd_view}


def run(args: argparse.Namespace) -> int:
    """Execute a parsed ``sessions`` command; errors print ``error: …`` to stderr and return 2."""
    try:
        return _COMMANDS[args.sessions_cmd](args)
    except (ValueError, OSError, RuntimeError, TimeoutError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sessions …``."""
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
