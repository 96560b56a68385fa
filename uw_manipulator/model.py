"""The underwater two-link arm: M(θ) θ̈ + c(θ, θ̇) + G(θ) + τ_w(θ, θ̇) + τ_d(t) = τ.

A thin, array-friendly front end over the compiled kernels in :mod:`uw_manipulator._kernels`.
Angles in rad, rates in rad/s, torques in N·m, energy in J.
"""

from __future__ import annotations

import math

import numpy as np

from uw_manipulator import _kernels as K
from uw_manipulator.params import ArmParams

NO_DISTURBANCE = np.zeros((0, 4))


def disturbance_table(terms) -> np.ndarray:
    """Pack disturbance terms ``[(joint, amplitude N·m, omega rad/s, phase rad), ...]``.

    ``joint`` is 1 or 2; a constant torque is ``(joint, a, 0, pi/2)``.
    """
    rows = []
    for term in terms or ():
        joint, amp, omega, phase = (float(v) for v in term)
        if joint not in (1.0, 2.0) or not all(map(math.isfinite, (amp, omega, phase))):
            raise ValueError(f"disturbance term {term!r}: need (joint 1|2, amplitude, omega, "
                             "phase) with finite values")
        rows.append((joint - 1.0, amp, omega, phase))
    return np.array(rows, dtype=float).reshape(-1, 4)


class ArmModel:
    """Dynamics of the arm for given :class:`ArmParams`.

    Parameters
    ----------
    params : ArmParams
        Physical parameters and switches.
    disturbance : sequence, optional
        External disturbance torque terms, see :func:`disturbance_table`.
    """

    def __init__(self, params: ArmParams | None = None, disturbance=None):
        self.params = params if params is not None else ArmParams()
        self.P = self.params.packed()
        self.D = disturbance_table(disturbance)
        # Only lengths and added mass: inverse dynamics of this is exactly M2 θ̈ + c_a.
        self._P_added = np.zeros_like(self.P)
        self._P_added[[0, 1, 4, 5]] = self.P[[0, 1, 4, 5]]

    def mass_matrix(self, q) -> np.ndarray:
        """Total inertia M = M1 + M2 (kg·m²), 2×2, symmetric positive definite."""
        m11, m12, m22 = K.mass_terms(self.P, float(q[1]))
        return np.array([[m11, m12], [m12, m22]])

    def velocity_terms(self, q, dq) -> np.ndarray:
        """Coriolis and centripetal torques c = C(θ, θ̇) θ̇ (N·m)."""
        return np.array(K.velocity_terms(self.P, float(q[1]), float(dq[0]), float(dq[1])))

    def coriolis_matrix(self, q, dq) -> np.ndarray:
        """C(θ, θ̇) from the Christoffel symbols of M, so that Ṁ − 2C is skew-symmetric."""
        p = self.P
        l1, l2 = p[0], p[1]
        s2, c2 = math.sin(q[1]), math.cos(q[1])
        h = -2.0 * p[3] * l1 * l2 * s2 - p[5] * l1 * l2 * s2 * (2.0 * l1 * c2 + l2)  # ∂M11/∂θ2
        f = -p[3] * l1 * l2 * s2 - 0.5 * p[5] * l1 * l2 * l2 * s2                   # ∂M12/∂θ2
        d1, d2 = dq
        return np.array([[0.5 * h * d2, 0.5 * h * d1 + f * d2], [-0.5 * h * d1, 0.0]])

    def gravity(self, q) -> np.ndarray:
        """Net-weight torques G (N·m)."""
        return np.array(K.gravity_terms(self.P, float(q[0]), float(q[1])))

    def drag(self, q, dq) -> np.ndarray:
        """Morison drag torques τ_w (N·m), exact closed form."""
        return np.array(K.drag_terms(self.P, float(q[0]), float(q[1]),
                                     float(dq[0]), float(dq[1])))

    def disturbance(self, t: float) -> np.ndarray:
        """External disturbance torque τ_d(t) (N·m)."""
        return np.array(K.disturbance(self.D, float(t)))

    def forward_dynamics(self, q, dq, tau, t: float = 0.0) -> np.ndarray:
        """Joint accelerations θ̈ (rad/s²) under torque τ (N·m) at time t (s)."""
        return np.array(K.accel(self.P, self.D, float(t), float(q[0]), float(q[1]),
                                float(dq[0]), float(dq[1]), float(tau[0]), float(tau[1])))

    def inverse_dynamics(self, q, dq, ddq, t: float = 0.0) -> np.ndarray:
        """Torque τ (N·m) that produces θ̈ at (θ, θ̇), including τ_d(t)."""
        tau = np.array(K.inverse(self.P, float(q[0]), float(q[1]), float(dq[0]),
                                 float(dq[1]), float(ddq[0]), float(ddq[1])))
        return tau + self.disturbance(t)

    def potential_energy(self, q) -> float:
        """V = g (mn1 y1 + mn2 y2) with y the height of each mass (J)."""
        y1 = self.P[0] * math.sin(q[0])
        y2 = y1 + self.P[1] * math.sin(q[0] + q[1])
        return float(self.P[8] * y1 + self.P[9] * y2)

    def energy(self, q, dq) -> float:
        """Total mechanical energy ½ θ̇ᵀ M θ̇ + V, added mass included (J)."""
        dq = np.asarray(dq, dtype=float)
        return float(0.5 * dq @ self.mass_matrix(q) @ dq) + self.potential_energy(q)

    def added_mass_torque(self, q, dq, ddq) -> np.ndarray:
        """Hydrodynamic added-mass torque M2 θ̈ + c_a (N·m)."""
        return np.array(K.inverse(self._P_added, float(q[0]), float(q[1]), float(dq[0]),
                                  float(dq[1]), float(ddq[0]), float(ddq[1])))

    def torque_breakdown(self, q, dq, tau, t: float = 0.0, out=None) -> np.ndarray:
        """Drag τ_w, added-mass torque M2 θ̈ + c_a (θ̈ under τ at t) and net weight G, as
        ``[w1, w2, a1, a2, g1, g2]`` (N·m); written into ``out`` (6 floats) when given."""
        out = np.empty(6) if out is None else out
        K.torque_breakdown(self.P, self._P_added, self.D, float(t), float(q[0]), float(q[1]),
                           float(dq[0]), float(dq[1]), float(tau[0]), float(tau[1]), out)
        return out

