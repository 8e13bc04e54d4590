"""Modbus register maps: where a value lives, how it is encoded and scaled; the RTU CRC.

value (mm) = raw · scale + offset, raw decoded from 1 (int16/uint16) or 2 (int32/float32) registers.
``word_order`` "big" puts the high word first (Modbus convention), "little" the low word first; bytes within
a register are always big-endian.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

DATA_TYPES: dict[str, tuple[str, int]] = {"int16": ("h", 1), "uint16": ("H", 1), "int32": ("i", 2), "float32": ("f", 2)}
REGISTER_TYPES = ("holding", "input")
WORD_ORDERS = ("big", "little")
_INT_LIMITS = {"int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1), "int32": (-(2**31), 2**31 - 1)}


@dataclass(frozen=True)
class RegisterMap:
    """One value in a Modbus device: start ``address`` (0-based), register type, data type, word order, scaling."""

    address: int = 0
    register_type: str = "holding"
    data_type: str = "int32"
    word_order: str = "big"
    scale: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        if self.data_type not in DATA_TYPES:
            raise ValueError(f"data_type must be one of {', '.join(DATA_TYPES)}, got {self.data_type!r}")
        if self.register_type not in REGISTER_TYPES:
            raise ValueError(f"register_type must be one of {', '.join(REGISTER_TYPES)}, got {self.register_type!r}")
        if self.word_order not in WORD_ORDERS:
            raise ValueError(f"word_order must be one of {', '.join(WORD_ORDERS)}, got {self.word_order!r}")
        if not 0 <= self.address <= 0xFFFF - self.count + 1:
            raise ValueError(f"address must be in [0, {0xFFFF - self.count + 1}], got {self.address}")
        if self.scale == 0 or not math.isfinite(self.scale):
            raise ValueError(f"scale must be a finite non-zero number, got {self.scale}")

    @property
    def count(self) -> int:
        """Number of 16-bit registers."""
        return DATA_TYPES[self.data_type][1]

    def decode(self, registers: Sequence[int]) -> float:
        """Registers (count,) → value in physical units."""
        if len(registers) != self.count:
            raise ValueError(f"{self.data_type}: expected {self.count} registers, got {len(registers)}")
        regs = list(registers) if self.word_order == "big" else list(reversed(registers))
        raw = struct.unpack(">" + DATA_TYPES[self.data_type][0], b"".join(struct.pack(">H", r) for r in regs))[0]
        return float(raw) * self.scale + self.offset

    def encode(self, value: float) -> list[int]:
        """Value in physical units → registers (count,); integer types are rounded and saturated."""
        raw = (value - self.offset) / self.scale
        fmt = DATA_TYPES[self.data_type][0]
        if self.data_type == "float32":
            data = struct.pack(">f", raw)
        else:
            lo, hi = _INT_LIMITS[self.data_type]
            data = struct.pack(">" + fmt, int(min(max(round(raw), lo), hi)))
        regs = [int.from_bytes(data[i : i + 2], "big") for i in range(0, len(data), 2)]
        return regs if self.word_order == "big" else regs[::-1]

    @property
    def function_code(self) -> int:
        """3 (read holding registers) or 4 (read input registers)."""
        return 3 if self.register_type == "holding" else 4


def crc16_modbus(data: bytes) -> int:
    """Modbus RTU CRC-16 (poly 0xA001 reflected, init 0xFFFF); sent low byte first."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def with_crc(frame: bytes) -> bytes:
    """Append the CRC (low byte first) to an RTU frame."""
    return frame + crc16_modbus(frame).to_bytes(2, "little")


def crc_ok(frame: bytes) -> bool:
    """True when the last two bytes are the CRC of the rest."""
    return len(frame) >= 4 and crc16_modbus(frame[:-2]) == int.from_bytes(frame[-2:], "little")
