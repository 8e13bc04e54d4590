"""A simulated rig served over pseudo-terminals, so the real drivers can be exercised end to end.

``SimulatedRigServer(seed, faults, dir).start()`` runs, in background threads:

* the drawstring sensor and the dial indicator as Modbus RTU slaves (RTU framing and CRC implemented here on the
  pty master; the client side is the real pymodbus driver), or the dial as an ASCII line indicator;
* the robot as the joint line protocol (``get joints`` / ``move to``), moving smoothly in ``move_time_s``
  (``robocal.sim.motion_profile``).

Each device has its own pty; RIG.toml points to stable symlinks in ``dir`` (``cable``, ``dial``, ``robot``), so
an unplug (master closed, symlink removed, a new pty linked ``unplug_s`` later) looks like a USB adapter pulled
and put back. The physics is ``robocal.sim``; this module keeps only the clock, the lock and the random draws
(``SimPhysics``). The hidden true model is ``make_rig(seed, robot=...)`` (random DH errors and Hayati tilts of
0.2–0.4° at the nominally parallel joints, the realistic rig); ``SimRig.contact``/``read``: the dial
reads the plane its tool axis meets within the stroke (D = (n·p − c)/(n·z), contact point inside the plane's 1 m
patch, the axis within 30° of the plane's normal — the most perpendicular such plane), else 0 (no contact);
L = ‖p − anchor‖ − cable_offset; Gaussian noise per reading (sigma_L, sigma_D of the rig); the robot stands where
its repeatability (``SimRig.pose_error``, drawn once per move) puts it.

Faults (``faults`` = RATE, ``fault_kinds`` ⊆ timeout, crc, garbage, unplug, unstable): each request to a device
draws a transport fault with probability RATE (kind uniform among the enabled ones the device supports: crc only
for Modbus); each robot move is followed, with probability RATE, by ``wander_s`` seconds of unstable cable and
dial readings (``robocal.sim.settling_wander``: a decaying 0.08 s-period oscillation plus jitter, 0.5 mm / 0.2 mm)
before they settle; a capture hold shorter than about one period can mistake a crest for a settled value (the
default hold here is 0.08 s).

(Over 500 lines on purpose: the wire side of three simulated devices — Modbus RTU framing and CRC, the joint line
protocol, the ASCII dial, fault injection — shares the pty plumbing; the physics is robocal.sim: ``SimRig``'s
readings, contact and repeatability, ``motion_profile`` and ``settling_wander``.)
"""

from __future__ import annotations

import errno
import math
import os
import select
import shutil
import struct
import tempfile
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from robocal.kinematics import PRESETS, RobotModel, get_robot
from robocal.sim import SimRig, make_rig, motion_profile, settling_wander, work_zone

from .config import (
    FAULT_KINDS,
    JointsConfig,
    PlaneConfig,
    RigConfig,
    SensorConfig,
    SimulationConfig,
    write_rig_config,
)
from .registers import RegisterMap, crc_ok, with_crc
from .rig import CaptureSettings
from .serialport import SerialSettings

if TYPE_CHECKING:
    from robocal.data import Dataset

    from .capture import CaptureReport
    from .joints import Pose

DEFAULT_CABLE_REGISTER = RegisterMap(address=0, register_type="holding", data_type="int32", scale=0.001)
DEFAULT_DIAL_REGISTER = RegisterMap(address=100, register_type="input", data_type="int32", scale=0.0001)
SIM_CAPTURE = CaptureSettings(
    tolerance_L_mm=0.1,
    tolerance_D_mm=0.03,
    tolerance_q_deg=0.001,
    hold_s=0.08,  # one wander period: a crest of unstable readings cannot pass as settled
    timeout_s=3.0,
    retries=3,
    backoff_s=0.05,
    poll_s=0.0,
    reach_tolerance_deg=0.01,
)
ASCII_DIAL_REGEX = r"A([-+]?\d+\.\d+)"
CABLE_RANGE_MM = (0.0, 2500.0)
_TRANSPORT = {"modbus": ("timeout", "crc", "garbage", "unplug"), "line": ("timeout", "garbage", "unplug")}


