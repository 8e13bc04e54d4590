"""Summaries and tables of a benchmark run: Table III (accuracy), IV (iterations, time), V (calibrated DH), the
comparison with the paper's numbers, the best method per dataset and the console summary. Markdown text only."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..render import Column, Table, fmt, md_table
from .paper import PAPER_TABLE3, PAPER_TABLE4
from .protocol import METRICS, SCORED_ON

SUMMARY_FIELDS: tuple[str, ...] = (*METRICS, "iterations", "time_s", "cpu_s", "solve_time_s", "train_rmse_mm")
SCORED_CAPTION = (f"Scored on every held-out row (`metrics.{SCORED_ON}` of the calibration result, rows flagged as "
                  "gross glitches included, as in the paper's protocol; results.json also has "
                  "`rmse_without_glitches_mm`, the `metrics.test` RMSE without them).")

Summary = dict[tuple[str, str], dict[str, tuple[float, float]]]


def summarise(records: Sequence[dict[str, Any]]) -> Summary:
    """(dataset, method) → {field: (mean, std)} over repeats for the metrics, iterations and times.

    std is the sample standard deviation (ddof=1), 0 for a single repeat.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for rec in records:
        groups.setdefault((rec["dataset"], rec["method"]), []).append(rec)
    out: Summary = {}
    for key, recs in groups.items():
        stats: dict[str, tuple[float, float]] = {}
        for f in SUMMARY_FIELDS:
            v = np.array([float(r[f]) for r in recs], dtype=float)
            stats[f] = (float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else 0.0)
        out[key] = stats
    return out


def pm(mean: float, std: float, fmt: str = ".3f") -> str:
    """'mean ± std' with ``fmt``."""
    return f"{mean:{fmt}} ± {std:{fmt}}"


def methods_in(records: Sequence[dict[str, Any]]) -> list[str]:
    """The methods of ``records`` in order of appearance, 'Before' left out."""
    return [m for m in dict.fromkeys(r["method"] for r in records) if m != "Before"]


def datasets_in(records: Sequence[dict[str, Any]]) -> list[str]:
    """The datasets of ``records`` in order of appearance."""
    return list(dict.fromkeys(r["dataset"] for r in records))


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> Table:
    """A renderer table of text columns named ``headers`` (every cell already formatted; ``–`` for no value)."""
    return Table(tuple(Column(h) for h in headers), tuple(tuple(r) for r in rows))


def table3_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Table III layout: rows Before, M1..M9; per dataset RMSE / Mean / MAX (mm) as mean ± std over repeats."""
    s = summarise(records)
    dsets = datasets_in(records)
    rows = []
    for m in ["Before", *methods_in(records)]:
        cells = [m]
        for d in dsets:
            st = s.get((d, m))
            cells += [pm(*st[f]) if st else "–" for f in METRICS]
        rows.append(cells)
    heads = ["Algorithm"] + [f"{d} {c}" for d in dsets for c in ("RMSE/mm", "Mean/mm", "MAX/mm")]
    lines = [md_table(_table(heads, rows))]
    n_rep = max((r["repeat"] for r in records), default=0) + 1
    lines += ["", f"Held-out cable-length residual, mean ± std over {n_rep} repeats. {SCORED_CAPTION} 'Mean' is the "
              "mean absolute error (the paper's 'STD' column, by its formula). 'Before': nominal kinematics with the "
              "sensor set-up fitted on the same training split."]
    return "\n".join(lines) + "\n"


def table4_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Table IV layout: per dataset the iterations and time per fit (s) of each method, mean ± std; then our
    time per fit next to the paper's with the ratio."""
    s = summarise(records)
    dsets = datasets_in(records)
    methods = methods_in(records)
    rows: list[list[str]] = []
    for d in dsets:
        it = [pm(*s[(d, m)]["iterations"], ".1f") if (d, m) in s else "–" for m in methods]
        tm = [pm(*s[(d, m)]["time_s"], ".3g") if (d, m) in s else "–" for m in methods]
        rows += [[d, "Iteration", *it], ["", "Time/s", *tm]]  # the dataset cell spans its two rows
    vs_paper = []
    for d in dsets:
        for m in methods:
            if (d, m) not in s:
                continue
            ours = s[(d, m)]["time_s"][0]
            paper = PAPER_TABLE4.get(d, {}).get(m)
            ratio = f"{paper[1] / ours:.0f}×" if paper and ours > 0 else "–"
            vs_paper.append([d, m, f"{ours:.3g}", f"{paper[1]}" if paper else "–", ratio])
    lines = [md_table(_table(["Dataset", "Item", *methods], rows)),
             "", "Time/s: wall time of one calibration (set-up fit, identifiability, solver, metrics; M9 also the "
             "configuration selection) with the shared model choice, in one worker process.", "",
             "### Time per fit against the paper's Table IV", "",
             md_table(_table(["Dataset", "Method", "ours/s", "paper/s", "paper ÷ ours"], vs_paper))]
    return "\n".join(lines) + "\n"


_T5_PARAMS = (("alpha", "deg", "α/°", "Δα/°"), ("a", "mm", "a/mm", "Δa/mm"), ("d", "mm", "d/mm", "Δd/mm"),
              ("theta_offset", "deg", "θ offset/°", "Δθ/°"))


