"""ASCII line drivers on RS232/USB serial: indicators that answer or stream lines, and a robot controller.

Indicator: ``request`` is sent (e.g. ``"?"``) and the answer line is matched with ``regex`` (first group, or the
whole match, is the number); an empty ``request`` means the device streams lines and the newest one is used.
value (mm) = number · scale + offset.

Controller protocol (one line each way): ``get_command`` (default ``get joints``) → six numbers separated by
spaces or commas (or ``answer_regex`` with six groups); ``move_command`` (default ``move to``) followed by six
numbers → ``OK`` (the robot then moves; the capture waits until the joints settle at the target) or
``ERR <reason>``. An empty ``move_command`` means the controller cannot be commanded.
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence

from .base import DeviceError, GarbageError, Reading, check_q
from .serialport import LinePort, SerialSettings

NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
DEFAULT_VALUE_REGEX = rf"({NUMBER})"
_SIX = re.compile(rf"\s*({NUMBER})" + rf"(?:\s*[,;\s]\s*({NUMBER}))" * 5 + r"\s*")


def _decode(line: bytes) -> str:
    return line.decode("ascii", errors="replace")


class AsciiLineSensor:
    """An indicator speaking text lines (request/answer or streaming)."""

    can_move = False

    def __init__(
        self,
        name: str,
        settings: SerialSettings,
        request: str = "?",
        regex: str = DEFAULT_VALUE_REGEX,
        scale: float = 1.0,
        offset: float = 0.0,
        line_ending: str = "\r\n",
    ) -> None:
        self.name = name
        self.port = LinePort(name, settings, line_ending)
        self.request = request
        self.regex = re.compile(regex)
        self.scale = scale
        self.offset = offset

    def read(self) -> Reading:
        line = self.port.request(self.request) if self.request else self.port.latest_line()
        m = self.regex.search(_decode(line))
        if m is None:
            raise GarbageError(f"{self.name}: answer {line[:40]!r} does not match {self.regex.pattern!r}")
        text = m.group(1) if m.groups() else m.group(0)
        try:
            value = float(text)
        except ValueError:
            raise GarbageError(f"{self.name}: {text!r} in answer {line[:40]!r} is not a number") from None
        return Reading(value=value * self.scale + self.offset, timestamp=time.time(), raw=line)

    def close(self) -> None:
        self.port.close()


class LineJointController:
    """A robot controller answering ``get joints`` with six angles (deg), optionally accepting ``move to``."""

    def __init__(
        self,
        name: str,
        settings: SerialSettings,
        get_command: str = "get joints",
        move_command: str = "move to",
        answer_regex: str = "",
        line_ending: str = "\n",
    ) -> None:
        self.name = name
        self.port = LinePort(name, settings, line_ending)
        self.get_command = get_command
        self.move_command = move_command
        self.can_move = bool(move_command)
        self.answer_regex = re.compile(answer_regex) if answer_regex else None
        if self.answer_regex is not None and self.answer_regex.groups != 6:
            raise ValueError(f"answer_regex must have 6 groups, got {self.answer_regex.groups}")

    def read(self) -> Reading:
        line = self.port.request(self.get_command)
        text = _decode(line)
        m = self.answer_regex.search(text) if self.answer_regex else _SIX.fullmatch(text)
        if m is None:
            if text.upper().startswith("ERR"):
                raise DeviceError(f"{self.name}: {text.strip()}")
            raise GarbageError(f"{self.name}: answer {line[:60]!r} is not six joint values")
        q = tuple(float(g) for g in m.groups())
        return Reading(value=q, timestamp=time.time(), raw=line)

    def move_to(self, q_deg: Sequence[float]) -> None:
        if not self.move_command:
            raise DeviceError(f"{self.name}: this controller does not accept move commands")
        q = check_q(q_deg, f"{self.name}: move target")
        line = self.port.request(self.move_command + " " + " ".join(f"{v:.6f}" for v in q))
        text = _decode(line).strip()
        if text.upper().startswith("OK"):
            return
        if text.upper().startswith("ERR"):
            raise DeviceError(f"{self.name}: move refused: {text}")
        raise GarbageError(f"{self.name}: unexpected answer to move: {line[:60]!r}")

    def close(self) -> None:
        self.port.close()
