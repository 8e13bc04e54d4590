"""The files of a benchmark run: results.json, table3.md, table4.md, table5.md, meta.json, and the figures
through a figure writer (``robocal_plots.write_benchmark_figures``: plotly, drawn once, HTML + PNG)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..io.writers import write_text_atomic
from ..jsonutil import json_default
from .runner import BenchmarkRun
from .tables import best_methods, summarise, table3_markdown, table4_markdown, table5_markdown

# (run, out_dir) → (file name → path, notes); a note is one line on a figure that could not be written in full
FigureWriter = Callable[[BenchmarkRun, Path], tuple[dict[str, Path], list[str]]]


def table5_method(run: BenchmarkRun) -> str | None:
    """The method whose calibrated DH is Table V: M9, else M8, else the first method with figure details."""
    fits = run.details.get("fits", {})
    return next((m for m in ("M9", "M8") if m in fits), next(iter(fits), None))


def write_outputs(run: BenchmarkRun, out_dir: str | Path, figures: FigureWriter | None = None) -> dict[str, Path]:
    """Write results.json, table3–5.md, the figures (with ``figures``, unless the run was made without them)
    and meta.json into ``out_dir``; returns file name → path. The figure writer's notes go into meta.json and
    ``run.meta["figure_notes"]`` (for the console)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    def put(name: str, text: str) -> None:
        write_text_atomic(out / name, text)
        paths[name] = out / name

    put("results.json", json.dumps(run.records, indent=1, default=json_default, allow_nan=True) + "\n")
    t5 = table5_method(run)
    fits = run.details.get("fits", {})
    put("table3.md", table3_markdown(run.records))
    put("table4.md", table4_markdown(run.records))
    put("table5.md", table5_markdown(fits.get(t5, {}).get("dh_table") if t5 else None, t5 or "M9",
                                     run.details.get("dataset", "H3"), run.details.get("repeat", 0)))
    meta: dict[str, Any] = dict(run.meta)
    meta["table5_method"] = t5
    meta["summary"] = {f"{d}/{m}": v for (d, m), v in summarise(run.records).items()}
    meta["best"] = best_methods(run.records)
    if run.details.get("fig2"):
        meta["fig2"] = [dict(d) for d in run.details["fig2"]]
    if figures is not None and run.meta.get("options", {}).get("figures", True):
        fig_paths, notes = figures(run, out)
        paths.update(fig_paths)
        if notes:
            meta["figure_notes"] = run.meta["figure_notes"] = notes
    put("meta.json", json.dumps(meta, indent=1, default=json_default) + "\n")
    return paths
