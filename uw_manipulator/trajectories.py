"""Desired joint trajectories θd(t), θ̇d(t), θ̈d(t), all analytic (rad, rad/s, rad/s², t in s)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class Trajectory:
    """Interface: :meth:`evaluate` returns ``(θd, θ̇d, θ̈d)``, each a length-2 array."""

    def evaluate(self, t: float):
        raise NotImplementedError

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evaluate at many times; each output has shape (len(t), 2)."""
        out = [self.evaluate(float(ti)) for ti in np.asarray(t, dtype=float)]
        return tuple(np.array([o[i] for o in out]).reshape(-1, 2) for i in range(3))


@dataclass(frozen=True)
class SinusoidTrajectory(Trajectory):
    """Per joint ``θd(t) = offset + Σ a·sin(ω t + φ)``.

    Parameters
    ----------
    terms : tuple of two tuples of (a rad, ω rad/s, φ rad)
        The sinusoids of joint 1 and joint 2.
    offset : tuple of float
        Constant part per joint, rad.
    """

    terms: tuple
    offset: tuple = (0.0, 0.0)

    def __post_init__(self):
        if len(self.terms) != 2 or len(self.offset) != 2:
            raise ValueError("SinusoidTrajectory needs terms and offset for exactly two joints")
        for joint in self.terms:
            for term in joint:
                if len(term) != 3 or not all(math.isfinite(float(v)) for v in term):
                    raise ValueError(f"sinusoid term {term!r} must be (amplitude, omega, phase)"
                                     " with finite values")

    def evaluate(self, t: float):
        pos = np.array(self.offset, dtype=float)
        vel = np.zeros(2)
        acc = np.zeros(2)
        for j, joint in enumerate(self.terms):
            for a, w, ph in joint:
                arg = w * t + ph
                sn = math.sin(arg)
                pos[j] += a * sn
                vel[j] += a * w * math.cos(arg)
                acc[j] -= a * w * w * sn
        return pos, vel, acc


HALF_PI = math.pi / 2.0

#: Section 4.1: θd1 = 2 sin 3t + 3 cos t, θd2 = −sin 2t − 2 cos t.
SECTION41 = SinusoidTrajectory(terms=(((2.0, 3.0, 0.0), (3.0, 1.0, HALF_PI)),
                                      ((-1.0, 2.0, 0.0), (-2.0, 1.0, HALF_PI))))
#: Section 4.2: θd1 = θd2 = 3 cos t + 2 sin 2t.
SECTION42 = SinusoidTrajectory(terms=(((3.0, 1.0, HALF_PI), (2.0, 2.0, 0.0)),
                                      ((3.0, 1.0, HALF_PI), (2.0, 2.0, 0.0))))
PRESETS = {"section41": SECTION41, "section42": SECTION42}


@dataclass(frozen=True)
class ConstantTrajectory(Trajectory):
    """Hold a fixed pose ``position`` (rad)."""

    position: tuple = (0.0, 0.0)

    def evaluate(self, t: float):
        return np.array(self.position, dtype=float), np.zeros(2), np.zeros(2)


@dataclass(frozen=True)
class QuinticTrajectory(Trajectory):
    """Smooth point-to-point move from ``start`` to ``goal`` (rad) between ``t_start`` and
    ``t_start + duration`` (s), zero velocity and acceleration at both ends."""

    start: tuple = (0.0, 0.0)
    goal: tuple = (0.0, 0.0)
    t_start: float = 0.0
    duration: float = 1.0

    def __post_init__(self):
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"QuinticTrajectory.duration must be > 0 s (got {self.duration!r})")

    def evaluate(self, t: float):
        q0 = np.array(self.start, dtype=float)
        dq = np.array(self.goal, dtype=float) - q0
        T = self.duration
        u = min(max((t - self.t_start) / T, 0.0), 1.0)
        s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
        inside = 0.0 < u < 1.0
        ds = 30.0 * u * u * (1.0 - u) ** 2 / T if inside else 0.0
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T) if inside else 0.0
        return q0 + s * dq, ds * dq, dds * dq
