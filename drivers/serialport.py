"""Serial line settings and a small line-oriented port on pyserial (used by the ASCII drivers).

Every read is bounded by ``timeout_s``; an unplugged port (I/O error, termios error, vanished device) raises
``DeviceDisconnected`` and is reopened on the next request.
"""

from __future__ import annotations

import termios
import time
from dataclasses import dataclass

import serial

from .base import DeviceDisconnected, DeviceTimeout

PARITIES = ("N", "E", "O")
BYTESIZES = (7, 8)
STOPBITS = (1, 2)


@dataclass(frozen=True)
class SerialSettings:
    """Port path and framing; ``timeout_s`` bounds every request."""

    port: str
    baudrate: int = 19200
    parity: str = "N"
    bytesize: int = 8
    stopbits: int = 1
    timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if self.parity not in PARITIES:
            raise ValueError(f"parity must be one of 'N', 'E', 'O', got {self.parity!r}")
        if self.bytesize not in BYTESIZES:
            raise ValueError(f"bytesize must be 7 or 8, got {self.bytesize!r}")
        if self.stopbits not in STOPBITS:
            raise ValueError(f"stopbits must be 1 or 2, got {self.stopbits!r}")
        if self.baudrate <= 0:
            raise ValueError(f"baudrate must be a positive integer, got {self.baudrate!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be a positive number, got {self.timeout_s!r}")

    def open(self) -> serial.Serial:
        """Open the port (exclusive); raises ``DeviceDisconnected`` when it cannot be opened."""
        try:
            return serial.Serial(
                self.port,
                baudrate=self.baudrate,
                parity=self.parity,
                bytesize=self.bytesize,
                stopbits=self.stopbits,
                timeout=self.timeout_s,
                write_timeout=self.timeout_s,
                exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError, termios.error) as exc:
            raise DeviceDisconnected(f"cannot open {self.port}: {exc}") from None


class LinePort:
    """Request/answer or streamed text lines on a serial port; lines end with CR, LF or CRLF."""

    def __init__(self, name: str, settings: SerialSettings, line_ending: str = "\r\n") -> None:
        self.name = name
        self.settings = settings
        self.line_ending = line_ending
        self._ser: serial.Serial | None = None
        self._buf = b""

    def _port(self) -> serial.Serial:
        if self._ser is None:
            try:
                self._ser = self.settings.open()
            except DeviceDisconnected as exc:
                raise DeviceDisconnected(f"{self.name}: {exc}") from None
            self._buf = b""
        return self._ser

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError, termios.error):
                pass
        self._ser = None
        self._buf = b""

    def _lost(self, exc: BaseException) -> DeviceDisconnected:
        self.close()
        return DeviceDisconnected(f"{self.name}: port {self.settings.port} lost ({exc})")

    def _split(self) -> list[bytes]:
        """Complete non-empty lines in the buffer (removed from it); the partial tail stays."""
        data = self._buf.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        *lines, self._buf = data.split(b"\n")
        return [ln for ln in lines if ln.strip()]

    def _read_some(self, ser: serial.Serial, deadline: float) -> None:
        ser.timeout = max(0.0, min(self.settings.timeout_s, deadline - time.monotonic()))
        chunk = ser.read(max(1, ser.in_waiting))
        self._buf += chunk

    def request(self, text: str) -> bytes:
        """Send ``text`` + line ending (input discarded first) and return the first answer line (stripped)."""
        ser = self._port()
        try:
            ser.reset_input_buffer()
            self._buf = b""
            # bounded by write_timeout; no flush(): tcdrain has no timeout and blocks forever on a hung pty
            ser.write((text + self.line_ending).encode("ascii"))
            return self._next_line(ser)
        except DeviceTimeout:
            raise
        except serial.SerialTimeoutException:
            # pyserial also raises this when the process was descheduled past write_timeout after a complete
            # write: not a lost port
            raise DeviceTimeout(f"{self.name}: write timeout ({self.settings.timeout_s:g} s)") from None
        except (serial.SerialException, OSError, termios.error) as exc:
            raise self._lost(exc) from None

    def latest_line(self) -> bytes:
        """For streaming devices: the newest complete line already received, else the next one."""
        ser = self._port()
        try:
            if ser.in_waiting:
                self._buf += ser.read(ser.in_waiting)
            lines = self._split()
            if lines:
                return lines[-1].strip()
            return self._next_line(ser)
        except DeviceTimeout:
            raise
        except (serial.SerialException, OSError, termios.error) as exc:
            raise self._lost(exc) from None

    def _next_line(self, ser: serial.Serial) -> bytes:
        deadline = time.monotonic() + self.settings.timeout_s
        while True:
            lines = self._split()
            if lines:
                self._buf = b"\n".join(lines[1:]) + (b"\n" if len(lines) > 1 else b"") + self._buf
                return lines[0].strip()
            if time.monotonic() >= deadline:
                got = f" (partial {self._buf[:40]!r})" if self._buf else ""
                raise DeviceTimeout(f"{self.name}: no answer within {self.settings.timeout_s:g} s{got}")
            self._read_some(ser, deadline)