class _Pty:
    """A pty reachable through a stable symlink; ``unplug``/``plug`` replace it like a pulled USB adapter."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self._slave = -1
        self.lock = threading.Lock()

    def plug(self) -> None:
        with self.lock:
            m, s = os.openpty()
            tty.setraw(s)
            os.set_blocking(m, False)
            self.master, self._slave = m, s  # keep a slave fd open: master reads never see EIO while no client
            tmp = self.link.with_name(self.link.name + ".new")
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(os.ttyname(s), tmp)
            os.replace(tmp, self.link)

    def unplug(self) -> None:
        with self.lock:
            if os.path.lexists(self.link):
                os.unlink(self.link)
            for fd in (self.master, self._slave):
                if fd >= 0:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self.master = self._slave = -1

    def read(self, timeout: float) -> bytes:
        m = self.master
        if m < 0:
            time.sleep(timeout)
            return b""
        try:
            r, _, _ = select.select([m], [], [], timeout)
            return os.read(m, 4096) if r else b""
        except (OSError, ValueError):
            return b""

    def write(self, data: bytes) -> None:
        try:
            os.write(self.master, data)
        except OSError as exc:  # nobody reading (buffer full) or unplugged: the bytes are lost, like on a wire
            if exc.errno not in (errno.EAGAIN, errno.EIO, errno.EBADF):
                raise


class SimPhysics:
    """Robot state and sensor readings of a ``SimRig`` over time; thread-safe; times from ``time.monotonic``. The
    physics is robocal.sim's (``SimRig.read``/``contact``/``pose_error``, ``motion_profile``, ``settling_wander``);
    here are the clock, the lock and the random draws (in a fixed order, so a seed gives the same readings). The
    arm starts at ``start_q`` (deg), by default the centre pose of its robot's work zone (``robocal.sim.work_zone``)."""

    def __init__(
        self,
        rig: SimRig,
        rng: np.random.Generator,
        move_time_s: float = 0.05,
        wander_s: float = 0.3,
        unstable_rate: float = 0.0,
        start_q: Sequence[float] | None = None,
    ) -> None:
        self.rig = rig
        self.rng = rng
        self.move_time_s = move_time_s
        self.wander_s = wander_s
        self.unstable_rate = unstable_rate
        # default: the centre pose of the robot's work zone (for the HSR-JR680 where HSR-P was recorded)
        q0 = np.asarray(work_zone(rig.nominal).seed_q if start_q is None else start_q, dtype=float)
        self._from = q0.copy()
        self._to = q0.copy()
        self._t0 = time.monotonic() - 10.0
        self._wander: tuple[float, float] | None = None  # (start, phase)
        self.unstable_moves = 0
        self._q_error = np.zeros(6)
        self.lock = threading.Lock()

    def _q_at(self, t: float) -> np.ndarray:
        return motion_profile(self._from, self._to, t - self._t0, self.move_time_s)

    def q_now(self) -> np.ndarray:
        with self.lock:
            return self._q_at(time.monotonic())

    def move_to(self, q: Sequence[float]) -> None:
        with self.lock:
            now = time.monotonic()
            self._from = self._q_at(now)
            self._to = np.asarray(q, dtype=float)
            self._t0 = now
            self._wander = None
            self._q_error = self.rig.pose_error(self.rng)  # repeatability: where this move really ends
            if self.unstable_rate > 0 and self.rng.random() < self.unstable_rate:
                self._wander = (now + self.move_time_s, float(self.rng.uniform(0, 2 * np.pi)))
                self.unstable_moves += 1

    def contact(self, q: np.ndarray) -> tuple[str | None, float, np.ndarray]:
        """(plane label or None, true D (0 if none), TCP position (3,)) for the true pose at q (6,) deg."""
        return self.rig.contact(q)

    def readings(self) -> tuple[float, float]:
        """Noisy (L, D) in mm at the current pose (D = 0 when the dial touches no plane): robocal.sim's reading,
        plus the device's unsettled wander after an unstable move (``settling_wander``)."""
        with self.lock:
            now = time.monotonic()
            q = self._q_at(now)
            wander = self._wander
            jitter = self.rng.uniform(-1.0, 1.0, 2)
            label, L, D = self.rig.read(q, self.rng, self._q_error)
        if wander is not None:
            dL, dD = settling_wander(now - wander[0], self.wander_s, wander[1], jitter, label is not None)
            L += dL
            D += dD
        return L, D


