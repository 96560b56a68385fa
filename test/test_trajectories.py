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


# The Python formulas the trajectories used before they evaluated through the compiled kernel,
# verbatim: the kernel must give the same bits (simulate's results and the graph's must not move).
def _python_sinusoid(traj, t):
    pos = np.array(traj.offset, dtype=float)
    vel = np.zeros(2)
    acc = np.zeros(2)
    for j, joint in enumerate(traj.terms):
        for a, w, ph in joint:
            arg = w * t + ph
            sn = math.sin(arg)
            pos[j] += a * sn
            vel[j] += a * w * math.cos(arg)
            acc[j] -= a * w * w * sn
    return pos, vel, acc


def _python_quintic(traj, t):
    q0 = np.array(traj.start, dtype=float)
    dq = np.array(traj.goal, dtype=float) - q0
    T = traj.duration
    u = min(max((t - traj.t_start) / T, 0.0), 1.0)
    s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
    inside = 0.0 < u < 1.0
    ds = 30.0 * u * u * (1.0 - u) ** 2 / T if inside else 0.0
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T) if inside else 0.0
    return q0 + s * dq, ds * dq, dds * dq


@pytest.mark.parametrize("traj, python", [(SECTION41, _python_sinusoid),
                                          (SECTION42, _python_sinusoid),
                                          (ALL[3], _python_sinusoid),
                                          (ALL[2], _python_quintic),
                                          (QuinticTrajectory((0.3, -1.2), (-1.3, 2.7), 0.0, 7.3),
                                           _python_quintic),
                                          (ALL[4], lambda tr, t: (np.array(tr.position),
                                                                  np.zeros(2), np.zeros(2)))])
def test_kernel_gives_the_python_formulas_bits(traj, python, rng):
    # Control instants of 1 ms and 0.1 ms runs, and random times (before, in and after moves).
    times = np.concatenate([np.arange(0, 100_000, 37) / 1e4, rng.uniform(-1.0, 12.0, 3000)])
    for t in times.tolist():
        for got, want in zip(traj.evaluate(t), python(traj, t)):
            assert got.tobytes() == want.tobytes(), (t, got, want)
