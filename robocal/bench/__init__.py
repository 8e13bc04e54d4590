"""The paper reproduction benchmark (Section IV): methods M1–M9 on H1–H3 with repeated random splits.

* :mod:`.protocol` — datasets, splits, methods, options (what a run is);
* :mod:`.tasks` — what a worker process does (model choice and 'Before', one fit, one plane of Fig. 2);
* :mod:`.runner` — :func:`run_benchmark`: the tasks in worker processes, with progress;
* :mod:`.tables` — Tables III–V, the comparison with the paper, the console summary;
* :mod:`.outputs` — results.json, meta.json, table3–5.md (figures through a writer: ``robocal_plots``);
* :mod:`.paper` — the paper's published numbers.

Numerics and text only (numpy/scipy); the ``robocal benchmark`` command is app/benchmark_cli.py, the figures are
``robocal_plots``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .paper import PAPER_TABLE3, PAPER_TABLE4, PAPER_TABLE5
from .protocol import (
    FIGURES,
    METRICS,
    PAPER_DATASETS,
    PAPER_METHODS,
    SCORED_ON,
    BenchmarkOptions,
    MethodSpec,
    dataset_planes,
    resolve_methods,
)
from .tables import (
    best_methods,
    console_summary,
    datasets_in,
    methods_in,
    parse_markdown_table,
    pm,
    summarise,
    table3_markdown,
    table3_vs_paper_markdown,
    table4_markdown,
    table5_markdown,
)

if TYPE_CHECKING:
    from .outputs import FigureWriter, table5_method, write_outputs
    from .runner import BenchmarkRun, Progress, StderrLines, run_benchmark

# the runner and the writers (calibration, solvers, data I/O) load on first use, so that importing the protocol
# for the ``robocal`` command line's defaults stays cheap
_LAZY = {"BenchmarkRun": "runner", "Progress": "runner", "StderrLines": "runner", "run_benchmark": "runner",
         "FigureWriter": "outputs", "table5_method": "outputs", "write_outputs": "outputs"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "FIGURES", "METRICS", "PAPER_DATASETS", "PAPER_METHODS", "PAPER_TABLE3", "PAPER_TABLE4", "PAPER_TABLE5",
    "SCORED_ON", "BenchmarkOptions", "BenchmarkRun", "FigureWriter", "MethodSpec", "Progress", "StderrLines",
    "best_methods", "console_summary", "dataset_planes", "datasets_in", "methods_in", "parse_markdown_table", "pm",
    "resolve_methods", "run_benchmark", "summarise", "table3_markdown", "table3_vs_paper_markdown",
    "table4_markdown", "table5_markdown", "table5_method", "write_outputs",
]
