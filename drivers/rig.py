"""A calibration rig: joint source + drawstring + dial indicator, and settled sample capture.

A sample is taken only once the readings are settled: the longest recent run of readings whose spread
(max − min) stays within the tolerances (L, D in mm, each joint in degrees) must span ``hold_s`` seconds.
The sample is the mean over that run; its timestamp is the last reading's. A settled value outside the cable
range or the dial stroke is rejected (``OutOfRangeError``); transport faults during settling are retried with
exponential backoff up to ``retries`` consecutive faults.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np

from .base import (
    CableSensor,
    DeviceFault,
    DialIndicator,
    JointSource,
    OutOfRangeError,
    SettleTimeout,
    check_q,
)


@dataclass(frozen=True)
class CaptureSettings:
    """The [capture] section: settle tolerances, hold time, timeout (s), retries and backoff (s)."""

    tolerance_L_mm: float = 0.1
    tolerance_D_mm: float = 0.03
    tolerance_q_deg: float = 0.01
    hold_s: float = 0.5
    timeout_s: float = 10.0
    retries: int = 3
    backoff_s: float = 0.2
    poll_s: float = 0.05
    reach_tolerance_deg: float = 0.05


@dataclass(frozen=True)
class Sample:
    """One captured sample: joints (6,) deg, cable L and dial D in mm, wall-clock timestamp (s)."""

    pose_id: str
    plane: str
    q_deg: tuple[float, ...]
    L_mm: float
    D_mm: float
    timestamp: float
    source: str
    n_readings: int = 0
    faults: int = 0


class Rig:
    """The three devices plus their ranges; ``capture`` returns a settled ``Sample``."""

    def __init__(
        self,
        cable: CableSensor,
        dial: DialIndicator,
        joints: JointSource,
        settings: CaptureSettings | None = None,
        cable_range_mm: tuple[float, float] = (0.0, math.inf),
        dial_stroke_mm: tuple[float, float] = (0.0, math.inf),
        source: str = "rig",
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        parallel: bool = True,
    ) -> None:
        self.cable = cable
        self.dial = dial
        self.joints = joints
        self.settings = settings or CaptureSettings()
        self.cable_range_mm = cable_range_mm
        self.dial_stroke_mm = dial_stroke_mm
        self.source = source
        self.fault_counts: Counter[str] = Counter()
        self.recent_faults: deque[str] = deque(maxlen=50)  # "<kind>: <message>" of the last faults, for reports
        self._clock = clock
        self._sleep = sleep
        self.parallel = parallel
        self._pool: ThreadPoolExecutor | None = None

    def read_once(self) -> tuple[tuple[float, ...], float, float]:
        """One unsettled reading of each device: (q (6,) deg, L mm, D mm).

        With ``parallel`` (default) the three devices are read concurrently, so the readings are nearly
        simultaneous and a cycle takes the slowest device's time, not the sum (devices sharing an RS485 bus
        still take turns). The first fault (joints, cable, dial order) is raised after all reads finished.
        """
        devices = (self.joints, self.cable, self.dial)
        if not self.parallel:
            rq, rc, rd = (d.read() for d in devices)
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=3, thread_name_prefix="rig-read")
            futures = [self._pool.submit(d.read) for d in devices]
            wait(futures)
            for f in futures:
                exc = f.exception()
                if exc is not None:
                    raise exc
            rq, rc, rd = (f.result() for f in futures)
        return check_q(rq.value, f"{self.joints.name}: reading"), float(rc.value), float(rd.value)

    def check_ranges(self, L_mm: float, D_mm: float) -> None:
        """Raise ``OutOfRangeError`` with a clear message when L or D is outside the configured range."""
        lo, hi = self.cable_range_mm
        if not lo <= L_mm <= hi:
            raise OutOfRangeError(f"{self.cable.name}: reading {L_mm:.3f} mm is outside the range [{lo:g}, {hi:g}] mm")
        lo, hi = self.dial_stroke_mm
        if not lo <= D_mm <= hi:
            hint = " (no contact with the plane?)" if D_mm < lo else " (pressed beyond the stroke)"
            raise OutOfRangeError(
                f"{self.dial.name}: reading {D_mm:.3f} mm is outside the stroke [{lo:g}, {hi:g}] mm{hint}"
            )

    def capture(self, plane: str, pose_id: str = "", target_q: Sequence[float] | None = None) -> Sample:
        """Poll until settled (and, with ``target_q``, until the joints are within ``reach_tolerance_deg``).

        Raises ``SettleTimeout`` (not settled / target not reached in ``timeout_s``), ``OutOfRangeError``, or the
        last ``DeviceFault`` after more than ``retries`` consecutive faults.
        """
        s = self.settings
        tol = np.array([s.tolerance_q_deg] * 6 + [s.tolerance_L_mm, s.tolerance_D_mm])
        target = None if target_q is None else np.asarray(check_q(target_q, "target pose"))
        t0 = self._clock()
        times: list[float] = []
        rows: list[np.ndarray] = []
        stamps: list[float] = []
        consecutive = 0
        faults = 0
        reach_err = 0.0
        spread = np.zeros(8)
        while True:
            if self._clock() - t0 > s.timeout_s:
                where = f" at pose {pose_id}" if pose_id else ""
                if target is not None and reach_err > s.reach_tolerance_deg:
                    raise SettleTimeout(
                        f"robot did not reach the pose{where} within {s.timeout_s:g} s "
                        f"(max joint error {reach_err:.3f}° > {s.reach_tolerance_deg:g}°)"
                    )
                raise SettleTimeout(
                    f"readings did not settle{where} within {s.timeout_s:g} s (spread L {spread[6]:.3f} mm, "
                    f"D {spread[7]:.3f} mm, joints {spread[:6].max():.4f}°; tolerance L {s.tolerance_L_mm:g} mm, "
                    f"D {s.tolerance_D_mm:g} mm, joints {s.tolerance_q_deg:g}°, hold {s.hold_s:g} s)"
                )
            try:
                q, L, D = self.read_once()
            except DeviceFault as exc:
                self.fault_counts[exc.kind] += 1
                self.recent_faults.append(f"{exc.kind}: {exc}")
                faults += 1
                consecutive += 1
                if consecutive > s.retries:
                    raise
                self._sleep(s.backoff_s * 2 ** (consecutive - 1))
                continue
            consecutive = 0
            now = self._clock()
            if target is not None:
                reach_err = float(np.max(np.abs(np.asarray(q) - target)))
                if reach_err > s.reach_tolerance_deg:
                    times.clear()
                    rows.clear()
                    stamps.clear()
                    self._sleep(s.poll_s)
                    continue
            times.append(now)
            rows.append(np.array([*q, L, D]))
            stamps.append(time.time())
            arr = np.stack(rows)
            spread = arr.max(axis=0) - arr.min(axis=0)  # reported on timeout: the run plus the newest reading
            # drop the oldest readings until the run is within tolerance
            while len(rows) > 1 and not np.all(arr.max(axis=0) - arr.min(axis=0) <= tol):
                times.pop(0)
                rows.pop(0)
                stamps.pop(0)
                arr = arr[1:]
            if len(rows) >= 2 and times[-1] - times[0] >= s.hold_s:
                mean = arr.mean(axis=0)
                self.check_ranges(float(mean[6]), float(mean[7]))
                return Sample(
                    pose_id=pose_id,
                    plane=plane,
                    q_deg=tuple(float(v) for v in mean[:6]),
                    L_mm=float(mean[6]),
                    D_mm=float(mean[7]),
                    timestamp=stamps[-1],
                    source=self.source,
                    n_readings=len(rows),
                    faults=faults,
                )
            if s.poll_s > 0:
                self._sleep(s.poll_s)

    def close(self) -> None:
        """Close all devices (errors ignored)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for dev in (self.joints, self.cable, self.dial):
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - closing must not mask the real error
                pass
