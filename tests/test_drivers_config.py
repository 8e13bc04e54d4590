"""RIG.toml: exact validation messages, writer round trip, device construction."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from drivers.ascii import AsciiLineSensor
from drivers.config import (
    RigConfigError,
    build_rig,
    load_rig_config,
    parse_rig_config,
    rig_config_to_dict,
    write_rig_config,
)
from drivers.joints import CsvJointSource, ManualJointSource
from drivers.modbus import ModbusRegisterSensor
from drivers.rig import CaptureSettings
from drivers.toml_writer import dumps

BASE = """
[cable]
driver = "modbus"
port = "/dev/ttyUSB0"
range_mm = [0, 2000]

[dial]
driver = "ascii"
port = "/dev/ttyUSB1"
stroke_mm = [0.5, 12]

[joints]
driver = "manual"
"""


def parse(text: str):  # type: ignore[no-untyped-def]
    return parse_rig_config(tomllib.loads(text))


def test_minimal_config_defaults() -> None:
    cfg = parse(BASE)
    assert cfg.cable.driver == "modbus" and cfg.cable.serial.port == "/dev/ttyUSB0"
    assert cfg.cable.serial.baudrate == 19200 and cfg.cable.serial.parity == "N" and cfg.cable.device_id == 1
    assert cfg.cable.register is not None and cfg.cable.register.data_type == "int32"
    assert cfg.cable.limits_mm == (0.0, 2000.0) and cfg.dial.limits_mm == (0.5, 12.0)
    assert cfg.dial.request == "?" and cfg.joints.driver == "manual"
    assert cfg.capture == CaptureSettings() and cfg.planes == () and cfg.simulation is None


def sub(old: str, new: str) -> str:
    assert old in BASE
    return BASE.replace(old, new, 1)


CABLE_KEYS = (
    "anchor_mm, baudrate, bytesize, cable_offset_mm, data_type, device_id, driver, offset, parity, port, range_mm, "
    "register, register_type, scale, stopbits, timeout_s, word_order"
)


@pytest.mark.parametrize(
    "text,msg",
    [
        (sub('port = "/dev/ttyUSB0"', "baud = 9600"),
         f"[cable] unknown key 'baud' for driver 'modbus' (allowed: {CABLE_KEYS})"),
        (sub('port = "/dev/ttyUSB0"\n', ""), "[cable] missing key 'port'"),
        (sub('port = "/dev/ttyUSB0"', 'port = " "'), "[cable] port must not be empty"),
        (sub('port = "/dev/ttyUSB1"', 'port = "/dev/ttyUSB1"\nparity = "X"'),
         "[dial] parity must be one of 'N', 'E', 'O', got 'X'"),
        (sub('port = "/dev/ttyUSB1"', 'port = "/dev/ttyUSB1"\nparity = 1'), "[dial] parity must be a string, got 1"),
        (sub('port = "/dev/ttyUSB1"', 'port = "/dev/ttyUSB1"\nregister = 3'),
         "[dial] unknown key 'register' for driver 'ascii' (allowed: baudrate, bytesize, driver, line_ending, offset, "
         "parity, port, regex, request, scale, stopbits, stroke_mm, timeout_s)"),
        (sub('driver = "modbus"', 'driver = "can"'), "[cable] driver must be one of 'modbus', 'ascii', got 'can'"),
        (sub('driver = "modbus"\n', ""), "[cable] missing key 'driver'"),
        (sub("range_mm = [0, 2000]", "range_mm = [2000, 0]"),
         "[cable] range_mm must be two numbers [min, max] with min < max, got [2000, 0]"),
        (sub("range_mm = [0, 2000]\n", ""), "[cable] missing key 'range_mm'"),
        (sub("stroke_mm = [0.5, 12]", "stroke_mm = 12"),
         "[dial] stroke_mm must be two numbers [min, max] with min < max, got 12"),
        (sub("range_mm = [0, 2000]", "range_mm = [0, 2000]\nbaudrate = 0"),
         "[cable] baudrate must be an integer in >= 1, got 0"),
        (sub("range_mm = [0, 2000]", "range_mm = [0, 2000]\nbytesize = 6"),
         "[cable] bytesize must be one of 7, 8, got 6"),
        (sub("range_mm = [0, 2000]", "range_mm = [0, 2000]\ntimeout_s = -1"),
         "[cable] timeout_s must be a positive number, got -1"),
        (sub("range_mm = [0, 2000]", "range_mm = [0, 2000]\ndevice_id = 248"),
         "[cable] device_id must be an integer in [1, 247], got 248"),
        (sub("range_mm = [0, 2000]", 'range_mm = [0, 2000]\ndata_type = "int64"'),
         "[cable] data_type must be one of 'int16', 'uint16', 'int32', 'float32', got 'int64'"),
        (sub("range_mm = [0, 2000]", 'range_mm = [0, 2000]\nword_order = "middle"'),
         "[cable] word_order must be one of 'big', 'little', got 'middle'"),
        (sub("range_mm = [0, 2000]", 'range_mm = [0, 2000]\nregister_type = "coil"'),
         "[cable] register_type must be one of 'holding', 'input', got 'coil'"),
        (sub("range_mm = [0, 2000]", "range_mm = [0, 2000]\nscale = 0"), "[cable] scale must not be 0"),
        (sub("range_mm = [0, 2000]", 'range_mm = [0, 2000]\nregister = 65535\ndata_type = "int32"'),
         "[cable] register must be an integer in [0, 65534], got 65535"),
        (sub('stroke_mm = [0.5, 12]', 'stroke_mm = [0.5, 12]\nregex = "("'),
         "[dial] regex is not a valid regular expression: missing ), unterminated subpattern at position 0"),
        (sub('driver = "manual"', 'driver = "line"'), "[joints] missing key 'port'"),
        (sub('driver = "manual"', 'driver = "manual"\nport = "x"'),
         "[joints] unknown key 'port' for driver 'manual' (allowed: driver)"),
        (sub('driver = "manual"', 'driver = "csv"'), "[joints] missing key 'path'"),
        (sub('driver = "manual"', 'driver = "line"\nport = "x"\nanswer_regex = "(a)"'),
         "[joints] answer_regex must have 6 groups (one per joint), got 1"),
        (BASE + "[capture]\nhold = 1\n",
         "[capture] unknown key 'hold' (allowed: backoff_s, hold_s, poll_s, reach_tolerance_deg, retries, timeout_s, "
         "tolerance_D_mm, tolerance_L_mm, tolerance_q_deg)"),
        (BASE + "[capture]\nhold_s = 0\n", "[capture] hold_s must be a positive number, got 0"),
        (BASE + "[capture]\nretries = 1.5\n", "[capture] retries must be an integer, got 1.5"),
        (BASE + "[[planes]]\nnormal = [0, 0, 1]\n", "[planes[1]] missing key 'label'"),
        (BASE + "[[planes]]\nlabel = 'P1'\nnormal = [0, 0]\n", "[planes[1]] normal must be a list of 3 finite numbers, got [0, 0]"),
        (BASE + "[[planes]]\nlabel = 'P1'\nnormal = [0, 0, 0]\n", "[planes[1]] normal must not be the zero vector"),
        (BASE + "[[planes]]\nlabel = 'P1'\ncorners = [[1, 2, 3, 4, 5, 6]]\n",
         "[planes[1]] corners must be 3 taught poses of 6 joint values (degrees), got [[1, 2, 3, 4, 5, 6]]"),
        (BASE + "[[planes]]\nlabel = 'P1'\n[[planes]]\nlabel = 'P1'\n", "[planes[2]] duplicate label 'P1'"),
        (BASE + "[simulation]\nfaults = 2\n", "[simulation] faults must be <= 1.0, got 2"),
        (BASE + "[simulation]\nfault_kinds = ['fire']\n",
         "[simulation] fault_kinds: unknown kind 'fire' (allowed: timeout, crc, garbage, unplug, unstable)"),
        (BASE + "[rig]\nname = 'x'\nmodel = 'UR5'\n", "[rig] unknown key 'model' (allowed: name, robot)"),
        (BASE + "[extra]\n", "unknown section [extra] (allowed: rig, cable, dial, joints, capture, planes, simulation)"),
        (BASE.replace("[joints]\ndriver = \"manual\"\n", ""), "missing section [joints]"),
        ("cable = 3\n[dial]\n[joints]\n", "[cable] must be a table, got int"),
    ],
)  # fmt: skip
def test_validation_messages(text: str, msg: str) -> None:
    with pytest.raises(RigConfigError) as ei:
        parse(text)
    assert str(ei.value) == f"RIG.toml: {msg}"


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(RigConfigError, match=r"RIG.toml: file not found$"):
        load_rig_config(tmp_path / "RIG.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[cable\n")
    with pytest.raises(RigConfigError, match=r"bad.toml: not valid TOML \(.*line 1"):
        load_rig_config(bad)


def test_write_read_round_trip(tmp_path: Path) -> None:
    text = BASE.replace('driver = "manual"', 'driver = "line"\nport = "/dev/robot"\nmove_command = ""') + """