class _Faults:
    def __init__(self, rate: float, kinds: Sequence[str], rng: np.random.Generator, counter: Counter[str]) -> None:
        self.rate = rate
        self.kinds = tuple(kinds)
        self.rng = rng
        self.counter = counter
        self.lock = threading.Lock()

    def draw(self, device_kinds: Sequence[str]) -> str | None:
        allowed = [k for k in device_kinds if k in self.kinds]
        if not allowed or self.rate <= 0:
            return None
        with self.lock:
            if self.rng.random() >= self.rate:
                return None
            kind = allowed[int(self.rng.integers(len(allowed)))]
            self.counter[kind] += 1
            return kind

    def garbage(self, line: bool) -> bytes:
        with self.lock:
            n = int(self.rng.integers(4, 24))
            data = bytes(self.rng.integers(0, 256, n, dtype=np.uint8))
        if line:
            return data.replace(b"\n", b"#").replace(b"\r", b"#") + b"\r\n"
        return data


class _Device(threading.Thread):
    """One simulated device on its own pty."""

    protocol = "line"

    def __init__(self, name: str, pty: _Pty, faults: _Faults, unplug_s: float, stop: threading.Event) -> None:
        super().__init__(name=f"sim-{name}", daemon=True)
        self.dev_name = name
        self.pty = pty
        self.faults = faults
        self.unplug_s = unplug_s
        self.stop_event = stop
        self.requests = 0

    def fault(self) -> str | None:
        kind = self.faults.draw(_TRANSPORT[self.protocol])
        if kind == "unplug":
            self.pty.unplug()
            self.stop_event.wait(self.unplug_s)
            if not self.stop_event.is_set():
                self.pty.plug()
        return kind

    def run(self) -> None:
        buf = b""
        while not self.stop_event.is_set():
            data = self.pty.read(0.05)
            if not data:
                buf = b""  # an inter-frame gap ends a partial frame
                self.idle()
                continue
            buf = self.feed(buf + data)

    def idle(self) -> None:
        """Called when nothing arrived for a while (streaming devices write here)."""

    def feed(self, buf: bytes) -> bytes:
        raise NotImplementedError


class _ModbusDevice(_Device):
    protocol = "modbus"

    def __init__(self, name: str, pty: _Pty, faults: _Faults, unplug_s: float, stop: threading.Event,
                 device_id: int, regmap: RegisterMap, value: Callable[[], float]) -> None:  # fmt: skip
        super().__init__(name, pty, faults, unplug_s, stop)
        self.device_id = device_id
        self.regmap = regmap
        self.value = value

    def feed(self, buf: bytes) -> bytes:
        while len(buf) >= 8:
            frame = buf[:8]
            if not crc_ok(frame):
                buf = buf[1:]  # resynchronise
                continue
            buf = buf[8:]
            if frame[0] != self.device_id:
                continue  # for another device on the bus
            self.requests += 1
            self.answer(frame)
        return buf

    def answer(self, frame: bytes) -> None:
        kind = self.fault()
        if kind in ("timeout", "unplug"):
            return
        dev, fc = frame[0], frame[1]
        addr, count = struct.unpack(">HH", frame[2:6])
        rm = self.regmap
        if fc not in (3, 4):
            resp = with_crc(bytes([dev, fc | 0x80, 1]))
        elif fc != rm.function_code or addr < rm.address or addr + count > rm.address + rm.count or count < 1:
            resp = with_crc(bytes([dev, fc | 0x80, 2]))
        else:
            regs = rm.encode(self.value())[addr - rm.address : addr - rm.address + count]
            resp = with_crc(bytes([dev, fc, 2 * count]) + b"".join(struct.pack(">H", r) for r in regs))
        if kind == "crc":
            resp = resp[:-2] + bytes([resp[-2] ^ 0x5A, resp[-1] ^ 0xA5])
        elif kind == "garbage":
            resp = self.faults.garbage(line=False)
        self.pty.write(resp)


class _LineDevice(_Device):
    def feed(self, buf: bytes) -> bytes:
        data = buf.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        *lines, rest = data.split(b"\n")
        for ln in lines:
            text = ln.decode("ascii", errors="replace").strip()
            if not text:
                continue
            self.requests += 1
            kind = self.fault()
            if kind in ("timeout", "unplug"):
                continue
            reply = self.reply(text)
            if reply is None:
                continue
            self.pty.write(self.faults.garbage(line=True) if kind == "garbage" else reply.encode("ascii") + b"\r\n")
        return rest

    def reply(self, text: str) -> str | None:
        raise NotImplementedError


