"""``robocal benchmark``: the paper's Section IV protocol (Tables III–V, Figs. 2–5).

The protocol, runner and tables are :mod:`robocal.bench`, the figures ``robocal_plots``; this module is the
command's flags, its progress bar and its console output.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from robocal.bench import PAPER_DATASETS, PAPER_METHODS, BenchmarkOptions, console_summary
from robocal.kinematics import DEFAULT_ROBOT


def _csv(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


def add_subparsers(subparsers: Any) -> None:
    """Register the ``benchmark`` subcommand on the robocal CLI."""
    b = subparsers.add_parser(
        "benchmark", help="reproduce the paper's benchmark (M1–M9 on H1–H3, Tables III–V, Figs. 2–5)",
        description="Section IV.A protocol: per repeat (seed 0..R-1) draw --per-plane samples per plane, H<k> = the "
                    "first k planes, split train/test per plane, one model choice per (dataset, repeat) shared by "
                    "all methods; M9 selects --select-k training configurations per plane before AMPC. Scored on "
                    "every held-out row (metrics.test_all).")
    b.add_argument("--data", required=True, help="measurement file (HSR-P.xlsx layout or robocal CSV/XLSX)")
    b.add_argument("--datasets", type=_csv, default=PAPER_DATASETS, help="comma-separated, default H1,H2,H3")
    b.add_argument("--methods", type=_csv, default=PAPER_METHODS,
                   help="comma-separated M1..M9 or registry names, default M1,...,M9")
    b.add_argument("--repeats", type=int, default=10, help="repeats with seeds 0..R-1 (default 10)")
    b.add_argument("--out", default="benchmark-out", help="output directory (default benchmark-out)")
    b.add_argument("--train-fraction", type=float, default=0.8,
                   help="training share per plane (default 0.8; our reading of the paper's '2:8')")
    b.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    b.add_argument("--drift", default="auto", help="none, auto (by cross-validation) or poly:K (default auto, as calibrate)")
    b.add_argument("--kinematics", default="auto", choices=["auto", "nominal", "strong", "identifiable"],
                   help="kinematic model: auto = chosen by CV on each training split (default)")
    b.add_argument("--anchor", default="auto", choices=["shared", "per-plane", "auto"])
    b.add_argument("--per-plane", type=int, default=200, help="samples drawn per plane (default 200)")
    b.add_argument("--select-k", type=int, default=100, help="M9: configurations selected per plane (default 100)")
    b.add_argument("--robot", default=DEFAULT_ROBOT, help="preset name, robot JSON or URDF file")
    b.add_argument("--keep-outliers", action="store_true", help="do not exclude the gross outliers import finds")
    b.add_argument("--no-figures", action="store_true", help="skip Figs. 2–5")
    b.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    b.set_defaults(func=cmd_benchmark)


def progress_bar(enabled: bool) -> Any:
    """``total → tqdm bar`` on stderr (disabled: no bar, failure lines still printed)."""
    from tqdm import tqdm

    from robocal.bench import Progress

    def make(total: int) -> Progress:
        bar: Progress = tqdm(total=total, desc="robocal benchmark", unit="task", file=sys.stderr,
                             disable=not enabled, dynamic_ncols=True, leave=True)
        return bar

    return make


def cmd_benchmark(args: argparse.Namespace) -> int:
    """Run the benchmark and write its outputs; 0 on success, 1 if some fits failed (outputs still written)."""
    from robocal.bench import run_benchmark, write_outputs
    from robocal_plots import write_benchmark_figures  # plotly: loaded only by this command

    opts = BenchmarkOptions(
        data=args.data, out=args.out, datasets=tuple(args.datasets), methods=tuple(args.methods),
        repeats=args.repeats, train_fraction=args.train_fraction, per_plane=args.per_plane, select_k=args.select_k,
        jobs=args.jobs, drift=args.drift, kinematics=args.kinematics, anchor=args.anchor, robot=args.robot,
        exclude_outliers=not args.keep_outliers, figures=not args.no_figures, progress=not args.quiet,
    )
    run = run_benchmark(opts, progress=progress_bar(opts.progress))
    paths = write_outputs(run, opts.out, write_benchmark_figures)
    for note in run.meta.get("figure_notes", []):
        print(f"robocal benchmark: {note}", file=sys.stderr)
    if not args.quiet:
        print(console_summary(run.records, run.meta, paths))
    if run.meta["errors"]:
        print(f"robocal benchmark: {len(run.meta['errors'])} task(s) failed; see errors in "
              f"{paths['meta.json']}", file=sys.stderr)
        return 1
    return 0
