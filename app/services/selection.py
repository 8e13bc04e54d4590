"""Measurement configuration selection in the wizard: one call of the core's selection, saved with the session."""

from __future__ import annotations

import io
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import sessions as store
from robocal.calibrate import training_positions
from robocal.data import Dataset
from robocal.kinematics import RobotModel

from .. import model_cache
from ..state import (
    WizardState,
)
from .data import LoadedData, safe_filename, sample_keys
from .session import save_fields
from .setup import build_options


# ------------------------------------------------------------------------------------------------ selection
def prefetch_model_choice(ds: Dataset, robot: RobotModel, state: WizardState, owner: str = "") -> bool:
    """Start, in a background thread, the model choice that the selection preview and the calibration of these
    data and settings will need, so that the operator's click finds it made (``app.model_cache`` shares it; a
    click while it runs waits for it instead of computing it twice). False when it is known or being computed, or
    the data are too few. A failure is not reported here: the click computes it again and shows the error.
    ``owner`` (the wizard session's id): its older prefetch that nobody waits for stops (the data changed)."""
    try:
        opts = build_options(state, "lm", select=True)
    except ValueError:
        return False
    return len(ds) >= 12 and model_cache.prefetch(ds, robot, opts, owner)


CURVE_REACH = 2  # the index-vs-k curve runs to this many times k (what more poses would add; 3k took twice as long)


def compute_selection(ds: Dataset, robot: RobotModel, state: WizardState, curve_points: int = 8,
                      progress: model_cache.Progress | None = None) -> dict[str, Any]:
    """MCS preview on the training split: robocal.mcs.select with the model calibrate() will use (the same model
    choice — computed here once, with ``progress``, and reused by the calibration — the same noise levels and
    fit, so the same rows, glitches skipped alike). Returns the selected sample positions in ``ds``, their
    rows/lines/keys, the index value, whether the model choice was already known (``model_choice_known``: made
    or being made before the call, so the call did not compute it), and the index-vs-k curve (about ``curve_points`` values of k per plane:
    from 2 to the chosen k, then 1.5k and CURVE_REACH·k, capped by the smallest plane; the curve's greedy build is the exchange's start, so every
    round beyond k is extra work in the click)."""
    import time

    from robocal.mcs import select

    t0 = time.perf_counter()
    opts = build_options(state, "lm", select=True)
    k = int(state.select_k)
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    choice, choice_known = model_cache.get(ds, robot, opts, progress=progress)
    t_choice = time.perf_counter() - t0
    train_pos = training_positions(ds, opts)
    train = ds.subset(train_pos)
    smallest = min(int(np.sum(train.plane == p)) for p in train.planes)
    n_pl = len(train.planes)
    start = choice.starts.get("kinematic")
    kmax = max(2, min(smallest, CURVE_REACH * k))
    k_in = max(2, min(k, kmax))
    beyond = np.linspace(k_in, kmax, 3)[1:] if kmax > k_in else []
    ks_per = sorted({int(round(v)) for v in (*np.geomspace(2, k_in, max(curve_points - 2, 2)), *beyond)}
                    | {min(k, smallest)})
    if progress is not None:
        progress(1, 1, f"selecting {k} poses per plane from {len(train)} training samples")
    sel = select(train, robot, choice.config, choice.kinematics, k, index=state.select_index, selector=state.selector,
                 seed=state.seed, noise=choice.noise, start=start if start is not None and start[0].n_samples == len(train)
                 else None, curve_k=ks_per)
    model_cache.remember_selection(ds, robot, opts, sel)
    pos = train_pos[sel.indices]
    keys = sample_keys(ds)
    curve_k, curve_v = sel.curve or ([], [])
    glitch_pos = train_pos[sel.glitches]
    return {
        "indices": [int(v) for v in ds.row[pos] - 1] if not ds.sheet.astype(bool).any() else [int(v) for v in pos],
        "positions": [int(v) for v in pos],
        "keys": [str(v) for v in keys[pos]],
        "rows": [int(v) for v in ds.row[pos]],
        "lines": [int(v) for v in ds.line[pos]],
        "sheets": [str(v) for v in ds.sheet[pos]],
        "planes": [str(v) for v in ds.plane[pos]],
        "k_per_plane": k,
        "index": state.select_index,
        "selector": state.selector,
        "value": float(sel.result.value),
        "observability": sel.observability(),
        "parameters": list(sel.names),
        "k": [int(v) for v in curve_k],
        "values": [float(v) for v in curve_v],
        "curve_method": "round-robin greedy build (a lower bound of the exchange optimum; the chosen k is exchanged)",
        "glitches_skipped": [int(v) for v in ds.row[glitch_pos]],
        "glitches_skipped_lines": [int(v) for v in ds.line[glitch_pos]],
        "n_train": len(train),
        "n_planes": n_pl,
        "time_s": {"model_choice": t_choice, "total": time.perf_counter() - t0},
        "model_choice_known": bool(choice_known),  # made (or in flight) before this call: not computed by it
        "settings": {"anchor": choice.config.anchor, "kinematics": choice.kinematics, "seed": state.seed,
                     "test_fraction": state.test_fraction},
    }


def save_selection(session: store.Session, sel: Mapping[str, Any]) -> WizardState:
    store.save_selection(session, sel)
    return save_fields(session, selection_done=True)


def selection_positions(sel: Mapping[str, Any] | None, loaded: LoadedData, ds: Dataset) -> np.ndarray:
    """Positions in ``ds`` of a stored selection's keys (those still present)."""
    if not sel or "keys" not in sel:
        return np.zeros(0, dtype=np.int64)
    keys = sample_keys(ds)
    return np.flatnonzero(np.isin(keys, np.asarray(sel["keys"], dtype=str)))


def poses_csv(ds: Dataset, positions: np.ndarray) -> bytes:
    """Poses to measure: q1..q6, plane, pose_id (the drivers' POSES.csv format, read by ``robocal capture``)."""
    buf = io.StringIO()
    buf.write("q1,q2,q3,q4,q5,q6,plane,pose_id\n")
    keys = sample_keys(ds)
    for i in np.asarray(positions, dtype=np.int64).tolist():
        q = ",".join(repr(float(v)) for v in ds.q_deg[i])
        pid = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{ds.plane[i]}-{keys[i]}")
        buf.write(f"{q},{ds.plane[i]},{pid}\n")
    return buf.getvalue().encode("utf-8")


def plan_from_candidates(data: bytes, filename: str, robot: RobotModel, k: int, index: str, selector: str,
                         seed: int) -> dict[str, Any]:
    """Pose planning before measuring (``robocal select``): which candidate rows to measure."""
    import tempfile

    from robocal.planning import plan_selection

    name = safe_filename(filename)
    if Path(name).suffix.lower() not in (".csv", ".txt", ".tsv"):
        raise ValueError(f"{name}: expected a CSV of candidate poses (q1..q6[, plane])")
    if len(data) > 20_000_000:
        raise ValueError(f"{name}: larger than 20 MB")
    with tempfile.TemporaryDirectory(prefix="robocal-plan-") as d:
        p = Path(d) / name
        p.write_bytes(data)
        try:
            return plan_selection(p, robot, k=k, index=index, method=selector, seed=seed)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None
