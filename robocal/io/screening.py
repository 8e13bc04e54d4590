"""Screening: exact duplicates, gross outliers (glitches, value outliers) and unit look-alikes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from ..data import FloatArray


@dataclass(frozen=True)
class Screening:
    """Gross-outlier screening thresholds (see the module docstring).

    Tuned on HSR-P: genuine motion reaches at most 2.4 typical steps from the running median, the entry errors at
    least 5.9, hence ``spike_threshold`` 4 (doubled for the first/last ``window // 2`` samples, whose median is
    off-centre). A value written with more decimals than 99 % of its column (a typed extra digit, e.g. -358.2291
    among -358.281, -358.298) is held to ``precision_factor`` × the threshold (HSR-P: 2.7 for the one such error,
    at most 1.1 for the ten genuine 4-decimal readings). Genuine values sit within 3.5 robust SDs of their plane's
    median, hence ``value_threshold`` 12. ``step_floor`` (q deg, L mm, D mm) keeps near-constant columns from
    flagging encoder-resolution noise. A value detector that would flag more than ``max_outlier_fraction`` of a
    column is treated as seeing a genuine cluster and flags nothing there. Groups with fewer than ``min_rows``
    valid values are not screened.
    """

    spike_threshold: float = 4.0
    value_threshold: float = 12.0
    window: int = 5
    step_quantile: float = 0.9
    step_floor: tuple[float, float, float] = (0.01, 0.1, 0.01)
    max_outlier_fraction: float = 0.01
    min_rows: int = 10
    precision_factor: float = 0.5



def _screen_column(
    v: FloatArray, digits: Callable[[NDArray[np.intp]], NDArray[np.int64]], c: int, scr: Screening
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
    floor = scr.step_floor[0] if c < 6 else scr.step_floor[1] if c == 6 else scr.step_floor[2]
    unit = "deg" if c < 6 else "mm"
    # value detector (median / MAD of the values)
    med = float(np.median(v))
    scale = max(1.4826 * float(np.median(np.abs(v - med))), floor)
    z = np.abs(v - med) / scale
    far = z > scr.value_threshold
    if int(far.sum()) > max(1, int(scr.max_outlier_fraction * m)):
        far[:] = False  # a genuine cluster of poses, not isolated entry errors
    # glitch detector (centred running median, typical step)
    step = max(float(np.quantile(np.abs(np.diff(v)), scr.step_quantile)), floor)
    h = scr.window // 2
    wmed = np.median(sliding_window_view(v, scr.window), axis=1)
    local = np.concatenate([np.full(h, wmed[0]), wmed, np.full(h, wmed[-1])])
    ratio = np.abs(v - local) / step
    thr = np.full(m, scr.spike_threshold)
    thr[:h] *= 2.0
    thr[m - h :] *= 2.0
    dec = np.zeros(m, dtype=np.int64)
    typical = 0
    maybe = np.flatnonzero((ratio > scr.precision_factor * thr) & (ratio <= thr))
    if len(maybe):
        sample = np.unique(np.linspace(0, m - 1, min(m, 2000)).astype(np.intp))
        typical = int(np.quantile(digits(sample), 0.99, method="lower"))
        dec[maybe] = digits(maybe)
        thr[maybe[dec[maybe] > typical]] *= scr.precision_factor
    excess = dec > typical
    jump = ratio > thr
    out: list[tuple[int, str, str]] = []
    for k in np.flatnonzero(far | jump):
        parts = []
        if far[k]:
            parts.append(f"is {z[k]:.0f} robust SDs from the median {med:.6g} of its plane (scale {scale:.3g})")
        if jump[k]:
            why = ""
            if excess[k] and ratio[k] <= scr.spike_threshold:
                why = f"; it has {dec[k]} decimals where its column has {typical}: an extra digit?"
            parts.append(
                f"jumps away from its neighbours and back (running median {local[k]:.6g}, deviation "
                f"{abs(v[k] - local[k]):.3g} = {ratio[k]:.1f}× the typical step {step:.3g}{why})"
            )
        msg = f"{v[k]:.10g} {unit} {' and '.join(parts)}; likely a data-entry error"
        out.append((int(k), msg, "outlier" if far[k] else "glitch"))
    return out
