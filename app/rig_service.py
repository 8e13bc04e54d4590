"""The rig behind the capture step: a simulated rig (drivers.sim_server on ptys) or serial devices (RIG.toml),
live readings with a settle indicator, single captures and a background capture of planned poses.

No streamlit here. One :class:`RigService` per session in this process (registry); all device access goes
through its lock, so the live-readings poll and a capture never talk to a serial port at the same time.
Captured samples go to the session through ``sessions.capture_sink.SessionSink`` (the same sink as ``robocal
capture``: fsync'd per sample, streamed to the Rerun recording, one capture per session at a time), so a reload,
a second tab or a crash never loses one; pose ids make a resumed capture skip what is done.
"""

from __future__ import annotations

import atexit
import collections
import threading
import time
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import sessions as store
from drivers import (
    CaptureAborted,
    CaptureError,
    CsvFailureLog,
    DeviceFault,
    ManualJointSource,
    Pose,
    RigConfig,
    RigConfigError,
    build_rig,
    capture_poses,
    load_rig_config,
    parse_rig_config,
)
from drivers.rig import Rig, Sample
from robocal.kinematics import DEFAULT_ROBOT, RobotModel
from robocal.sim import SimRig
from sessions.capture_sink import SessionSink

from .state import WizardState

_TEMPLATE = """# RIG.toml: the serial devices of the rig (see docs/rig-config.md)
[rig]
name = "workcell 1"
robot = "ROBOT"

[cable]            # drawstring displacement sensor, Modbus RTU
driver = "modbus"
port = "/dev/ttyUSB0"
baudrate = 9600
device_id = 1
register = 0
register_type = "holding"
data_type = "int32"
scale = 0.001
range_mm = [0.0, 2500.0]

[dial]             # dial indicator, Modbus RTU on the same bus
driver = "modbus"
port = "/dev/ttyUSB0"
baudrate = 9600
device_id = 2
register = 100
register_type = "input"
data_type = "int32"
scale = 0.0001
stroke_mm = [0.5, 12.0]

[joints]           # joint values typed in the wizard (or driver = "line" for a controller link)
driver = "manual"

[[planes]]
label = "P1"
tilt_deg = 0.0
"""


def toml_string(s: str) -> str:
    """``s`` as a TOML basic string."""
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def rig_template(robot: str = DEFAULT_ROBOT) -> str:
    """A RIG.toml to start from, for ``robot`` (the session's robot name)."""
    return _TEMPLATE.replace('"ROBOT"', toml_string(robot))


RIG_TEMPLATE = rig_template()


@dataclass(frozen=True)
class Live:
    """One live reading (or why there is none) and whether the recent readings are settled."""

    q_deg: tuple[float, ...] | None
    L_mm: float | None
    D_mm: float | None
    settled: bool
    spread: dict[str, float]
    error: str = ""
    busy: bool = False
    t: float = 0.0


@dataclass
class CaptureJob:
    """A background capture of planned poses; ``log`` holds its messages, ``report`` the final summary."""

    total: int
    done_before: int
    stop: threading.Event = field(default_factory=threading.Event)
    log: list[str] = field(default_factory=list)
    captured: int = 0
    failed: int = 0
    summary: str = ""
    finished: bool = False
    thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()


def _job_hook(job: CaptureJob) -> Any:
    """``SessionSink.on_append`` of a background capture: count the sample, stop cleanly after it if asked."""

    def hook(sample: Sample) -> None:
        job.captured += 1
        if job.stop.is_set():
            raise CaptureAborted("stopped by the operator")

    return hook


