"""Rig configuration (RIG.toml): parsing with exact validation messages, writing, and opening the devices.

Every message starts with the file and the section, e.g. ``RIG.toml: [cable] missing key 'port'``,
``RIG.toml: [dial] parity must be one of 'N', 'E', 'O', got 'X'``, ``RIG.toml: [cable] unknown key 'baud' for
driver 'modbus' (allowed: …)``. Read with ``tomllib``; written by ``toml_writer`` (no extra dependency).

Schema (defaults in parentheses; ``*`` = required)::

    [rig]       name ("rig"), robot ("HSR-JR680": a robocal preset or a robot JSON path; nominal model)
    [cable]*    driver* = "modbus" | "ascii"
                serial: port*, baudrate (19200), parity ("N" | "E" | "O"), bytesize (8 | 7), stopbits (1 | 2),
                        timeout_s (0.5, per request)
                modbus: device_id (1, 1..247), register (0, 0-based), register_type ("holding" | "input"),
                        data_type ("int32" | "int16" | "uint16" | "float32"), word_order ("big" = high word first
                        | "little"), scale (1.0), offset (0.0): value_mm = raw · scale + offset
                ascii:  request ("?"; "" = the device streams lines), regex (first number; group 1 = value),
                        line_ending ("\r\n" | "\n" | "\r"), scale, offset
                range_mm* = [min, max] (readings outside are rejected); anchor_mm = [x, y, z] and
                cable_offset_mm (0) — optional, nominal, only used by pose planning to respect range_mm
    [dial]*     same driver / serial / modbus / ascii keys; stroke_mm* = [min, max]
    [joints]*   driver* = "line" | "manual" | "csv"
                line:   serial keys, get_command ("get joints"), move_command ("move to"; "" = cannot move),
                        answer_regex ("" = six numbers separated by spaces/commas; else 6 groups),
                        line_ending ("\n")
                csv:    path* (pendant export, q1..q6 [, plane, pose_id]; relative to RIG.toml)
                manual: no keys (typed by the operator)
    [capture]   tolerance_L_mm (0.1), tolerance_D_mm (0.03), tolerance_q_deg (0.01): settle spread;
                hold_s (0.5): how long readings must stay within tolerance; timeout_s (10) per capture attempt;
                retries (3): consecutive read faults tolerated and extra attempts per pose; backoff_s (0.2),
                doubled at each retry; poll_s (0.05) between reading cycles; reach_tolerance_deg (0.05): joints vs
                the commanded pose (moving controllers)
    [[planes]]  label*, normal ([x, y, z], normalised), tilt_deg, centre_mm — nominal, informative; corners
                (three taught poses [[q1..q6] × 3], for pose planning on a real rig), region ("parallelogram"
                | "triangle")
    [simulation] seed (0), faults (0.0, rate 0..1), fault_kinds (all of "timeout", "crc", "garbage",
                "unplug", "unstable"), move_time_s (0.05), wander_s (0.3), unplug_s (0.3) — written by the
                simulator; its presence makes ``rig poses`` plan with robocal.sim (hidden truth make_rig(seed, robot)).

Longer than ~500 lines for a reason: one schema, kept in one place — its reader (one validator per section), its
writer and the device factory must change together when a key is added.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, NoReturn

from robocal.fileio import InputFileError, read_input
from robocal.robots import DEFAULT_ROBOT

from .ascii import DEFAULT_VALUE_REGEX, AsciiLineSensor, LineJointController
from .joints import CsvJointSource, ManualJointSource
from .modbus import ModbusBus, ModbusRegisterSensor
from .registers import DATA_TYPES, REGISTER_TYPES, WORD_ORDERS, RegisterMap
from .rig import CaptureSettings, Rig
from .serialport import SerialSettings
from .toml_writer import dumps

SECTIONS = ("rig", "cable", "dial", "joints", "capture", "planes", "simulation")
SENSOR_DRIVERS = ("modbus", "ascii")
JOINT_DRIVERS = ("line", "manual", "csv")
FAULT_KINDS = ("timeout", "crc", "garbage", "unplug", "unstable")
LINE_ENDINGS = ("\r\n", "\n", "\r")
REGIONS = ("parallelogram", "triangle")

_SERIAL_KEYS = ("port", "baudrate", "parity", "bytesize", "stopbits", "timeout_s")
_MODBUS_KEYS = ("device_id", "register", "register_type", "data_type", "word_order", "scale", "offset")
_ASCII_KEYS = ("request", "regex", "line_ending", "scale", "offset")
_CABLE_EXTRA = ("range_mm", "anchor_mm", "cable_offset_mm")
_DIAL_EXTRA = ("stroke_mm",)
_LINE_JOINT_KEYS = ("get_command", "move_command", "answer_regex", "line_ending")
_PLANE_KEYS = ("label", "normal", "tilt_deg", "centre_mm", "corners", "region")
_RIG_KEYS = ("name", "robot")


class RigConfigError(ValueError):
    """An invalid RIG.toml; the message names file, section and key."""


@dataclass(frozen=True)
class SensorConfig:
    """[cable] or [dial]: driver, serial line and decoding; ``limits_mm`` is range_mm (cable) or stroke_mm (dial)."""

    driver: str
    serial: SerialSettings
    limits_mm: tuple[float, float]
    device_id: int = 1
    register: RegisterMap | None = None
    request: str = "?"
    regex: str = DEFAULT_VALUE_REGEX
    line_ending: str = "\r\n"
    scale: float = 1.0
    offset: float = 0.0
    anchor_mm: tuple[float, float, float] | None = None
    cable_offset_mm: float = 0.0


@dataclass(frozen=True)
class JointsConfig:
    """[joints]: ``line`` (controller protocol on a serial port), ``manual`` (typed) or ``csv`` (pendant export)."""

    driver: str
    serial: SerialSettings | None = None
    path: str = ""
    get_command: str = "get joints"
    move_command: str = "move to"
    answer_regex: str = ""
    line_ending: str = "\n"


@dataclass(frozen=True)
class PlaneConfig:
    """One [[planes]] entry: label, nominal normal (unit, base frame) / tilt (deg), taught corner poses (3,6)."""

    label: str
    normal: tuple[float, float, float] | None = None
    tilt_deg: float | None = None
    centre_mm: tuple[float, float, float] | None = None
    corners: tuple[tuple[float, ...], ...] | None = None
    region: str = "parallelogram"


@dataclass(frozen=True)
class SimulationConfig:
    """[simulation]: the hidden truth is ``robocal.sim.make_rig(seed, robot=[rig] robot)``; fault injection rate and
    kinds."""

    seed: int = 0
    faults: float = 0.0
    fault_kinds: tuple[str, ...] = FAULT_KINDS
    move_time_s: float = 0.05
    wander_s: float = 0.3
    unplug_s: float = 0.3


@dataclass(frozen=True)
class RigConfig:
    """A whole RIG.toml. ``path`` is the file it was read from (relative paths resolve against its folder)."""

    cable: SensorConfig
    dial: SensorConfig
    joints: JointsConfig
    capture: CaptureSettings = field(default_factory=CaptureSettings)
    planes: tuple[PlaneConfig, ...] = ()
    name: str = "rig"
    robot: str = DEFAULT_ROBOT
    simulation: SimulationConfig | None = None
    path: str = ""

    @property
    def plane_labels(self) -> tuple[str, ...]:
        return tuple(p.label for p in self.planes)

    def resolve(self, p: str) -> Path:
        """A path from the file, relative to the RIG.toml folder."""
        q = Path(p)
        return q if q.is_absolute() or not self.path else Path(self.path).parent / q


class _Section:
    """Typed access to one TOML table with exact messages."""

    def __init__(self, where: str, name: str, table: Any) -> None:
        self.where = where
        self.name = name
        if not isinstance(table, dict):
            self.fail(f"must be a table, got {type(table).__name__}")
        self.t: dict[str, Any] = table

    def fail(self, msg: str) -> NoReturn:
        raise RigConfigError(f"{self.where}: [{self.name}] {msg}")

    def allow(self, keys: tuple[str, ...] | list[str], context: str = "") -> None:
        for k in self.t:
            if k not in keys:
                self.fail(f"unknown key '{k}'{context} (allowed: {', '.join(sorted(keys))})")

    def has(self, key: str) -> bool:
        return key in self.t

    def _get(self, key: str, default: Any) -> Any:
        if key in self.t:
            return self.t[key]
        if default is _REQUIRED:
            self.fail(f"missing key '{key}'")
        return default

    def text(self, key: str, default: Any = None, choices: tuple[str, ...] | None = None) -> Any:
        v = self._get(key, default)
        if key not in self.t:
            return v
        if not isinstance(v, str):
            self.fail(f"{key} must be a string, got {v!r}")
        if choices is not None and v not in choices:
            self.fail(f"{key} must be one of {', '.join(repr(c) for c in choices)}, got {v!r}")
        return v

    def nonempty(self, key: str) -> str:
        v = self.text(key, _REQUIRED)
        if not v.strip():
            self.fail(f"{key} must not be empty")
        return str(v)

    def integer(self, key: str, default: Any, lo: int | None = None, hi: int | None = None, choices: Any = None) -> Any:
        v = self._get(key, default)
        if key not in self.t:
            return v
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f"{key} must be an integer, got {v!r}")
        if choices is not None and v not in choices:
            self.fail(f"{key} must be one of {', '.join(map(repr, choices))}, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
            self.fail(f"{key} must be an integer in {rng}, got {v!r}")
        return v

    def number(self, key: str, default: Any, positive: bool = False, nonneg: bool = False, hi: Any = None) -> Any:
        v = self._get(key, default)
        if key not in self.t:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(f"{key} must be a finite number, got {v!r}")
        if positive and not v > 0:
            self.fail(f"{key} must be a positive number, got {v!r}")
        if nonneg and v < 0:
            self.fail(f"{key} must be >= 0, got {v!r}")
        if hi is not None and v > hi:
            self.fail(f"{key} must be <= {hi}, got {v!r}")
        return float(v)

    def vec(self, key: str, n: int, default: Any = None) -> Any:
        v = self._get(key, default)
        if key not in self.t:
            return v
        ok = isinstance(v, list) and len(v) == n
        ok = ok and all(not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in v)
        if not ok:
            self.fail(f"{key} must be a list of {n} finite numbers, got {v!r}")
        return tuple(float(x) for x in v)

    def limits(self, key: str) -> tuple[float, float]:
        v = self._get(key, _REQUIRED)
        ok = isinstance(v, list) and len(v) == 2
        ok = ok and all(not isinstance(x, bool) and isinstance(x, (int, float)) and not math.isnan(x) for x in v)
        if not ok or not v[0] < v[1]:
            self.fail(f"{key} must be two numbers [min, max] with min < max, got {v!r}")
        return float(v[0]), float(v[1])


_REQUIRED = object()


def _serial(sec: _Section) -> SerialSettings:
    port = sec.nonempty("port")
    return SerialSettings(
        port=port,
        baudrate=sec.integer("baudrate", 19200, lo=1),
        parity=sec.text("parity", "N", choices=("N", "E", "O")),
        bytesize=sec.integer("bytesize", 8, choices=(7, 8)),
        stopbits=sec.integer("stopbits", 1, choices=(1, 2)),
        timeout_s=sec.number("timeout_s", 0.5, positive=True),
    )


def _sensor(where: str, name: str, table: Any) -> SensorConfig:
    sec = _Section(where, name, table)
    extra = _CABLE_EXTRA if name == "cable" else _DIAL_EXTRA
    driver = sec.text("driver", _REQUIRED, choices=SENSOR_DRIVERS)
    keys = ("driver", *_SERIAL_KEYS, *extra, *(_MODBUS_KEYS if driver == "modbus" else _ASCII_KEYS))
    sec.allow(keys, f" for driver '{driver}'")
    serial = _serial(sec)
    limits = sec.limits("range_mm" if name == "cable" else "stroke_mm")
    scale = sec.number("scale", 1.0)
    if scale == 0.0:
        sec.fail("scale must not be 0")
    offset = sec.number("offset", 0.0)
    kw: dict[str, Any] = {}
    if name == "cable":
        kw["anchor_mm"] = sec.vec("anchor_mm", 3)
        kw["cable_offset_mm"] = sec.number("cable_offset_mm", 0.0)
    if driver == "modbus":
        data_type = sec.text("data_type", "int32", choices=tuple(DATA_TYPES))
        count = DATA_TYPES[data_type][1]
        regmap = RegisterMap(
            address=sec.integer("register", 0, lo=0, hi=0x10000 - count),
            register_type=sec.text("register_type", "holding", choices=REGISTER_TYPES),
            data_type=data_type,
            word_order=sec.text("word_order", "big", choices=WORD_ORDERS),
            scale=scale,
            offset=offset,
        )
        return SensorConfig(
            driver, serial, limits, device_id=sec.integer("device_id", 1, lo=1, hi=247), register=regmap, **kw
        )
    regex = sec.text("regex", DEFAULT_VALUE_REGEX)
    try:
        re.compile(regex)
    except re.error as exc:
        sec.fail(f"regex is not a valid regular expression: {exc}")
    return SensorConfig(
        driver,
        serial,
        limits,
        request=sec.text("request", "?"),
        regex=regex,
        line_ending=sec.text("line_ending", "\r\n", choices=LINE_ENDINGS),
        scale=scale,
        offset=offset,
        **kw,
    )


def _joints(where: str, table: Any) -> JointsConfig:
    sec = _Section(where, "joints", table)
    driver = sec.text("driver", _REQUIRED, choices=JOINT_DRIVERS)
    if driver == "manual":
        sec.allow(("driver",), " for driver 'manual'")
        return JointsConfig("manual")
    if driver == "csv":
        sec.allow(("driver", "path"), " for driver 'csv'")
        return JointsConfig("csv", path=sec.nonempty("path"))
    sec.allow(("driver", *_SERIAL_KEYS, *_LINE_JOINT_KEYS), " for driver 'line'")
    answer_regex = sec.text("answer_regex", "")
    if answer_regex:
        try:
            groups = re.compile(answer_regex).groups
        except re.error as exc:
            sec.fail(f"answer_regex is not a valid regular expression: {exc}")
        if groups != 6:
            sec.fail(f"answer_regex must have 6 groups (one per joint), got {groups}")
    return JointsConfig(
        "line",
        serial=_serial(sec),
        get_command=sec.nonempty("get_command") if sec.has("get_command") else "get joints",
        move_command=sec.text("move_command", "move to"),
        answer_regex=answer_regex,
        line_ending=sec.text("line_ending", "\n", choices=LINE_ENDINGS),
    )


def _capture(where: str, table: Any) -> CaptureSettings:
    sec = _Section(where, "capture", table)
    names = [f.name for f in fields(CaptureSettings)]
    sec.allow(names)
    d = CaptureSettings()
    kw: dict[str, Any] = {}
    for n in names:
        if n == "retries":
            kw[n] = sec.integer(n, d.retries, lo=0, hi=100)
        elif n in ("poll_s", "backoff_s"):
            kw[n] = sec.number(n, getattr(d, n), nonneg=True)
        else:
            kw[n] = sec.number(n, getattr(d, n), positive=True)
    return CaptureSettings(**kw)


def _plane(where: str, i: int, table: Any) -> PlaneConfig:
    sec = _Section(where, f"planes[{i}]", table)
    sec.allow(_PLANE_KEYS)
    label = sec.nonempty("label")
    normal = sec.vec("normal", 3)
    if normal is not None:
        nn = math.sqrt(sum(x * x for x in normal))
        if nn < 1e-9:
            sec.fail("normal must not be the zero vector")
        normal = tuple(x / nn for x in normal)
    corners = None
    if sec.has("corners"):
        c = sec.t["corners"]
        ok = isinstance(c, list) and len(c) == 3 and all(isinstance(r, list) and len(r) == 6 for r in c)
        ok = ok and all(
            not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for r in c for x in r
        )
        if not ok:
            sec.fail(f"corners must be 3 taught poses of 6 joint values (degrees), got {c!r}")
        corners = tuple(tuple(float(x) for x in r) for r in c)
    return PlaneConfig(
        label=label,
        normal=normal,
        tilt_deg=sec.number("tilt_deg", None),
        centre_mm=sec.vec("centre_mm", 3),
        corners=corners,
        region=sec.text("region", "parallelogram", choices=REGIONS),
    )


def _simulation(where: str, table: Any) -> SimulationConfig:
    sec = _Section(where, "simulation", table)
    sec.allow([f.name for f in fields(SimulationConfig)])
    kinds = sec._get("fault_kinds", list(FAULT_KINDS))
    if not isinstance(kinds, list) or not all(isinstance(k, str) for k in kinds):
        sec.fail(f"fault_kinds must be a list of strings, got {kinds!r}")
    for k in kinds:
        if k not in FAULT_KINDS:
            sec.fail(f"fault_kinds: unknown kind {k!r} (allowed: {', '.join(FAULT_KINDS)})")
    return SimulationConfig(
        seed=sec.integer("seed", 0, lo=0),
        faults=sec.number("faults", 0.0, nonneg=True, hi=1.0),
        fault_kinds=tuple(kinds),
        move_time_s=sec.number("move_time_s", 0.05, nonneg=True),
        wander_s=sec.number("wander_s", 0.3, nonneg=True),
        unplug_s=sec.number("unplug_s", 0.3, nonneg=True),
    )


def parse_rig_config(data: dict[str, Any], where: str = "RIG.toml", path: str = "") -> RigConfig:
    """Validate a parsed TOML document; raises ``RigConfigError`` with an exact message."""
    for k in data:
        if k not in SECTIONS:
            raise RigConfigError(f"{where}: unknown section [{k}] (allowed: {', '.join(SECTIONS)})")
    for k in ("cable", "dial", "joints"):
        if k not in data:
            raise RigConfigError(f"{where}: missing section [{k}]")
    rig = _Section(where, "rig", data.get("rig", {}))
    rig.allow(_RIG_KEYS)
    planes_raw = data.get("planes", [])
    if not isinstance(planes_raw, list):
        raise RigConfigError(f"{where}: planes must be an array of tables ([[planes]])")
    planes = tuple(_plane(where, i + 1, t) for i, t in enumerate(planes_raw))
    seen: set[str] = set()
    for i, p in enumerate(planes):
        if p.label in seen:
            raise RigConfigError(f"{where}: [planes[{i + 1}]] duplicate label {p.label!r}")
        seen.add(p.label)
    return RigConfig(
        cable=_sensor(where, "cable", data["cable"]),
        dial=_sensor(where, "dial", data["dial"]),
        joints=_joints(where, data["joints"]),
        capture=_capture(where, data.get("capture", {})),
        planes=planes,
        name=rig.text("name", "rig"),
        robot=rig.text("robot", DEFAULT_ROBOT),
        simulation=_simulation(where, data["simulation"]) if "simulation" in data else None,
        path=path,
    )


def load_rig_config(path: str | Path) -> RigConfig:
    """Read and validate a RIG.toml."""
    p = Path(path)
    where = str(p)
    try:
        text = read_input(p, "RIG.toml file", max_bytes=1_000_000).decode("utf-8")
    except InputFileError as exc:
        raise RigConfigError(str(exc)) from None
    except UnicodeDecodeError as exc:
        raise RigConfigError(f"{where}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigConfigError(f"{where}: not valid TOML ({exc})") from None
    return parse_rig_config(data, where=where, path=str(p))


def _serial_dict(s: SerialSettings) -> dict[str, Any]:
    return {
        "port": s.port,
        "baudrate": s.baudrate,
        "parity": s.parity,
        "bytesize": s.bytesize,
        "stopbits": s.stopbits,
        "timeout_s": s.timeout_s,
    }


def _sensor_dict(name: str, c: SensorConfig) -> dict[str, Any]:
    d: dict[str, Any] = {"driver": c.driver, **_serial_dict(c.serial)}
    if c.driver == "modbus":
        assert c.register is not None
        r = c.register
        d.update(
            device_id=c.device_id,
            register=r.address,
            register_type=r.register_type,
            data_type=r.data_type,
            word_order=r.word_order,
            scale=r.scale,
            offset=r.offset,
        )
    else:
        d.update(request=c.request, regex=c.regex, line_ending=c.line_ending, scale=c.scale, offset=c.offset)
    if name == "cable":
        d["range_mm"] = list(c.limits_mm)
        d["anchor_mm"] = list(c.anchor_mm) if c.anchor_mm is not None else None
        d["cable_offset_mm"] = c.cable_offset_mm
    else:
        d["stroke_mm"] = list(c.limits_mm)
    return d


def rig_config_to_dict(cfg: RigConfig) -> dict[str, Any]:
    """The TOML document of ``cfg`` (round-trips through ``parse_rig_config``)."""
    j = cfg.joints
    joints: dict[str, Any] = {"driver": j.driver}
    if j.driver == "csv":
        joints["path"] = j.path
    elif j.driver == "line":
        assert j.serial is not None
        joints.update(_serial_dict(j.serial))
        joints.update(
            get_command=j.get_command, move_command=j.move_command, answer_regex=j.answer_regex, line_ending=j.line_ending
        )
    out: dict[str, Any] = {
        "rig": {"name": cfg.name, "robot": cfg.robot},
        "cable": _sensor_dict("cable", cfg.cable),
        "dial": _sensor_dict("dial", cfg.dial),
        "joints": joints,
        "capture": asdict(cfg.capture),
    }
    planes = []
    for p in cfg.planes:
        pd: dict[str, Any] = {"label": p.label}
        if p.normal is not None:
            pd["normal"] = list(p.normal)
        if p.tilt_deg is not None:
            pd["tilt_deg"] = p.tilt_deg
        if p.centre_mm is not None:
            pd["centre_mm"] = list(p.centre_mm)
        if p.corners is not None:
            pd["corners"] = [list(r) for r in p.corners]
        pd["region"] = p.region
        planes.append(pd)
    if planes:
        out["planes"] = planes
    if cfg.simulation is not None:
        s = asdict(cfg.simulation)
        s["fault_kinds"] = list(cfg.simulation.fault_kinds)
        out["simulation"] = s
    return out


def write_rig_config(cfg: RigConfig, path: str | Path, header: str = "") -> None:
    """Write RIG.toml atomically (readers never see a partial file)."""
    p = Path(path)
    text = dumps(rig_config_to_dict(cfg), header=header or f"robocal rig configuration: {cfg.name}")
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)


def build_rig(cfg: RigConfig) -> Rig:
    """Open the configured devices (Modbus devices on the same port share one bus) and return the ``Rig``."""
    buses: dict[str, ModbusBus] = {}

    def sensor(name: str, c: SensorConfig) -> Any:
        if c.driver == "modbus":
            assert c.register is not None
            bus = buses.get(c.serial.port)
            if bus is None:
                bus = buses[c.serial.port] = ModbusBus(c.serial)
            elif bus.settings != c.serial:
                where = cfg.path or "RIG.toml"
                raise RigConfigError(
                    f"{where}: [{name}] shares port {c.serial.port} with another Modbus device but with different "
                    f"serial settings"
                )
            return ModbusRegisterSensor(name, bus, c.device_id, c.register)
        return AsciiLineSensor(name, c.serial, c.request, c.regex, c.scale, c.offset, c.line_ending)

    cable = sensor("cable", cfg.cable)
    dial = sensor("dial", cfg.dial)
    j = cfg.joints
    joints: Any
    if j.driver == "manual":
        joints = ManualJointSource("joints")
    elif j.driver == "csv":
        joints = CsvJointSource(cfg.resolve(j.path), "joints")
    else:
        assert j.serial is not None
        joints = LineJointController("joints", j.serial, j.get_command, j.move_command, j.answer_regex, j.line_ending)
    return Rig(
        cable,
        dial,
        joints,
        cfg.capture,
        cable_range_mm=cfg.cable.limits_mm,
        dial_stroke_mm=cfg.dial.limits_mm,
        source=cfg.name,
    )
