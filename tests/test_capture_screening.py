"""Glitch screening during capture: a gross cable reading is re-measured at once, nothing is dropped."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from drivers.capture import CsvFailureLog, CsvSink, capture_poses, load_captured_dataset
from drivers.config import build_rig
from drivers.poses import plan_poses_for_config
from drivers.screening import GlitchScreen
from drivers.sim_server import SIM_CAPTURE, SimulatedRigServer
from robocal.sim import make_rig

# a robot near its nominal model (0.2 mm / 0.02° DH errors, a cable residual of ~0.1-0.3 mm as on HSR-P): the
# screen runs before any calibration, so it judges against the nominal kinematics
NEAR_NOMINAL = {"dh_error_mm": 0.2, "dh_error_deg": 0.02}


def test_screen_flags_a_gross_reading_only() -> None:
    rig = make_rig(seed=3, glitch_rate=0.0, **NEAR_NOMINAL)  # the only gross readings are the three added below
    ds, _ = rig.dataset(40, seed=1)
    screen = GlitchScreen(rig.nominal)
    flagged = []
    for i in range(len(ds)):
        L = ds.L_mm[i] + (3.0 if i in (25, 65, 105) else 0.0)
        why = screen.check(str(ds.plane[i]), ds.q_deg[i], L)
        if why is None:
            screen.add(str(ds.plane[i]), ds.q_deg[i], L)
        else:
            flagged.append(i)
            assert "re-measure this pose now" in why
    assert flagged == [25, 65, 105]


class GlitchOnce:
    """The real rig, but the first reading at one pose is 3 mm off (a cable snag)."""

    def __init__(self, rig, pose_id: str) -> None:
        self.rig, self.pose_id, self.done = rig, pose_id, False

    def __getattr__(self, name):
        return getattr(self.rig, name)

    def capture(self, plane, pose_id, target_q=None):
        s = self.rig.capture(plane, pose_id, target_q=target_q)
        if pose_id == self.pose_id and not self.done:
            self.done = True
            return replace(s, L_mm=s.L_mm + 3.0)
        return s


def test_capture_remeasures_the_glitch(tmp_path: Path) -> None:
    # no faults, so no wander to wait out: a 20 ms hold instead of the simulated rig's 80 ms
    with SimulatedRigServer(seed=4, faults=0.0, dir=tmp_path / "rig", move_time_s=0.01,
                            rig=make_rig(seed=4, **NEAR_NOMINAL), capture=replace(SIM_CAPTURE, hold_s=0.02)) as server:
        cfg = server.config
        poses = plan_poses_for_config(cfg, 90, seed=0)
        target = poses[-1].pose_id  # the last pose of its plane: 29 earlier samples to compare with
        real = build_rig(cfg)
        rig = GlitchOnce(real, target)
        sink, failures = CsvSink(tmp_path / "samples.csv"), CsvFailureLog(tmp_path / "failures.csv")
        try:
            report = capture_poses(rig, poses, sink, failures, progress=False, log=lambda m: None,
                                   screen=GlitchScreen(server.rig.nominal))
        finally:
            real.close()
            sink.close()
            failures.close()
        truth = server.rig
    assert report.remeasured == (target,) and report.still_flagged == ()
    ds = load_captured_dataset(tmp_path)
    assert len(ds) == 90
    L_true, _ = truth.true_readings(ds.q_deg, ds.plane)
    # the stored reading is the re-measured one: off by the repeatability (σ 0.002° per joint: < 0.3 mm), not by 3 mm
    assert np.max(np.abs(ds.L_mm - L_true)) < 1.0
