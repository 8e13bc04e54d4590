"""Modbus RTU over RS485 (pymodbus ``ModbusSerialClient``) for drawstring sensors and dial indicators.

A :class:`ModbusBus` is one serial line (one pymodbus client); several devices (device ids) may share it.
pymodbus retries are disabled: each request either returns or raises one of the ``DeviceFault`` kinds
(timeout, crc, garbage, unplug, device), and the caller (``Rig``/capture) decides to retry.
"""

from __future__ import annotations

import logging
import termios
import threading
import time

from pymodbus import FramerType
from pymodbus.client import ModbusSerialClient
from pymodbus.exceptions import ConnectionException, ModbusException

from .base import CrcError, DeviceDisconnected, DeviceError, DeviceTimeout, GarbageError, Reading
from .registers import RegisterMap, crc_ok
from .serialport import SerialSettings

_DATATYPE = {
    "int16": ModbusSerialClient.DATATYPE.INT16,
    "uint16": ModbusSerialClient.DATATYPE.UINT16,
    "int32": ModbusSerialClient.DATATYPE.INT32,
    "float32": ModbusSerialClient.DATATYPE.FLOAT32,
}
_EXCEPTION_NAMES = {1: "illegal function", 2: "illegal data address", 3: "illegal data value", 4: "device failure"}


def _quiet_pymodbus() -> None:
    """pymodbus logs every failed request at ERROR; faults are reported by the capture instead."""
    logger = logging.getLogger("pymodbus")
    if logger.level == logging.NOTSET:
        logger.setLevel(logging.CRITICAL)


class ModbusBus:
    """One RS485 line served by a pymodbus RTU client; thread-safe, reconnects after an unplug."""

    def __init__(self, settings: SerialSettings) -> None:
        _quiet_pymodbus()
        self.settings = settings
        self._rx = b""
        self._lock = threading.Lock()
        self.client = ModbusSerialClient(
            settings.port,
            framer=FramerType.RTU,
            baudrate=settings.baudrate,
            parity=settings.parity,
            bytesize=settings.bytesize,
            stopbits=settings.stopbits,
            timeout=settings.timeout_s,
            retries=0,
            trace_packet=self._trace,
        )

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self._rx = bytes(data)
        return data

    def read_registers(self, name: str, device_id: int, regmap: RegisterMap) -> tuple[list[int], bytes]:
        """Read ``regmap.count`` registers at ``regmap.address``; returns (registers, raw answer frame)."""
        with self._lock:
            port = self.settings.port
            if not self.client.connected and not self.client.connect():
                raise DeviceDisconnected(f"{name}: cannot open {port}")
            self._rx = b""
            read = (
                self.client.read_holding_registers
                if regmap.register_type == "holding"
                else self.client.read_input_registers
            )
            try:
                rr = read(regmap.address, count=regmap.count, device_id=device_id)
            except ConnectionException:
                self.client.close()  # type: ignore[no-untyped-call]
                raise DeviceDisconnected(f"{name}: port {port} lost") from None
            except (ModbusException, ValueError, IndexError, KeyError, TypeError, OSError, termios.error) as exc:
                raise self._classify(name, device_id, regmap, exc) from None
            raw = self._rx
            if rr.isError():
                code = getattr(rr, "exception_code", 0)
                what = _EXCEPTION_NAMES.get(code, f"code {code}")
                raise DeviceError(
                    f"{name}: device {device_id} answered Modbus exception {code} ({what}) reading "
                    f"{regmap.register_type} register {regmap.address}"
                )
            regs = list(rr.registers)
            if len(regs) != regmap.count:
                raise GarbageError(f"{name}: expected {regmap.count} registers, got {len(regs)}")
            return regs, raw

    def _classify(self, name: str, device_id: int, regmap: RegisterMap, exc: BaseException) -> Exception:
        rx = self._rx
        if not rx:
            if not self.client.connected:
                return DeviceDisconnected(f"{name}: port {self.settings.port} lost")
            return DeviceTimeout(f"{name}: no answer from device {device_id} within {self.settings.timeout_s:g} s")
        n = 5 + 2 * regmap.count
        if len(rx) == n and rx[0] == device_id and rx[1] == regmap.function_code and rx[2] == 2 * regmap.count:
            if not crc_ok(rx):
                return CrcError(f"{name}: CRC error in answer {rx.hex(' ')}")
        return GarbageError(f"{name}: unexpected bytes {rx[:32].hex(' ')}{' …' if len(rx) > 32 else ''}")

    def close(self) -> None:
        with self._lock:
            self.client.close()  # type: ignore[no-untyped-call]


class ModbusRegisterSensor:
    """A sensor whose value is one register map in a Modbus RTU device (drawstring or dial indicator)."""

    can_move = False

    def __init__(self, name: str, bus: ModbusBus, device_id: int, regmap: RegisterMap) -> None:
        self.name = name
        self.bus = bus
        self.device_id = device_id
        self.regmap = regmap

    def read(self) -> Reading:
        regs, raw = self.bus.read_registers(self.name, self.device_id, self.regmap)
        raw_value = ModbusSerialClient.convert_from_registers(
            regs, _DATATYPE[self.regmap.data_type], word_order="big" if self.regmap.word_order == "big" else "little"
        )
        value = float(raw_value) * self.regmap.scale + self.regmap.offset  # type: ignore[arg-type]
        return Reading(value=value, timestamp=time.time(), raw=raw)

    def close(self) -> None:
        self.bus.close()
