"""robocal.sim's live-device physics: the arm's motion between poses and the readings' wander before they settle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robocal.sim import WANDER_L_MM, WANDER_PERIOD_S, motion_profile, settling_wander

Q0 = np.array([1.0, -50.0, 177.0, 0.0, 52.0, 20.0])
Q1 = np.array([11.0, -45.0, 170.0, 3.0, 60.0, -40.0])


def test_motion_profile_endpoints_and_shapes() -> None:
    assert np.array_equal(motion_profile(Q0, Q1, 0.0, 0.2), Q0)
    assert np.array_equal(motion_profile(Q0, Q1, -5.0, 0.2), Q0)  # before the move: still at the start
    assert np.allclose(motion_profile(Q0, Q1, 0.2, 0.2), Q1, rtol=0, atol=1e-12)
    assert np.allclose(motion_profile(Q0, Q1, 7.0, 0.2), Q1, rtol=0, atol=1e-12)  # stays at the target
    assert np.allclose(motion_profile(Q0, Q1, 0.1, 0.2), (Q0 + Q1) / 2, rtol=0, atol=1e-12)  # halfway at half time
    assert motion_profile(Q0, Q1, 0.05, 0.2).shape == (6,)
    assert motion_profile(Q0, Q1, np.linspace(0, 0.3, 7), 0.2).shape == (7, 6)


@pytest.mark.parametrize("move_time_s", [0.0, -1.0])
def test_motion_profile_without_move_time_is_at_the_target_at_once(move_time_s: float) -> None:
    q = motion_profile(Q0, Q1, np.array([-1.0, 0.0, 0.5]), move_time_s)
    assert np.allclose(q, Q1, rtol=0, atol=1e-12)


def test_motion_profile_is_monotone_and_starts_and_stops_at_rest() -> None:
    t = np.linspace(0.0, 0.2, 2001)
    q = motion_profile(Q0, Q1, t, 0.2)
    step = np.diff(q, axis=0) * np.sign(Q1 - Q0)  # per joint, towards the target
    assert np.all(step[:, Q1 != Q0] >= 0)
    assert np.all(np.abs(q - Q0) <= np.abs(Q1 - Q0) + 1e-12)  # no overshoot
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    speed, mean_speed = np.abs(v), np.abs(Q1 - Q0) / 0.2
    assert np.all(speed[0] < 0.01 * mean_speed) and np.all(speed[-1] < 0.01 * mean_speed)
    assert np.allclose(speed.max(axis=0), 1.5 * mean_speed, rtol=1e-3)  # the smoothstep's peak speed


@pytest.mark.parametrize("t_s", [-1e-9, -0.1, 0.3, 0.31, 10.0])
def test_settling_wander_is_zero_outside_its_window(t_s: float) -> None:
    assert settling_wander(t_s, 0.3, 1.0, np.array([0.7, -0.4]), True) == (0.0, 0.0)


def test_settling_wander_is_zero_without_a_wander_time() -> None:
    assert settling_wander(0.0, 0.0, math.pi / 2, np.array([1.0, 1.0]), True) == (0.0, 0.0)
    assert settling_wander(0.01, -1.0, math.pi / 2, np.array([1.0, 1.0]), True) == (0.0, 0.0)


def test_settling_wander_amplitudes_period_and_decay() -> None:
    dL, dD = settling_wander(0.0, 0.3, math.pi / 2, np.zeros(2), True)  # a crest at the start
    assert dL == pytest.approx(0.5) and dD == pytest.approx(0.2)
    dL, dD = settling_wander(0.0, 0.3, 0.0, np.array([0.5, -1.0]), True)  # the jitter alone at a zero crossing
    assert dL == pytest.approx(0.25) and dD == pytest.approx(-0.2)
    a, _ = settling_wander(0.01, 0.3, 0.3, np.zeros(2), True)
    b, _ = settling_wander(0.01 + WANDER_PERIOD_S, 0.3, 0.3, np.zeros(2), True)
    assert b / a == pytest.approx((1 - (0.01 + WANDER_PERIOD_S) / 0.3) / (1 - 0.01 / 0.3))  # one period on: decayed
    t = np.linspace(0.0, 0.3, 300, endpoint=False)
    rng = np.random.default_rng(1)
    dl = np.array([settling_wander(float(ti), 0.3, 2.0, rng.uniform(-1, 1, 2), True)[0] for ti in t])
    assert np.all(np.abs(dl) <= 2 * WANDER_L_MM * (1 - t / 0.3) + 1e-12)
    assert abs(settling_wander(0.3 - 1e-9, 0.3, 1.0, np.ones(2), True)[0]) < 1e-8  # fades out, no step at the end


def test_settling_wander_leaves_the_dial_alone_off_a_plane() -> None:
    jitter = np.array([0.3, 0.9])
    dL_on, dD_on = settling_wander(0.02, 0.3, 0.4, jitter, True)
    dL_off, dD_off = settling_wander(0.02, 0.3, 0.4, jitter, False)
    assert dD_off == 0.0 and dD_on != 0.0
    assert dL_off == dL_on != 0.0  # the cable wanders either way