class _AsciiIndicator(_LineDevice):
    """Answers ``?`` with ``01A+0001.2345`` (mm), or streams such lines every ``period_s`` when ``stream``."""

    def __init__(self, name: str, pty: _Pty, faults: _Faults, unplug_s: float, stop: threading.Event,
                 value: Callable[[], float], stream: bool, period_s: float = 0.005) -> None:  # fmt: skip
        super().__init__(name, pty, faults, unplug_s, stop)
        self.value = value
        self.stream = stream
        self.period_s = period_s

    @staticmethod
    def format(v: float) -> str:
        return f"01A{v:+010.4f}"

    def reply(self, text: str) -> str | None:
        if self.stream:
            return None
        return self.format(self.value()) if text == "?" else "ERR unknown command"

    def run(self) -> None:
        if not self.stream:
            super().run()
            return
        while not self.stop_event.is_set():
            self.pty.read(self.period_s)  # discard input
            kind = self.fault()
            if kind in ("timeout", "unplug"):
                continue
            line = self.faults.garbage(line=True) if kind == "garbage" else (self.format(self.value()) + "\r\n").encode()
            self.pty.write(line)


class _RobotController(_LineDevice):
    """``get joints`` → six angles (4 decimals); ``move to q1 … q6`` → ``OK``."""

    def __init__(self, name: str, pty: _Pty, faults: _Faults, unplug_s: float, stop: threading.Event,
                 physics: SimPhysics) -> None:  # fmt: skip
        super().__init__(name, pty, faults, unplug_s, stop)
        self.physics = physics

    def reply(self, text: str) -> str | None:
        low = text.lower()
        if low == "get joints":
            return " ".join(f"{v:.4f}" for v in self.physics.q_now())
        if low.startswith("move to"):
            parts = text[7:].replace(",", " ").split()
            try:
                q = [float(v) for v in parts]
            except ValueError:
                return "ERR joint values must be numbers"
            if len(q) != 6 or not all(math.isfinite(v) for v in q):
                return "ERR expected 6 joint values"
            self.physics.move_to(q)
            return "OK"
        return "ERR unknown command"


