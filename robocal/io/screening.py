"""Screening: exact duplicates, gross outliers (glitches, value outliers) and unit look-alikes.

Outlier screening runs per (sheet, plane) group, per column, in recording order, with two detectors:

* ``glitch``: a value that jumps away from a centred 5-sample running median and back, by more than
  ``spike_threshold`` times the typical step of that column (90th percentile of |Δ| between consecutive samples).
  A smooth recording moves so that a genuine motion never does this to one column alone, while typing errors (a
  missing decimal point, an extra or wrong digit) do. It runs only on columns that *are* recorded smoothly (typical
  step at most ``smooth_max`` robust SDs of the column): in an unordered pose set consecutive values are unrelated
  and a jump means nothing.
* ``outlier``: a value more than ``value_threshold`` robust standard deviations (1.4826·MAD) from the column median
  of its plane; this also works for unordered pose sets.

Both thresholds grow with the group size like Chauvenet's criterion (see :func:`size_factor`), so the number of
clean values flagged stays bounded as a recording grows instead of growing in proportion to it — for noise with
normal-like tails. With much heavier tails (e.g. Student-t, 3 degrees of freedom, dominating the step) the count
still grows with N, about half as fast as with fixed thresholds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from ..data import FloatArray
from ..metrics import normal_quantile, robust_sigma
from ._common import _RAD_LIMIT, BoolArray, IntpArray


@dataclass(frozen=True)
class Screening:
    """Gross-outlier screening thresholds (see the module docstring).

    Tuned on HSR-P (about 800 samples per plane): genuine motion reaches at most 2.4 typical steps from the running
    median, the entry errors at least 5.9, hence ``spike_threshold`` 4 (doubled for the first/last ``window // 2``
    samples, whose median is off-centre). A value written with more decimals than 99 % of its column (a typed extra
    digit, e.g. -358.2291 among -358.281, -358.298) is held to ``precision_factor`` × the threshold (HSR-P: 2.7 for
    the one such error, at most 1.1 for the ten genuine 4-decimal readings). Genuine values sit within 3.5 robust
    SDs of their plane's median, hence ``value_threshold`` 12. Both thresholds hold for groups up to
    ``reference_rows`` values and grow beyond (:func:`size_factor`). ``smooth_max``: the glitch detector runs on a
    column only when its typical step is at most this many robust SDs (HSR-P columns: 0.19–0.59; independent
    values, i.e. an unordered pose set: 1.8 and more). ``step_floor`` (q deg, L mm, D mm) keeps near-constant
    columns from flagging encoder-resolution noise. A value detector that would flag more than
    ``max_outlier_fraction`` of a column is treated as seeing a genuine cluster and flags nothing there. Groups with
    fewer than ``min_rows`` valid values are not screened.
    """

    spike_threshold: float = 4.0
    value_threshold: float = 12.0
    window: int = 5
    step_quantile: float = 0.9
    step_floor: tuple[float, float, float] = (0.01, 0.1, 0.01)
    max_outlier_fraction: float = 0.01
    min_rows: int = 10
    precision_factor: float = 0.5
    smooth_max: float = 1.0
    reference_rows: int = 1000


def size_factor(m: int, reference_rows: int) -> float:
    """Growth of a threshold with the group size ``m`` (≥ 1; 1 up to ``reference_rows``).

    Chauvenet's criterion on the robust scale: z(m) = Φ⁻¹(1 − 1/(4m)) is the two-sided normal quantile beyond which
    ``m`` clean values expect half a value; the factor is z(m) / z(reference_rows). At 33 000 values per plane
    (100k rows on 3 planes) it is 1.25.
    """
    if m <= reference_rows:
        return 1.0
    return normal_quantile(1.0 - 0.25 / m) / normal_quantile(1.0 - 0.25 / reference_rows)


def _screen_column(
    v: FloatArray, digits: Callable[[IntpArray], NDArray[np.int64]], c: int, scr: Screening
) -> list[tuple[int, str, str]]:
    """Glitch and value-outlier screening of one column of one group, ``v`` (m,) in recording order.

    ``digits(pos)`` gives the digits after the decimal point as written for positions ``pos`` of ``v``; a value
    with more digits than 99 % of its column (a typed extra digit?) is held to ``precision_factor`` times the
    glitch threshold. The column's precision is estimated from at most 2000 evenly spaced values.

    Returns (position in ``v``, message, kind) for flagged values, one entry per value: kind ``outlier`` when the
    value is far from the whole plane (the message then also reports a jump), else ``glitch``.
    """
    m = len(v)
    if m < max(scr.min_rows, scr.window):
        return []
    grow = size_factor(m, scr.reference_rows)
    floor = scr.step_floor[0] if c < 6 else scr.step_floor[1] if c == 6 else scr.step_floor[2]
    unit = "deg" if c < 6 else "mm"
    # value detector (median / MAD of the values)
    med = float(np.median(v))
    scale = max(robust_sigma(v), floor)
    z = np.abs(v - med) / scale
    far = z > scr.value_threshold * grow
    if int(far.sum()) > max(1, int(scr.max_outlier_fraction * m)):
        far[:] = False  # a genuine cluster of poses, not isolated entry errors
    # glitch detector (centred running median, typical step), on smoothly recorded columns only
    step = max(float(np.quantile(np.abs(np.diff(v)), scr.step_quantile)), floor)
    h = scr.window // 2
    wmed = np.median(sliding_window_view(v, scr.window), axis=1)
    local = np.concatenate([np.full(h, wmed[0]), wmed, np.full(h, wmed[-1])])
    ratio = np.abs(v - local) / step
    base = scr.spike_threshold * grow
    thr = np.full(m, base)
    thr[:h] *= 2.0
    thr[m - h :] *= 2.0
    dec = np.zeros(m, dtype=np.int64)
    typical = 0
    smooth = step <= scr.smooth_max * scale
    maybe = np.flatnonzero((ratio > scr.precision_factor * thr) & (ratio <= thr)) if smooth else np.zeros(0, np.intp)
    if len(maybe):
        sample = np.unique(np.linspace(0, m - 1, min(m, 2000)).astype(np.intp))
        typical = int(np.quantile(digits(sample), 0.99, method="lower"))
        dec[maybe] = digits(maybe)
        thr[maybe[dec[maybe] > typical]] *= scr.precision_factor
    excess = dec > typical
    jump = (ratio > thr) if smooth else np.zeros(m, dtype=bool)
    out: list[tuple[int, str, str]] = []
    for k in np.flatnonzero(far | jump):
        parts = []
        if far[k]:
            parts.append(f"is {z[k]:.0f} robust SDs from the median {med:.6g} of its plane (scale {scale:.3g})")
        if jump[k]:
            why = ""
            if excess[k] and ratio[k] <= base:
                why = f"; it has {dec[k]} decimals where its column has {typical}: an extra digit?"
            parts.append(
                f"jumps away from its neighbours and back (running median {local[k]:.6g}, deviation "
                f"{abs(v[k] - local[k]):.3g} = {ratio[k]:.1f}× the typical step {step:.3g}{why})"
            )
        msg = f"{v[k]:.10g} {unit} {' and '.join(parts)}; likely a data-entry error"
        out.append((int(k), msg, "outlier" if far[k] else "glitch"))
    return out


def screen_groups(
    values: FloatArray,
    usable: BoolArray,
    groups: list[IntpArray],
    digits_of: Callable[[int, IntpArray], NDArray[np.int64]],
    scr: Screening,
) -> list[tuple[int, int, str, str]]:
    """Outlier screening of every group (row indices in recording order) and column.

    ``values`` (n, 8) and ``usable`` (n, 8) as parsed; ``digits_of(c, idx)`` gives the decimals as written of
    column ``c`` at rows ``idx``. Returns (row index, column index, message, kind) per flagged value.
    """
    out: list[tuple[int, int, str, str]] = []
    for g in groups:
        for c in range(values.shape[1]):
            sel = g[usable[g, c]]

            def digits(pos: IntpArray, sel: IntpArray = sel, c: int = c) -> NDArray[np.int64]:
                return digits_of(c, sel[pos])

            for pos, msg, kind in _screen_column(values[sel, c], digits, c, scr):
                out.append((int(sel[pos]), c, msg, kind))
    return out


def duplicate_pairs(values: FloatArray, pcode: NDArray[np.intp], valid: BoolArray) -> list[tuple[int, int]]:
    """(later copy, first occurrence) row-index pairs of exact duplicates among valid rows (same q, L, D, plane)."""
    vidx = np.flatnonzero(valid)
    if not len(vidx):
        return []
    # a 64-bit hash per row (FNV-1a over the bit patterns; + 0.0: -0 equals 0); the first row of each hash by
    # np.unique (stable: the earliest), each pair then compared exactly
    bits = np.ascontiguousarray(np.column_stack([values[vidx] + 0.0, pcode[vidx].astype(np.float64)])).view(np.uint64)
    h = np.full(len(vidx), 0xCBF29CE484222325, dtype=np.uint64)
    for k in range(bits.shape[1]):
        h = (h ^ bits[:, k]) * np.uint64(0x100000001B3)
    _, first_pos, hid = np.unique(h, return_index=True, return_inverse=True)
    first_of = vidx[first_pos[hid]]
    pairs = [(int(vidx[d]), int(first_of[d])) for d in np.flatnonzero(first_of != vidx)]
    return [(i, j) for i, j in pairs if np.array_equal(values[i], values[j]) and pcode[i] == pcode[j]]


def unit_look_alikes(q_deg: FloatArray, L_mm: FloatArray | None) -> list[tuple[str, str]]:
    """(column, message) for values that look like the wrong unit: joint angles in radians, L in metres.

    ``q_deg`` (n, 6) and ``L_mm`` (n,) of the valid rows (``L_mm`` None for candidate poses); needs 10 rows.
    """
    out = []
    if len(q_deg) >= 10 and float(np.max(np.abs(q_deg))) < _RAD_LIMIT and float(np.max(np.ptp(q_deg, axis=0))) > 0.05:
        out.append(
            ("q1..q6", f"all joint values are within ±{_RAD_LIMIT:.2f}: they look like radians, but degrees are expected")
        )
    if L_mm is not None and len(L_mm) >= 10 and float(np.max(L_mm)) < 5.0:
        out.append(("L", "all L values are below 5: they look like metres, but millimetres are expected"))
    return out


__all__ = ["Screening", "duplicate_pairs", "screen_groups", "size_factor", "unit_look_alikes"]
