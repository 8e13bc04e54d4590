"""Modbus register maps and scaling: codec against pymodbus, and the real RTU driver against the simulator."""

from __future__ import annotations

import numpy as np
import pytest
from pymodbus.client import ModbusSerialClient
from pymodbus.framer.rtu import FramerRTU

from drivers.base import DeviceError, DeviceTimeout
from drivers.config import build_rig
from drivers.modbus import ModbusBus, ModbusRegisterSensor
from drivers.registers import RegisterMap, crc16_modbus, crc_ok, with_crc
from drivers.serialport import SerialSettings
from drivers.sim_server import SimulatedRigServer
from robocal.sim import make_rig

DT = ModbusSerialClient.DATATYPE
PYMODBUS_TYPES = {"int16": DT.INT16, "uint16": DT.UINT16, "int32": DT.INT32, "float32": DT.FLOAT32}


def test_crc_matches_pymodbus() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 6, 8, 31):
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        # pymodbus returns the CRC byte-swapped (as sent: low byte first, read big-endian)
        assert with_crc(data)[-2:] == FramerRTU.compute_CRC(data).to_bytes(2, "big")
    # the textbook example: 01 03 00 00 00 0A → CRC C5 CD
    assert with_crc(bytes.fromhex("01030000000A"))[-2:] == bytes.fromhex("C5CD")
    assert crc16_modbus(b"123456789") == 0x4B37
    frame = with_crc(b"\x02\x04\x00\x64\x00\x02")
    assert crc_ok(frame) and not crc_ok(frame[:-1] + bytes([frame[-1] ^ 1]))


@pytest.mark.parametrize("data_type", ["int16", "uint16", "int32", "float32"])
@pytest.mark.parametrize("word_order", ["big", "little"])
def test_codec_matches_pymodbus(data_type: str, word_order: str) -> None:
    rm = RegisterMap(address=7, data_type=data_type, word_order=word_order, scale=0.01, offset=-5.0)
    raws = {"int16": [-32768, -1, 0, 1234, 32767], "uint16": [0, 1, 40000, 65535], "int32": [-(2**31), -7, 0, 123456789],
            "float32": [-1.5, 0.0, 3.25, 12345.5]}[data_type]  # fmt: skip
    for raw in raws:
        value = raw * 0.01 - 5.0
        regs = rm.encode(value)
        assert len(regs) == rm.count == (1 if data_type.endswith("16") else 2)
        ours = ModbusSerialClient.convert_to_registers(raw if data_type != "float32" else float(raw),
                                                       PYMODBUS_TYPES[data_type], word_order=word_order)  # fmt: skip
        assert regs == ours
        assert rm.decode(regs) == pytest.approx(value, abs=1e-9)


def test_codec_saturates_and_orders_words() -> None:
    rm = RegisterMap(data_type="int16", scale=1.0)
    assert rm.encode(1e9) == [0x7FFF] and rm.encode(-1e9) == [0x8000]
    assert RegisterMap(data_type="uint16").encode(-3.0) == [0]
    big = RegisterMap(data_type="int32", word_order="big").encode(0x12345678)
    little = RegisterMap(data_type="int32", word_order="little").encode(0x12345678)
    assert big == [0x1234, 0x5678] and little == [0x5678, 0x1234]


def test_register_map_validation_messages() -> None:
    with pytest.raises(ValueError, match=r"data_type must be one of int16, uint16, int32, float32, got 'int8'"):
        RegisterMap(data_type="int8")
    with pytest.raises(ValueError, match=r"word_order must be one of big, little, got 'middle'"):
        RegisterMap(word_order="middle")
    with pytest.raises(ValueError, match=r"address must be in \[0, 65534\], got 65535"):
        RegisterMap(address=65535, data_type="float32")
    with pytest.raises(ValueError, match=r"scale must be a finite non-zero number, got 0"):
        RegisterMap(scale=0)


CASES = [
    # (cable map, dial map) — values: L ≈ 540 mm, D ≈ 5.7 mm at the start pose
    (RegisterMap(0, "holding", "int16", "big", 0.1, 500.0), RegisterMap(3, "input", "int16", "big", 0.001, 0.0)),
    (RegisterMap(10, "input", "uint16", "big", 0.05, 0.0), RegisterMap(0, "holding", "uint16", "little", 0.0005, 0.0)),
    (RegisterMap(200, "holding", "int32", "little", 0.001, 0.0), RegisterMap(40, "holding", "int32", "big", 1e-5, 1.0)),
    (RegisterMap(1, "input", "float32", "big", 1.0, 0.0), RegisterMap(2, "holding", "float32", "little", 2.0, -3.0)),
]


@pytest.mark.parametrize("cable_map,dial_map", CASES, ids=["int16", "uint16", "int32", "float32"])
def test_real_driver_reads_register_maps_over_pty(cable_map: RegisterMap, dial_map: RegisterMap) -> None:
    rig_truth = make_rig(0, sigma_L_mm=0.0, sigma_D_mm=0.0)
    with SimulatedRigServer(seed=0, rig=rig_truth, cable_register=cable_map, dial_register=dial_map) as srv:
        assert srv.config is not None
        L_true, D_true = srv.physics.readings()
        assert 400 < L_true < 700 and 0.5 < D_true < 12  # the start pose touches plane P1
        rig = build_rig(srv.config)
        try:
            q, L, D = rig.read_once()
            r = rig.cable.read()
        finally:
            rig.close()
    quant_L = abs(cable_map.scale) / 2 + (1e-4 * L_true if cable_map.data_type == "float32" else 0)
    quant_D = abs(dial_map.scale) / 2 + (1e-6 if dial_map.data_type == "float32" else 0)
    assert abs(L - L_true) <= quant_L + 1e-9
    assert abs(D - D_true) <= quant_D + 1e-9
    assert np.allclose(q, srv.physics.q_now(), atol=1e-4)
    # the raw frame is the RTU answer: device id, function code, byte count, registers, CRC
    assert r.raw[0] == 1 and r.raw[1] == cable_map.function_code and r.raw[2] == 2 * cable_map.count
    assert crc_ok(r.raw)


def test_modbus_exception_and_wrong_device_id() -> None:
    with SimulatedRigServer(seed=1, timeout_s=0.15) as srv:
        assert srv.config is not None
        port = srv.config.cable.serial.port
        bus = ModbusBus(SerialSettings(port, baudrate=115200, timeout_s=0.15))
        try:
            wrong_type = ModbusRegisterSensor("cable", bus, 1, RegisterMap(0, "input", "int32", scale=0.001))
            with pytest.raises(DeviceError, match=r"cable: device 1 answered Modbus exception 2 \(illegal data address\)"):
                wrong_type.read()
            outside = ModbusRegisterSensor("cable", bus, 1, RegisterMap(5, "holding", "int32"))
            with pytest.raises(DeviceError, match="exception 2"):
                outside.read()
            nobody = ModbusRegisterSensor("cable", bus, 9, RegisterMap(0, "holding", "int32"))
            with pytest.raises(DeviceTimeout, match=r"cable: no answer from device 9 within 0.15 s"):
                nobody.read()
            good = ModbusRegisterSensor("cable", bus, 1, RegisterMap(0, "holding", "int32", scale=0.001))
            assert 400 < good.read().value < 700  # the bus recovers after errors
        finally:
            bus.close()