class RigService:
    """An open rig. ``kind`` "sim" (owns a SimulatedRigServer) or "serial"."""

    def __init__(self, kind: str, cfg: RigConfig, rig: Rig, server: Any = None, sim: SimRig | None = None) -> None:
        self.kind = kind
        self.cfg = cfg
        self.rig = rig
        self.server = server
        self.sim = sim  # the simulated rig's hidden truth and its nominal robot (kind "sim")
        self.lock = threading.Lock()
        self.readings: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=8)
        self.job: CaptureJob | None = None
        self.last = Live(None, None, None, False, {})

    @property
    def name(self) -> str:
        return self.cfg.name

    @property
    def can_move(self) -> bool:
        return bool(getattr(self.rig.joints, "can_move", False))

    @property
    def manual_joints(self) -> bool:
        return isinstance(self.rig.joints, ManualJointSource)

    def poll(self) -> Live:
        """One reading of all devices (skipped while a capture holds the rig: the last reading is returned)."""
        if not self.lock.acquire(blocking=False):
            return Live(self.last.q_deg, self.last.L_mm, self.last.D_mm, False, self.last.spread, busy=True,
                        t=self.last.t)
        try:
            if self.manual_joints:  # joints are typed at capture time: show the sensors only
                L, D = float(self.rig.cable.read().value), float(self.rig.dial.read().value)
                q: tuple[float, ...] = (0.0,) * 6
            else:
                q, L, D = self.rig.read_once()
        except (DeviceFault, ValueError) as exc:
            self.last = Live(None, None, None, False, {}, error=f"{type(exc).__name__}: {exc}", t=time.time())
            return self.last
        finally:
            self.lock.release()
        now = time.monotonic()
        self.readings.append((now, np.array([*q, L, D])))
        recent = np.stack([r for t, r in self.readings if now - t <= 2.0])
        s = self.rig.settings
        spread = recent.max(axis=0) - recent.min(axis=0) if len(recent) > 1 else np.full(8, np.inf)
        tol = np.array([s.tolerance_q_deg] * 6 + [s.tolerance_L_mm, s.tolerance_D_mm])
        settled = bool(len(recent) >= 3 and np.all(spread <= np.maximum(tol, 1e-12)))
        sp = {"L_mm": float(spread[6]), "D_mm": float(spread[7]), "q_deg": float(spread[:6].max())}
        qq = None if self.manual_joints else tuple(float(v) for v in q)
        self.last = Live(qq, float(L), float(D), settled, sp, t=time.time())
        return self.last

    def plan(self, n: int, seed: int) -> list[Pose]:
        """N poses over the rig's planes (the simulated rig's planner on its robot, or taught corners from RIG.toml)."""
        from drivers.poses import plan_poses_for_config

        return plan_poses_for_config(self.cfg, n, seed=seed, rig=self.sim)

    def capture_here(self, session: store.Session, plane: str, q_manual: tuple[float, ...] | None = None) -> Sample:
        """Capture one settled sample at the robot's current pose (typed joint values for manual joints)."""
        if self.job is not None and self.job.running:
            raise ValueError("a capture of planned poses is running; stop it first")
        with self.lock:
            if self.manual_joints:
                if q_manual is None:
                    raise ValueError("enter the six joint values shown on the pendant first")
                joints = self.rig.joints
                assert isinstance(joints, ManualJointSource)
                joints.set(q_manual)
            n = store.sample_count(session)
            pose_id = f"{plane}-manual-{n + 1:04d}-{int(time.time() * 1000) % 100000:05d}"
            try:
                sample = self.rig.capture(plane, pose_id)
            except (CaptureError, DeviceFault) as exc:
                raise ValueError(f"capture failed ({getattr(exc, 'kind', 'error')}): {exc}") from None
        try:
            sink = SessionSink(session, record=False)  # one sample: the viewer rebuilds the recording from the files
        except RuntimeError as exc:  # another capture is writing into this session
            raise ValueError(str(exc)) from None
        with sink:
            sink.append(sample)
        return sample

    def start_capture(self, session: store.Session, poses: list[Pose]) -> CaptureJob:
        """Move through ``poses`` in a background thread (skipping captured pose ids); one job at a time."""
        if not self.can_move:
            raise ValueError("this rig's joint source cannot move the robot: capture pose by pose instead")
        if self.job is not None and self.job.running:
            raise ValueError("a capture is already running")
        done = store.done_pose_ids(session)
        job = CaptureJob(total=len(poses), done_before=sum(p.pose_id in done for p in poses))
        try:
            sink = SessionSink(session, on_append=_job_hook(job))  # streams each sample to the Rerun recording
        except RuntimeError as exc:  # another capture (a CLI run, another app) is writing into this session
            raise ValueError(str(exc)) from None
        failures = CsvFailureLog(session.path / "failures.csv")

        def run() -> None:
            with self.lock:
                try:
                    rep = capture_poses(self.rig, poses, sink, failures, progress=False,
                                        log=lambda m: job.log.append(m))
                    job.failed = len(rep.failed)
                    job.summary = rep.summary()
                except Exception as exc:  # noqa: BLE001 - shown on the page
                    job.summary = f"capture stopped: {type(exc).__name__}: {exc}"
                finally:
                    failures.close()
                    sink.close()
                    job.finished = True

        job.thread = threading.Thread(target=run, name=f"robocal-capture-{session.id}", daemon=True)
        self.job = job
        job.thread.start()
        return job

    def close(self) -> None:
        if self.job is not None:
            self.job.stop.set()
            if self.job.thread is not None:
                self.job.thread.join(timeout=10.0)
        with self.lock:
            self.rig.close()
        if self.server is not None:
            self.server.stop()


_RIGS: dict[str, RigService] = {}
_GUARD = threading.Lock()


def get_rig(session: store.Session) -> RigService | None:
    with _GUARD:
        return _RIGS.get(str(session.path))


def _register(session: store.Session, svc: RigService) -> RigService:
    with _GUARD:
        old = _RIGS.pop(str(session.path), None)
    if old is not None:
        old.close()
    with _GUARD:
        _RIGS[str(session.path)] = svc
    return svc