[capture]
hold_s = 0.25
retries = 5

[[planes]]
label = "P1"
normal = [0, 0, 2]
tilt_deg = 0.0
corners = [[1, -50, 177, 0, 52, 20], [5, -50, 177, 0, 52, 20], [1, -45, 177, 0, 52, 20]]
region = "triangle"

[simulation]
seed = 4
faults = 0.05
fault_kinds = ["crc"]
"""
    cfg = parse(text)
    assert cfg.planes[0].normal == (0.0, 0.0, 1.0) and cfg.joints.move_command == ""
    path = tmp_path / "RIG.toml"
    write_rig_config(cfg, path, header="a header\nsecond line")
    assert path.read_text().startswith("# a header\n# second line\n")
    back = load_rig_config(path)
    assert back == cfg.__class__(**{**cfg.__dict__, "path": str(path)})
    assert rig_config_to_dict(back) == rig_config_to_dict(cfg)


def test_toml_writer_escapes_and_special_floats() -> None:
    data = {"a": 'q"uo\\te\n\t\x01', "weird key": 1, "f": [math.inf, -math.inf, 1e-05, 0.1], "b": True,
            "t": {"x": [[1, 2], [3, 4]], "none": None}, "arr": [{"k": 1}, {"k": 2}]}  # fmt: skip
    back = tomllib.loads(dumps(data))
    assert back["a"] == 'q"uo\\te\n\t\x01' and back["weird key"] == 1 and back["b"] is True
    assert back["f"] == [math.inf, -math.inf, 1e-05, 0.1]
    assert back["t"] == {"x": [[1, 2], [3, 4]]} and back["arr"] == [{"k": 1}, {"k": 2}]
    with pytest.raises(TypeError, match="cannot write object to TOML"):
        dumps({"x": object()})


def test_build_rig_drivers(tmp_path: Path) -> None:
    cfg = parse(BASE)
    rig = build_rig(cfg)
    assert isinstance(rig.cable, ModbusRegisterSensor) and isinstance(rig.dial, AsciiLineSensor)
    assert isinstance(rig.joints, ManualJointSource) and rig.cable_range_mm == (0.0, 2000.0)
    rig.close()  # nothing was opened: ports open lazily
    (tmp_path / "pendant.csv").write_text("J1,J2,J3,J4,J5,J6\n1,2,3,4,5,6\n")
    (tmp_path / "RIG.toml").write_text(sub('driver = "manual"', 'driver = "csv"\npath = "pendant.csv"'))
    rig = build_rig(load_rig_config(tmp_path / "RIG.toml"))
    assert isinstance(rig.joints, CsvJointSource) and list(rig.joints.poses) == ["row1"]
    shared = sub('driver = "ascii"\nport = "/dev/ttyUSB1"', 'driver = "modbus"\nport = "/dev/ttyUSB0"\nbaudrate = 9600')
    with pytest.raises(RigConfigError, match=r"\[dial\] shares port /dev/ttyUSB0 with another Modbus device but with "
                                             r"different serial settings"):  # fmt: skip
        build_rig(parse(shared))
    same = sub('driver = "ascii"\nport = "/dev/ttyUSB1"', 'driver = "modbus"\nport = "/dev/ttyUSB0"\ndevice_id = 2')
    rig = build_rig(parse(same))
    assert isinstance(rig.dial, ModbusRegisterSensor) and rig.dial.bus is rig.cable.bus  # type: ignore[attr-defined]

