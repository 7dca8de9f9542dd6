"""RobotStateSource's wrist alignment: the measured wrist moved to the tip sample's time (docs/live.md).

The rule (class docstring): interpolate between the two samples that bracket ``t_align_s``, extrapolate past
the newest along the two newest samples' velocity for at most ``max_extrapolation_s``, the oldest before the
oldest kept; NaN ``t_align_s``, one sample or ``max_extrapolation_s=0``: the measured wrist as it is.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.robot import SimulatedWristRobot
from trocar.system import RobotReadRequest, RobotStateSource

P0 = np.array([0.1, 0.0, 0.05])
V = np.array([0.02, -0.01, 0.005])  # m/s


class _Clock:
    def __init__(self):
        self.t = 10.0

    def __call__(self):
        return self.t


@pytest.fixture
def robot():
    clock = _Clock()
    r = SimulatedWristRobot(P0, clock=clock, sleep=lambda s: None)
    r.clock = clock
    yield r
    r.close()


def _feed(src, times):
    """Feed RobotStateSource samples directly (its history), as a robot at P0 + V t would give them."""
    for t in times:
        src._remember(t, P0 + V * t)
    src._last = src._last.__class__(
        P0 + V * times[-1],
        times[-1],
        (times[-1],),
        src._last.operating_state,
        src._last.q_joints,
        src._last.t_joints_s,
        P0 + V * times[-1],
        0.0,
    )


def test_interpolates_extrapolates_and_limits(robot):
    src = RobotStateSource(robot, lambda t: t - 10.0, max_extrapolation_s=0.010)
    _feed(src, [0.000, 0.004, 0.008])
    p, span = src._aligned(0.006)  # between the last two: interpolated back
    np.testing.assert_allclose(p, P0 + V * 0.006, atol=1e-15)
    assert span == pytest.approx(-0.002)
    p, span = src._aligned(0.013)  # 5 ms past the newest: extrapolated along the velocity
    np.testing.assert_allclose(p, P0 + V * 0.013, atol=1e-15)
    assert span == pytest.approx(0.005)
    p, span = src._aligned(0.050)  # beyond the limit: held at newest + 10 ms
    np.testing.assert_allclose(p, P0 + V * 0.018, atol=1e-15)
    assert span == pytest.approx(0.010)
    p, _ = src._aligned(-1.0)  # before the oldest kept: the oldest
    np.testing.assert_allclose(p, P0, atol=1e-15)
    p, span = src._aligned(math.nan)
    np.testing.assert_allclose(p, P0 + V * 0.008) and span == 0.0


def test_step_outputs_the_aligned_wrist_and_keeps_the_measured_one(robot):
    src = RobotStateSource(robot, lambda t: t - 10.0)  # the robot's one sample: P0 at t = 0
    first = src.step(0.0, RobotReadRequest(0.0, 0.003))  # one sample: nothing to align with
    assert first.wrist_alignment_s == 0.0 and np.array_equal(first.p_wrist_aligned_world, first.p_wrist_world)
    _feed(src, [0.001, 0.002])  # two later samples of the wrist moving at V
    out = src.step(0.01, RobotReadRequest(0.01, 0.004))
    assert out.wrist_alignment_s == pytest.approx(0.002)
    np.testing.assert_allclose(out.p_wrist_aligned_world, P0 + V * 0.004, atol=1e-15)
    np.testing.assert_allclose(out.p_wrist_world, P0, atol=1e-15)  # the measured wrist (the safety monitor's)
    nan = src.step(0.02, RobotReadRequest(0.02, math.nan))
    assert nan.wrist_alignment_s == 0.0 and np.array_equal(nan.p_wrist_aligned_world, nan.p_wrist_world)
    off = RobotStateSource(robot, lambda t: t - 10.0, max_extrapolation_s=0.0)
    _feed(off, [0.001, 0.002])
    o = off.step(0.01, RobotReadRequest(0.01, 0.004))
    assert o.wrist_alignment_s == 0.0 and np.array_equal(o.p_wrist_aligned_world, o.p_wrist_world)


def test_history_is_bounded_and_reset_forgets(robot):
    src = RobotStateSource(robot, lambda t: t - 10.0, history=3)
    _feed(src, [0.0, 0.001, 0.002, 0.003, 0.003])  # the repeated stamp is not a new sample
    assert src._times == [0.001, 0.002, 0.003]
    src.reset()
    assert src._times == [] and src._points == []


def test_alignment_parameters_validated(robot):
    with pytest.raises(ValidationError, match="max_extrapolation_s"):
        RobotStateSource(robot, lambda t: t, max_extrapolation_s=-0.001)
    with pytest.raises(ValidationError, match="history"):
        RobotStateSource(robot, lambda t: t, history=1)
