"""Trajectories: analytic derivatives, the paper's presets, boundary conditions."""

import math

import numpy as np
import pytest

from uw_manipulator.trajectories import (SECTION41, SECTION42, ConstantTrajectory,
                                         QuinticTrajectory, SinusoidTrajectory)

ALL = [SECTION41, SECTION42, QuinticTrajectory((0.1, -0.2), (1.0, 0.5), 0.5, 2.0),
       SinusoidTrajectory((((0.5, 2.0, 0.3),), ((1.0, 0.7, -1.0), (0.2, 5.0, 0.0))), (0.1, -0.1)),
       ConstantTrajectory((0.3, -0.4))]


@pytest.mark.parametrize("traj", ALL)
def test_derivatives_match_finite_differences(traj):
    h = 1e-5
    for t in np.linspace(0.05, 9.5, 37):
        p0, v0, a0 = traj.evaluate(t)
        pp, vp, _ = traj.evaluate(t + h)
        pm, vm, _ = traj.evaluate(t - h)
        np.testing.assert_allclose(v0, (pp - pm) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(a0, (vp - vm) / (2 * h), atol=1e-5)


def test_paper_presets():
    for t in np.linspace(0, 10, 11):
        p, _, _ = SECTION41.evaluate(t)
        np.testing.assert_allclose(p, [2 * math.sin(3 * t) + 3 * math.cos(t),
                                       -math.sin(2 * t) - 2 * math.cos(t)], atol=1e-14)
        p, v, a = SECTION42.evaluate(t)
        ref = 3 * math.cos(t) + 2 * math.sin(2 * t)
        np.testing.assert_allclose(p, [ref, ref], atol=1e-14)
        np.testing.assert_allclose(v, [-3 * math.sin(t) + 4 * math.cos(2 * t)] * 2, atol=1e-14)
        np.testing.assert_allclose(a, [-3 * math.cos(t) - 8 * math.sin(2 * t)] * 2, atol=1e-13)


def test_quintic_boundaries():
    tr = QuinticTrajectory((0.1, -0.2), (1.0, 0.5), 0.5, 2.0)
    for t, pos in ((0.0, (0.1, -0.2)), (0.5, (0.1, -0.2)), (2.5, (1.0, 0.5)), (4.0, (1.0, 0.5))):
        p, v, a = tr.evaluate(t)
        np.testing.assert_allclose(p, pos, atol=1e-15)
        np.testing.assert_allclose(v, 0.0, atol=1e-15)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="duration"):
        QuinticTrajectory(duration=0.0)
