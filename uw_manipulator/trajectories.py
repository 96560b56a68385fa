"""Desired joint trajectories θd(t), θ̇d(t), θ̈d(t), all analytic (rad, rad/s, rad/s², t in s).

Each preset packs its parameters once (:meth:`Trajectory.kernel_args`) and evaluates through the
compiled :func:`uw_manipulator._kernels.trajectory_eval`, the same kernel the compiled closed loop
calls, so the trajectory node, :func:`~uw_manipulator.simulator.simulate` and studies agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class Trajectory:
    """Interface: :meth:`evaluate` returns ``(θd, θ̇d, θ̈d)``, each a length-2 array.

    A subclass either overrides :meth:`evaluate` or provides :meth:`kernel_args`, the
    ``(kind, packed parameters)`` of :func:`uw_manipulator._kernels.trajectory_eval`; only the
    latter can run in the compiled closed loop.
    """

    def kernel_args(self) -> tuple[int, np.ndarray]:
        raise NotImplementedError(f"{type(self).__name__} has no compiled form")

    def evaluate(self, t: float):
        from uw_manipulator import _kernels as K   # numba only once a trajectory is evaluated

        kind, packed = self.__dict__.get("_kernel") or self._pack()
        out = np.empty((3, 2))
        K.trajectory_eval(kind, packed, float(t), out)
        return out[0], out[1], out[2]

    def _pack(self):
        # Frozen dataclasses: cache the packed form beside the fields.
        args = self.kernel_args()
        object.__setattr__(self, "_kernel", args)
        return args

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

    def kernel_args(self):
        from uw_manipulator._kernels import TRAJ_SINUSOID

        packed = [*self.offset, len(self.terms[0]), len(self.terms[1])]
        for joint in self.terms:
            for term in joint:
                packed.extend(term)
        return TRAJ_SINUSOID, np.array(packed, dtype=float)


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

    def kernel_args(self):
        from uw_manipulator._kernels import TRAJ_CONSTANT

        return TRAJ_CONSTANT, np.array(self.position, dtype=float).reshape(2)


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

    def kernel_args(self):
        from uw_manipulator._kernels import TRAJ_QUINTIC

        return TRAJ_QUINTIC, np.array([*self.start, *self.goal, self.t_start, self.duration,
                                       3.0, 2.0], dtype=float)