class SimulatedRigServer:
    """The simulated rig on ptys; ``start()`` writes ``config_path`` (RIG.toml) pointing at stable symlinks.

    ``dir``: folder for the symlinks (and RIG.toml unless ``config_path``); a temporary folder (removed by
    ``stop``) when None. ``rig`` is the hidden truth (``robocal.sim.SimRig``; default ``make_rig(seed, robot=...)``,
    whose robot has a realistic repeatability — ``repeatability_deg`` sets it, 0 for a robot that stands exactly
    where it reports). ``robot``: the nominal robot of that default rig, a preset name, a robot JSON path or a
    model (default: ``robocal.kinematics.DEFAULT_ROBOT``); RIG.toml names it (the preset, or the file's absolute
    path). ``injected`` counts faults by kind.
    """

    def __init__(
        self,
        seed: int = 0,
        faults: float = 0.0,
        dir: str | Path | None = None,
        *,
        fault_kinds: Sequence[str] = FAULT_KINDS,
        config_path: str | Path | None = None,
        move_time_s: float = 0.05,
        wander_s: float = 0.3,
        unplug_s: float = 0.3,
        cable_register: RegisterMap = DEFAULT_CABLE_REGISTER,
        dial_register: RegisterMap = DEFAULT_DIAL_REGISTER,
        dial_protocol: str = "modbus",
        capture: CaptureSettings = SIM_CAPTURE,
        timeout_s: float | None = None,
        start_q: Sequence[float] | None = None,
        rig: SimRig | None = None,
        repeatability_deg: float | None = None,
        robot: str | Path | RobotModel | None = None,
    ) -> None:
        if rig is not None and robot is not None:
            raise ValueError("give either the rig or its robot, not both")
        for k in fault_kinds:
            if k not in FAULT_KINDS:
                raise ValueError(f"unknown fault kind {k!r} (allowed: {', '.join(FAULT_KINDS)})")
        if not 0.0 <= faults <= 1.0:
            raise ValueError(f"faults must be a rate in [0, 1], got {faults}")
        if dial_protocol not in ("modbus", "ascii", "ascii-stream"):
            raise ValueError(f"dial_protocol must be 'modbus', 'ascii' or 'ascii-stream', got {dial_protocol!r}")
        self.seed = seed
        self.faults = faults
        self.fault_kinds = tuple(fault_kinds)
        self._dir_arg = None if dir is None else Path(dir)
        self._config_arg = None if config_path is None else Path(config_path)
        self.move_time_s = move_time_s
        self.wander_s = wander_s
        self.unplug_s = unplug_s
        self.cable_register = cable_register
        self.dial_register = dial_register
        self.dial_protocol = dial_protocol
        self.capture_settings = capture
        # the simulator answers within ms but is a Python thread that a loaded machine can stall: without injected
        # faults a generous serial timeout costs nothing; with them, a short one keeps injected timeouts quick
        self.timeout_s = timeout_s if timeout_s is not None else (0.2 if faults > 0 else 1.0)
        model = None if robot is None else get_robot(robot if isinstance(robot, RobotModel) else str(robot))
        self.rig = rig or make_rig(seed, sigma_q_deg=repeatability_deg, robot=model)
        self.robot_ref = self.rig.nominal.name  # the [rig] robot of RIG.toml: what get_robot() finds again
        if isinstance(robot, (str, Path)) and self.rig.nominal is not PRESETS.get(self.robot_ref):
            self.robot_ref = str(Path(robot).resolve())
        self.injected: Counter[str] = Counter()
        self.physics = SimPhysics(
            self.rig,
            np.random.default_rng([seed, 1]),
            move_time_s=move_time_s,
            wander_s=wander_s,
            unstable_rate=faults if "unstable" in self.fault_kinds else 0.0,
            start_q=start_q,
        )
        self.dir: Path | None = None
        self.config_path: Path | None = None
        self.config: RigConfig | None = None
        self._own_dir = False
        self._stop = threading.Event()
        self._ptys: list[_Pty] = []
        self._threads: list[_Device] = []
        self._fault_gens: list[_Faults] = []

    def build_config(self, d: Path) -> RigConfig:
        """The RigConfig this server writes when its device symlinks live in folder ``d``."""
        ser = SerialSettings(port="", baudrate=115200, parity="N", bytesize=8, stopbits=1, timeout_s=self.timeout_s)
        cable = SensorConfig("modbus", replace(ser, port=str(d / "cable")), CABLE_RANGE_MM, 1, self.cable_register)
        stroke = (float(self.rig.stroke_mm[0]), float(self.rig.stroke_mm[1]))
        if self.dial_protocol == "modbus":
            dial = SensorConfig("modbus", replace(ser, port=str(d / "dial")), stroke, 2, self.dial_register)
        else:
            req = "?" if self.dial_protocol == "ascii" else ""
            dial = SensorConfig("ascii", replace(ser, port=str(d / "dial")), stroke, request=req, regex=ASCII_DIAL_REGEX)
        joints = JointsConfig("line", serial=replace(ser, port=str(d / "robot")))
        planes = tuple(
            PlaneConfig(
                label=p.label,
                normal=tuple(float(x) for x in p.normal),  # type: ignore[arg-type]
                tilt_deg=float(p.tilt_deg),
                centre_mm=tuple(float(x) for x in p.centre_mm),  # type: ignore[arg-type]
            )
            for p in self.rig.planes
        )
        sim = SimulationConfig(
            seed=self.seed,
            faults=self.faults,
            fault_kinds=self.fault_kinds,
            move_time_s=self.move_time_s,
            wander_s=self.wander_s,
            unplug_s=self.unplug_s,
        )
        return RigConfig(
            cable=cable,
            dial=dial,
            joints=joints,
            capture=self.capture_settings,
            planes=planes,
            name=f"simulated rig (seed {self.seed})",
            robot=self.robot_ref,
            simulation=sim,
        )

    def start(self) -> SimulatedRigServer:
        """Create the ptys and symlinks, start the device threads, write RIG.toml; returns self."""
        if self._threads:
            return self
        if self._dir_arg is None:
            self.dir = Path(tempfile.mkdtemp(prefix="robocal-sim-"))
            self._own_dir = True
        else:
            self.dir = self._dir_arg
            self.dir.mkdir(parents=True, exist_ok=True)
        d = self.dir
        self._stop.clear()
        cfg = self.build_config(d)
        rngs = [np.random.default_rng([self.seed, 10 + k]) for k in range(3)]
        cable_pty, dial_pty, robot_pty = (_Pty(d / n) for n in ("cable", "dial", "robot"))
        self._ptys = [cable_pty, dial_pty, robot_pty]
        for p in self._ptys:
            p.plug()
        def value_L() -> float:
            return self.physics.readings()[0]

        def value_D() -> float:
            return self.physics.readings()[1]

        self._fault_gens = [_Faults(self.faults, self.fault_kinds, rngs[i], self.injected) for i in range(3)]
        mk = self._fault_gens.__getitem__
        assert cfg.cable.register is not None
        devices: list[_Device] = [
            _ModbusDevice("cable", cable_pty, mk(0), self.unplug_s, self._stop, cfg.cable.device_id,
                          cfg.cable.register, value_L),  # fmt: skip
        ]
        if cfg.dial.driver == "modbus":
            assert cfg.dial.register is not None
            devices.append(
                _ModbusDevice("dial", dial_pty, mk(1), self.unplug_s, self._stop, cfg.dial.device_id,
                              cfg.dial.register, value_D)  # fmt: skip
            )
        else:
            devices.append(
                _AsciiIndicator("dial", dial_pty, mk(1), self.unplug_s, self._stop, value_D,
                                stream=self.dial_protocol == "ascii-stream")  # fmt: skip
            )
        devices.append(_RobotController("robot", robot_pty, mk(2), self.unplug_s, self._stop, self.physics))
        self._threads = devices
        for t in devices:
            t.start()
        self.config_path = self._config_arg or d / "RIG.toml"
        self.config = replace(cfg, path=str(self.config_path))
        write_rig_config(
            cfg,
            self.config_path,
            header=f"simulated rig {self.rig.nominal.name} (robocal.sim.make_rig({self.seed})), devices on ptys linked in "
            f"{d}\n"
            "written by SimulatedRigServer; valid while the simulator runs",
        )
        return self

    def stop(self) -> None:
        """Stop the threads, close the ptys, remove the symlinks (and the temporary folder)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        for p in self._ptys:
            p.unplug()
        self._threads = []
        self._ptys = []
        if self._own_dir and self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)

    def set_faults(self, rate: float, kinds: Sequence[str] | None = None) -> None:
        """Change the fault rate (and kinds) while running; RIG.toml is not rewritten."""
        kinds = self.fault_kinds if kinds is None else tuple(kinds)
        for k in kinds:
            if k not in FAULT_KINDS:
                raise ValueError(f"unknown fault kind {k!r} (allowed: {', '.join(FAULT_KINDS)})")
        self.faults, self.fault_kinds = rate, kinds
        for f in self._fault_gens:
            with f.lock:
                f.rate, f.kinds = rate, kinds
        with self.physics.lock:
            self.physics.unstable_rate = rate if "unstable" in kinds else 0.0

    @property
    def running(self) -> bool:
        return bool(self._threads) and not self._stop.is_set()

    def requests(self) -> dict[str, int]:
        """Requests served per device so far."""
        return {t.dev_name: t.requests for t in self._threads}

    def __enter__(self) -> SimulatedRigServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass(frozen=True)
class SimulatedSession:
    """A session captured from the simulator: the samples as a Dataset, the hidden truth, the capture report."""

    dataset: Dataset
    rig: SimRig
    report: CaptureReport
    session_dir: Path
    config: RigConfig
    poses: tuple[Pose, ...]


def capture_simulated_session(
    session_dir: str | Path,
    n_poses: int = 60,
    seed: int = 0,
    faults: float = 0.0,
    *,
    pose_seed: int = 0,
    progress: bool = False,
    **server_kw: Any,
) -> SimulatedSession:
    """Start a simulator in-process, plan ``n_poses``, capture them through the real drivers into
    ``session_dir`` (samples.csv, failures.csv), stop it; returns the captured ``Dataset`` and the truth."""
    from .capture import CsvFailureLog, CsvSink, capture_poses, load_captured_dataset, session_files
    from .config import build_rig
    from .poses import plan_poses_for_config

    d = Path(session_dir)
    d.mkdir(parents=True, exist_ok=True)
    with SimulatedRigServer(seed=seed, faults=faults, **server_kw) as server:
        assert server.config is not None
        cfg = server.config
        poses = plan_poses_for_config(cfg, n_poses, seed=pose_seed, rig=server.rig)  # the robot it serves
        samples_path, failures_path = session_files(d)
        sink, failures = CsvSink(samples_path), CsvFailureLog(failures_path)
        rig = build_rig(cfg)
        try:
            report = capture_poses(rig, poses, sink, failures, progress=progress, log=lambda m: None)
        finally:
            rig.close()
            sink.close()
            failures.close()
    return SimulatedSession(load_captured_dataset(d), server.rig, report, d, cfg, tuple(poses))