def connect_sim(session: store.Session, seed: int = 0, faults: float = 0.0,
                robot: RobotModel | None = None) -> RigService:
    """Start the simulated rig (ptys, real Modbus/line drivers) of the session's robot (``robot`` overrides it) and
    open it: ``robocal.sim.make_rig(seed, robot=...)`` is its hidden truth, its work zone and planes come from that
    robot's FK, and the simulated arm starts at a pose on its first plane."""
    from drivers.sim_server import SimulatedRigServer
    from robocal.sim import make_rig

    if not 0.0 <= faults <= 0.5:
        raise ValueError(f"fault rate must be between 0 and 0.5, got {faults:g}")
    if robot is None:
        robot = WizardState.from_manifest(store.read_manifest(session)).robot_model()
    sim = make_rig(int(seed), robot=robot)
    first = sim.planes[0].label
    server = SimulatedRigServer(seed=int(seed), faults=float(faults), rig=sim,
                                start_q=[float(v) for v in sim.seed_q[first]]).start()
    try:
        assert server.config_path is not None
        cfg = load_rig_config(server.config_path)
        rig = build_rig(cfg)
    except Exception:
        server.stop()
        raise
    return _register(session, RigService("sim", cfg, rig, server, sim))


def parse_rig_text(text: str, where: str = "RIG.toml") -> RigConfig:
    """Validate RIG.toml text (data only: TOML, no code); RigConfigError with the exact message."""
    if len(text) > 200_000:
        raise RigConfigError(f"{where}: larger than 200 kB")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigConfigError(f"{where}: not valid TOML ({exc})") from None
    return parse_rig_config(data, where=where)


def connect_serial(session: store.Session, text: str) -> RigService:
    """Open the serial devices described by RIG.toml text."""
    cfg = parse_rig_text(text)
    try:
        rig = build_rig(cfg)
    except (OSError, DeviceFault) as exc:
        raise ValueError(f"cannot open the devices: {exc}") from None
    return _register(session, RigService("serial", cfg, rig))


def rig_toml_from_form(cable_port: str, dial_port: str, baudrate: int, joints: str, robot_port: str = "",
                       robot: str = DEFAULT_ROBOT, planes: list[tuple[str, float]] | None = None) -> str:
    """RIG.toml text for the common set-up: cable and dial on Modbus RTU, joints typed or from a line controller."""
    q = toml_string
    out = rig_template(robot).split("[cable]")[0]
    out += (f"[cable]\ndriver = \"modbus\"\nport = {q(cable_port)}\nbaudrate = {int(baudrate)}\ndevice_id = 1\n"
            "register = 0\nregister_type = \"holding\"\ndata_type = \"int32\"\nscale = 0.001\nrange_mm = [0.0, 2500.0]\n\n"
            f"[dial]\ndriver = \"modbus\"\nport = {q(dial_port)}\nbaudrate = {int(baudrate)}\ndevice_id = 2\n"
            "register = 100\nregister_type = \"input\"\ndata_type = \"int32\"\nscale = 0.0001\nstroke_mm = [0.5, 12.0]\n\n")
    if joints == "line":
        out += f"[joints]\ndriver = \"line\"\nport = {q(robot_port)}\nbaudrate = {int(baudrate)}\n"
    else:
        out += "[joints]\ndriver = \"manual\"\n"
    for lab, tilt in planes or []:
        out += f"\n[[planes]]\nlabel = {q(lab)}\ntilt_deg = {float(tilt)}\n"
    return out


MAX_POSES_BYTES = 5_000_000


def poses_from_upload(data: bytes, filename: str) -> list[Pose]:
    """Poses to capture from an uploaded POSES.csv (q1..q6, plane, pose_id: the Select step's export or the next
    measurement planned on the Results page); ValueError naming the file, row and column."""
    import tempfile
    from pathlib import Path

    from drivers.joints import read_poses

    name = Path(str(filename).replace("\\", "/")).name or "POSES.csv"
    if len(data) > MAX_POSES_BYTES:
        raise ValueError(f"{name}: larger than {MAX_POSES_BYTES // 1_000_000} MB; a pose file is a few kB")
    with tempfile.TemporaryDirectory(prefix="robocal-poses-") as d:
        p = Path(d) / "POSES.csv"
        p.write_bytes(data)
        try:
            poses = read_poses(p)
        except ValueError as exc:
            raise ValueError(str(exc).replace(str(p), name)) from None
    if not poses:
        raise ValueError(f"{name}: no poses")
    return poses


def disconnect(session: store.Session) -> None:
    with _GUARD:
        svc = _RIGS.pop(str(session.path), None)
    if svc is not None:
        svc.close()


def disconnect_all() -> None:
    """Close every rig of this process (stops simulated rigs and their ptys); registered at exit."""
    with _GUARD:
        items = list(_RIGS.values())
        _RIGS.clear()
    for svc in items:
        svc.close()


atexit.register(disconnect_all)