def _table5(dh_table: Sequence[dict[str, Any]]) -> Table:
    """Table V layout as a renderer table: one row per joint, each DH parameter calibrated and its delta against
    nominal (4 decimals; RESULT.json ``dh_table`` rows)."""
    cols = (Column("Joint"), *(Column(h) for _, _, value, delta in _T5_PARAMS for h in (value, delta)))
    rows = tuple((str(row["joint"]), *(c for key, unit, _, _ in _T5_PARAMS
                                       for c in (fmt(float(row[f"{key}_{unit}"]), 4),
                                                 fmt(float(row[f"delta_{key}_{unit}"]), 4, signed=True))))
                 for row in dh_table)
    return Table(cols, rows)


def table5_markdown(dh_table: Sequence[dict[str, Any]] | None, method: str, dataset: str, repeat: int) -> str:
    """Table V layout: calibrated DH per joint with deltas against nominal."""
    title = f"Calibrated DH parameters after {method} on {dataset} (repeat {repeat}), deltas against nominal."
    if not dh_table:
        return f"{title}\n\nNot available: {method} was not run or failed.\n"
    lines = [title, "", md_table(_table5(dh_table))]
    lines += ["", "θ offset: added to the joint reading (the nominal offsets are 0; Table I's θ column is the home "
              "pose). A delta of exactly 0 means the parameter was kept at nominal (not identifiable, or the model "
              "choice kept the nominal kinematics)."]
    return "\n".join(lines) + "\n"


def table3_vs_paper_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Per dataset: our held-out RMSE / Mean / MAX (mean ± std) next to the paper's Table III means."""
    s = summarise(records)
    lines: list[str] = []
    for d in datasets_in(records):
        rows = []
        for m in ["Before", *methods_in(records)]:
            st = s.get((d, m))
            if st is None:
                continue
            paper = PAPER_TABLE3.get(m, {}).get(d)
            cells = [m]
            for j, f in enumerate(METRICS):
                cells += [pm(*st[f]), f"{paper[j]:.3f}" if paper else "–"]
            rows.append(cells)
        heads = ["Algorithm", "RMSE/mm ours", "paper", "Mean/mm ours", "paper 'STD'", "MAX/mm ours", "paper"]
        lines += [f"**{d}**", "", md_table(_table(heads, rows)), ""]
    lines.append(SCORED_CAPTION)
    return "\n".join(lines) + "\n"


def parse_markdown_table(text: str) -> list[list[str]]:
    """The first markdown table of ``text`` as rows of cells (header first, separator dropped)."""
    rows: list[list[str]] = []
    started = False
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|") and s.endswith("|"):
            started = True
            cells = [c.strip() for c in s[1:-1].split("|")]
            if all(set(c) <= set("-: ") and c for c in cells):
                continue
            rows.append(cells)
        elif started:
            break
    return rows


def best_methods(records: Sequence[dict[str, Any]], tol_mm: float = 5e-4) -> dict[str, tuple[list[str], float, float]]:
    """dataset → (methods whose mean held-out RMSE is within ``tol_mm`` of the lowest, that lowest mean, its std);
    Before excluded. Several methods are listed when they tie (e.g. all of them keep the nominal kinematics)."""
    s = summarise(records)
    out: dict[str, tuple[list[str], float, float]] = {}
    for d in datasets_in(records):
        cand = [(s[(d, m)]["rmse_mm"][0], m) for m in methods_in(records) if (d, m) in s]
        if cand:
            v, m = min(cand)
            tied = [mm for vv, mm in cand if vv <= v + tol_mm]
            out[d] = (tied, v, s[(d, m)]["rmse_mm"][1])
    return out


def console_summary(records: Sequence[dict[str, Any]], meta: dict[str, Any],
                    paths: dict[str, Path] | None = None) -> str:
    """What ``robocal benchmark`` prints: wall time, Table III, best method per dataset, outputs."""
    lines = [f"robocal benchmark: {meta['n_fits']} fits ({len(meta['methods'])} methods × "
             f"{len(meta['protocol']['datasets'])} datasets × {len(meta['protocol']['seeds'])} repeats) in "
             f"{meta['wall_time_s']:.1f} s wall on {meta['jobs']} worker(s)", "", table3_markdown(records)]
    s = summarise(records)
    for d, (meths, v, sd) in best_methods(records).items():
        before = s.get((d, "Before"), {}).get("rmse_mm", (float("nan"), 0.0))
        lines.append(f"{d}: best {', '.join(meths)} RMSE {v:.3f} ± {sd:.3f} mm (Before {before[0]:.3f} mm)")
    for note in meta.get("skipped", []):
        lines.append(f"skipped: {note}")
    for note in meta.get("figure_notes", []):
        lines.append(f"figures: {note}")
    if meta.get("errors"):
        lines.append(f"{len(meta['errors'])} task(s) failed; see errors in meta.json")
    if paths:
        lines.append("wrote " + ", ".join(sorted(paths)) + f" to {next(iter(paths.values())).parent}")
    return "\n".join(lines)
