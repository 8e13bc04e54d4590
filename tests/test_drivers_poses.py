"""Pose planning: the simulated rig's planner and taught corners → plane region → IK, checked on the hidden truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers.config import PlaneConfig, RigConfig
from drivers.poses import plan_from_corners, plan_poses_for_config, split_counts
from drivers.sim_server import SimPhysics, SimulatedRigServer
from robocal.kinematics import fk_jacobian
from robocal.sim import ik_position_z, make_rig, seed_for


@pytest.fixture(scope="module")
def sim_config() -> RigConfig:
    return SimulatedRigServer(seed=21).build_config(Path("/nonexistent"))  # the config only, no ptys


def test_split_counts() -> None:
    assert split_counts(7, 3) == [3, 2, 2] and split_counts(3, 3) == [1, 1, 1] and sum(split_counts(100, 3)) == 100


def test_simulated_planning(sim_config: RigConfig) -> None:
    poses = plan_poses_for_config(sim_config, 31, seed=1)
    assert len(poses) == 31 and len({p.pose_id for p in poses}) == 31
    assert [p.pose_id for p in poses[:2]] == ["P1-001", "P1-002"] and poses[11].pose_id == "P2-001"
    labels = np.array([p.plane for p in poses])
    assert [int((labels == lab).sum()) for lab in ("P1", "P2", "P3")] == [11, 10, 10]
    truth = make_rig(21)
    q = np.array([p.q_deg for p in poses])
    L, D = truth.true_readings(q, labels)
    assert np.all((D > 0.5) & (D < 12.0)) and np.all((L > 0) & (L < 2500))
    phys = SimPhysics(truth, np.random.default_rng(0))
    assert [phys.contact(row)[0] for row in q] == list(labels)  # the simulator's dial touches the intended plane
    assert plan_poses_for_config(sim_config, 31, seed=1) == poses  # deterministic
    assert plan_poses_for_config(sim_config, 31, seed=2) != poses


def _teach_corners(truth, plane, patch: float = 250.0):  # type: ignore[no-untyped-def]
    """Three corner poses touching the plane mid-stroke on the real (true) robot, as a technician jogging it would."""
    n = plane.normal
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5]]) * patch
    z = np.tile(-n, (3, 1))
    tcp = plane.centre_mm + uv[:, :1] * e1 + uv[:, 1:] * e2 + 6.0 * z
    q, ok = ik_position_z(truth.true, tcp, z, np.full(3, 20.0), seed=seed_for(truth.true, plane))
    assert ok.all()
    return tuple(tuple(float(v) for v in row) for row in q)


@pytest.mark.parametrize("region", ["parallelogram", "triangle"])
def test_corner_planning_reaches_the_planes(sim_config: RigConfig, region: str) -> None:
    truth = make_rig(21)
    planes = tuple(
        PlaneConfig(label=p.label, corners=_teach_corners(truth, p), region=region) for p in truth.planes
    )
    cfg = replace(sim_config, planes=planes, simulation=None)
    poses = plan_poses_for_config(cfg, 30, seed=3)
    assert len(poses) == 30
    q = np.array([p.q_deg for p in poses])
    labels = np.array([p.plane for p in poses])
    L, D = truth.true_readings(q, labels)
    assert np.all((D > 0.5) & (D < 12.0))  # within the stroke on the true robot
    phys = SimPhysics(truth, np.random.default_rng(0))
    assert [phys.contact(row)[0] for row in q] == list(labels)
    for pl in planes:
        sel = labels == pl.label
        C = np.array(pl.corners)
        pc, zc, _, _ = fk_jacobian(truth.nominal, C)
        p, z, _, _ = fk_jacobian(truth.nominal, q[sel])
        # same tool axis as the corners, TCPs on the corners' plane and inside their region
        assert np.allclose(z, zc.mean(axis=0) / np.linalg.norm(zc.mean(axis=0)), atol=1e-5)
        nrm = np.cross(pc[1] - pc[0], pc[2] - pc[0])
        nrm /= np.linalg.norm(nrm)
        assert np.max(np.abs((p - pc[0]) @ nrm)) < 1e-3
        A = np.stack([pc[1] - pc[0], pc[2] - pc[0]], axis=1)
        uv = np.linalg.lstsq(A, (p - pc[0]).T, rcond=None)[0].T
        assert np.all(uv > -1e-6) and np.all(uv < 1 + 1e-6)
        if region == "triangle":
            assert np.all(uv.sum(axis=1) < 1 + 1e-6)
        # spread over the region, not clustered
        assert np.ptp(uv[:, 0]) > 0.4 and np.ptp(uv[:, 1]) > 0.4


def test_corner_planning_errors(sim_config: RigConfig) -> None:
    truth = make_rig(21)
    corners = _teach_corners(truth, truth.planes[0])
    line = (corners[0], corners[0], corners[1])
    with pytest.raises(ValueError, match=r"plane P1: the three taught corners are \(nearly\) collinear"):
        plan_from_corners(truth.nominal, PlaneConfig("P1", corners=line), 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"plane P1: no taught corners"):
        plan_from_corners(truth.nominal, PlaneConfig("P1"), 5, np.random.default_rng(0))
    cfg = replace(sim_config, planes=(PlaneConfig("P1", corners=corners), PlaneConfig("P2")), simulation=None)
    with pytest.raises(ValueError, match=r"plane\(s\) P2 have no taught corners"):
        plan_poses_for_config(cfg, 5)
    with pytest.raises(ValueError, match=r"--n must be a positive number of poses, got 0"):
        plan_poses_for_config(sim_config, 0)
    # cable range with a known anchor: an impossible range leaves no pose
    cable = replace(sim_config.cable, anchor_mm=tuple(truth.anchors["P1"]), limits_mm=(0.0, 10.0))
    cfg = replace(sim_config, cable=cable, planes=(PlaneConfig("P1", corners=corners),), simulation=None)
    with pytest.raises(ValueError, match=r"plane P1: found only 0 reachable poses of 5"):
        plan_poses_for_config(cfg, 5)
