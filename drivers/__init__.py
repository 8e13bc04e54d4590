"""Rig drivers: device interfaces, Modbus RTU / ASCII serial drivers, rig configuration, simulator, capture.

Layers: ``base`` (Reading, fault kinds, CableSensor / DialIndicator / JointSource protocols) → ``modbus``,
``ascii``, ``joints`` (real drivers on pyserial / pymodbus) → ``rig`` (settled sample capture) → ``config``
(RIG.toml) → ``poses`` (planning), ``capture`` (resumable capture through a SampleSink), ``sim_server``
(simulated rig on ptys), ``cli`` (robocal subcommands). Schema of RIG.toml: ``drivers.config`` docstring.
"""

from __future__ import annotations

from .base import (
    CableSensor,
    CaptureAborted,
    CaptureError,
    CrcError,
    DeviceDisconnected,
    DeviceError,
    DeviceFault,
    DeviceTimeout,
    DialIndicator,
    FrameError,
    GarbageError,
    JointSource,
    OutOfRangeError,
    Reading,
    SettleTimeout,
)
from .capture import (
    CaptureReport,
    CsvFailureLog,
    CsvSink,
    Failure,
    FailureSink,
    SampleSink,
    capture_poses,
    load_captured_dataset,
    samples_to_dataset,
)
from .config import RigConfig, RigConfigError, build_rig, load_rig_config, parse_rig_config, write_rig_config
from .joints import CsvJointSource, ManualJointSource, Pose, read_poses, write_poses
from .rig import CaptureSettings, Rig, Sample

__all__ = [
    "CableSensor",
    "CaptureAborted",
    "CaptureError",
    "CaptureReport",
    "CaptureSettings",
    "CrcError",
    "CsvFailureLog",
    "CsvJointSource",
    "CsvSink",
    "DeviceDisconnected",
    "DeviceError",
    "DeviceFault",
    "DeviceTimeout",
    "DialIndicator",
    "Failure",
    "FailureSink",
    "FrameError",
    "GarbageError",
    "JointSource",
    "ManualJointSource",
    "OutOfRangeError",
    "Pose",
    "Reading",
    "Rig",
    "RigConfig",
    "RigConfigError",
    "Sample",
    "SampleSink",
    "SettleTimeout",
    "build_rig",
    "capture_poses",
    "load_captured_dataset",
    "load_rig_config",
    "parse_rig_config",
    "read_poses",
    "samples_to_dataset",
    "write_poses",
    "write_rig_config",
]
