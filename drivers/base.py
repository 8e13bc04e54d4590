"""Device interfaces shared by the real drivers and the simulator: readings, errors, protocols.

A device ``read()`` returns a :class:`Reading` (value, wall-clock timestamp in s since the epoch, raw frame).
Sensors report mm (float); joint sources report the six joint angles in degrees (tuple of 6 floats).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable


@dataclass(frozen=True)
class Reading:
    """One device reading: ``value`` (mm, or a (6,) tuple of degrees for joints), ``timestamp`` (s, epoch), ``raw``."""

    value: Any
    timestamp: float
    raw: bytes


class DeviceFault(Exception):
    """A transport-level failure of one request; retrying may help. ``kind`` names the fault for reports."""

    kind = "fault"


class DeviceTimeout(DeviceFault):
    """No answer within the timeout."""

    kind = "timeout"


class FrameError(DeviceFault):
    """An answer arrived but could not be decoded."""

    kind = "frame"


class CrcError(FrameError):
    """A Modbus RTU frame with a wrong CRC."""

    kind = "crc"


class GarbageError(FrameError):
    """Bytes that are not a valid answer (noise on the line, wrong baud rate, unparsable line)."""

    kind = "garbage"


class DeviceDisconnected(DeviceFault):
    """The port vanished or cannot be opened (cable unplugged, adapter removed)."""

    kind = "unplug"


class DeviceError(DeviceFault):
    """The device answered with an error (Modbus exception response, ``ERR`` line)."""

    kind = "device"


class CaptureError(Exception):
    """A sample could not be captured at a pose. ``kind`` names the reason for reports."""

    kind = "capture"


class SettleTimeout(CaptureError):
    """Readings did not become stable (or the robot did not reach the pose) within the timeout."""

    kind = "unstable"


class OutOfRangeError(CaptureError):
    """A settled reading lies outside the sensor's range or the dial's stroke."""

    kind = "out_of_range"


class CaptureAborted(Exception):
    """The operator stopped the capture (stdin closed, interrupt)."""


@runtime_checkable
class Device(Protocol):
    """Anything that can be read."""

    name: str

    def read(self) -> Reading: ...

    def close(self) -> None: ...


@runtime_checkable
class CableSensor(Device, Protocol):
    """A drawstring (cable) displacement sensor; ``read().value`` is the cable length in mm."""


@runtime_checkable
class DialIndicator(Device, Protocol):
    """A dial indicator; ``read().value`` is the spindle reading in mm (0 or outside the stroke: no contact)."""


@runtime_checkable
class JointSource(Device, Protocol):
    """The robot's joint angles; ``read().value`` is a tuple of six angles in degrees.

    ``can_move`` tells whether ``move_to`` commands the robot; sources that cannot move raise ``DeviceError``.
    """

    can_move: bool

    def move_to(self, q_deg: Sequence[float]) -> None: ...


def check_q(q_deg: Sequence[float] | Sequence[str], what: str = "joint values") -> tuple[float, ...]:
    """Six finite floats (degrees) or a ValueError naming ``what``."""
    try:
        vals = tuple(float(v) for v in q_deg)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected 6 numbers, got {q_deg!r}") from None
    if len(vals) != 6:
        raise ValueError(f"{what}: expected 6 numbers, got {len(vals)}")
    if not all(v == v and abs(v) != float("inf") for v in vals):
        raise ValueError(f"{what}: values must be finite, got {vals}")
    return vals
