"""Offline closed-loop simulation with a fixed control period and zero-order hold.

Time is kept in integer nanoseconds (``t_k = k·dt_ns``, :mod:`uw_manipulator.simtime`), so that
the ROS graph (whose stamps are integer nanoseconds) and this simulator evaluate the trajectory
and controller at exactly the same floating-point times.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from uw_manipulator import _kernels as K
from uw_manipulator.controllers import INTERNAL_NAMES, Controller
from uw_manipulator.model import ArmModel
from uw_manipulator.simtime import ns_to_s, period_ns, stamp_ns, steps_for  # noqa: F401
from uw_manipulator.trajectories import Trajectory

MAX_SUBSTEP = 0.25e-3  # s, default upper bound on the RK4 step
#: Control periods per call of the compiled loop (about 0.1-0.3 s of it here): a long
#: ``simulate_compiled`` stops at Ctrl-C after the current piece, not at its end.
CHUNK_STEPS = 20_000


def default_substeps(dt: float, max_substep: float = MAX_SUBSTEP) -> int:
    """Smallest number of RK4 substeps per control period with substep ≤ ``max_substep``."""
    return max(1, math.ceil(dt / max_substep - 1e-9))


class PlantStepper:
    """The plant's integrator: state, integer time, one control period per :meth:`step`.

    Parameters
    ----------
    model : ArmModel
        The plant.
    dt : float
        Control period, s.
    substeps : int, optional
        RK4 substeps per period; default keeps the substep ≤ 0.25 ms.
    x0 : sequence of 4 float
        Initial ``[θ1, θ2, θ̇1, θ̇2]`` (rad, rad/s).
    """

    def __init__(self, model: ArmModel, dt: float, substeps: int | None = None,
                 x0=(0.0, 0.0, 0.0, 0.0)):
        self.model = model
        self.dt_ns = period_ns(dt)
        self.dt = ns_to_s(self.dt_ns)
        self.substeps = int(substeps) if substeps else default_substeps(self.dt)
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1 (got {substeps!r})")
        self.x = np.array(x0, dtype=float).reshape(4)
        if not np.all(np.isfinite(self.x)):
            raise ValueError(f"initial state must be finite (got {self.x.tolist()})")
        self.k = 0

    @property
    def t_ns(self) -> int:
        return self.k * self.dt_ns

    @property
    def t(self) -> float:
        return ns_to_s(self.t_ns)

    def warm_up(self) -> None:
        """Compile the integrator now, on a throwaway copy of the state."""
        PlantStepper(self.model, self.dt, self.substeps, self.x).step((0.0, 0.0))

    def step(self, tau) -> None:
        """Integrate from t_k to t_{k+1} under the constant torque ``tau`` (N·m)."""
        K.integrate(self.model.P, self.model.D, self.x, float(tau[0]), float(tau[1]),
                    self.t, self.dt / self.substeps, self.substeps)
        self.k += 1


COLUMNS = ("t", "theta1", "theta2", "omega1", "omega2", "theta_d1", "theta_d2",
           "omega_d1", "omega_d2", "alpha_d1", "alpha_d2", "tau1", "tau2")
INTERNAL_COLUMNS = tuple(f"{n}{j}" for n in INTERNAL_NAMES for j in (1, 2))


@dataclass
class SimResult:
    """A run sampled at the control instants t_k (one row per control update).

    Attributes
    ----------
    t : (N,) s
    q, dq : (N, 2) measured θ (rad), θ̇ (rad/s) at t_k
    qd, dqd, ddqd : (N, 2) reference at t_k
    tau : (N, 2) torque applied over [t_k, t_{k+1}), N·m
    internals : dict of (N, 2)
        Controller internals ``s, sdot, tau_eq, tau_sw, tau_f`` (NaN where unknown).
    meta : dict
        Free-form description (controller, dt, source, ...).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    ddqd: np.ndarray
    tau: np.ndarray
    internals: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        """Tracking error e = θd − θ, rad."""
        return self.qd - self.q

    def columns(self) -> dict:
        """Flat name → 1-D array mapping (CSV/NPZ columns)."""
        cols = {"t": self.t}
        for base, arr in (("theta", self.q), ("omega", self.dq), ("theta_d", self.qd),
                          ("omega_d", self.dqd), ("alpha_d", self.ddqd), ("tau", self.tau)):
            cols[f"{base}1"] = arr[:, 0]
            cols[f"{base}2"] = arr[:, 1]
        for name, arr in self.internals.items():
            cols[f"{name}1"] = arr[:, 0]
            cols[f"{name}2"] = arr[:, 1]
        return cols

    @classmethod
    def from_columns(cls, cols: dict, meta=None) -> "SimResult":
        def pair(base):
            return np.column_stack([np.asarray(cols[f"{base}1"], float),
                                    np.asarray(cols[f"{base}2"], float)])
        internals = {n: pair(n) for n in INTERNAL_NAMES if f"{n}1" in cols}
        return cls(t=np.asarray(cols["t"], float), q=pair("theta"), dq=pair("omega"),
                   qd=pair("theta_d"), dqd=pair("omega_d"), ddqd=pair("alpha_d"),
                   tau=pair("tau"), internals=internals, meta=dict(meta or {}))

    @staticmethod
    def check_path(path) -> None:
        """Raise ValueError unless :meth:`save` can write ``path`` (by its extension)."""
        if not str(path).endswith((".csv", ".npz")):
            raise ValueError(f"output file must end in .csv or .npz (got {str(path)!r})")

    def save(self, path) -> None:
        """Write ``.csv`` (repr floats: read back bit-exact) or ``.npz``, by extension."""
        self.check_path(path)
        path = str(path)
        cols = self.columns()
        if path.endswith(".npz"):
            np.savez(path, **cols)
        elif path.endswith(".csv"):
            names = list(cols)
            with open(path, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(names)
                for row in zip(*(cols[n].tolist() for n in names)):
                    w.writerow([repr(v) for v in row])

    @classmethod
    def load(cls, path) -> "SimResult":
        """Read a file written by :meth:`save`."""
        path = str(path)
        if path.endswith(".npz"):
            with np.load(path) as z:
                return cls.from_columns({k: z[k] for k in z.files})
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        names = rows[0]
        data = np.array([[float(v) for v in r] for r in rows[1:]]).reshape(-1, len(names))
        return cls.from_columns({n: data[:, i] for i, n in enumerate(names)})


def simulate(plant: ArmModel, controller: Controller, trajectory: Trajectory,
             dt: float = 1e-3, duration: float = 10.0, substeps: int | None = None,
             x0=(0.0, 0.0, 0.0, 0.0), progress=None) -> SimResult:
    """Closed loop: sample, control, hold τ for one period, integrate; repeat.

    Parameters
    ----------
    plant : ArmModel
        The simulated arm.
    controller : Controller
        Any controller of :mod:`uw_manipulator.controllers`; reset at the start.  Its ``dt`` must
        equal the plant's.
    trajectory : Trajectory
        Desired motion.
    dt : float
        Control period T_s, s.
    duration : float
        Simulated time, s; ``round(duration / dt)`` control updates are made.
    substeps : int, optional
        RK4 substeps per period (default: substep ≤ 0.25 ms).
    x0 : sequence of 4 float
        Initial state ``[θ1, θ2, θ̇1, θ̇2]``.
    progress : callable, optional
        Called as ``progress(k, n)`` every 1000 steps.
    """
    stepper = PlantStepper(plant, dt, substeps, x0)
    if period_ns(controller.dt) != stepper.dt_ns:
        raise ValueError(f"controller dt {controller.dt} s differs from plant dt {dt} s")
    n = steps_for(duration, stepper.dt)
    t = np.empty(n)
    X = np.empty((n, 4))
    R = np.empty((n, 6))
    OUT = np.empty((n, K.N_OUT))
    controller.reset()
    for k in range(n):
        tk = stepper.t
        qd, dqd, ddqd = trajectory.evaluate(tk)
        x = stepper.x
        t[k] = tk
        X[k] = x
        R[k, 0:2] = qd
        R[k, 2:4] = dqd
        R[k, 4:6] = ddqd
        tau = controller.compute(x[0:2], x[2:4], qd, dqd, ddqd)
        OUT[k] = controller.out
        stepper.step(tau)
        if progress is not None and k % 1000 == 0:
            progress(k, n)
    return _result(t, X, R, OUT, controller, stepper, "simulate")


def _result(t, X, R, OUT, controller, stepper, source, **meta) -> SimResult:
    internals = {name: OUT[:, 2 * i:2 * i + 2] for i, name in enumerate(INTERNAL_NAMES)}
    return SimResult(t=t, q=X[:, 0:2], dq=X[:, 2:4], qd=R[:, 0:2], dqd=R[:, 2:4],
                     ddqd=R[:, 4:6], tau=OUT[:, 10:12], internals=internals,
                     meta={"controller": controller.name, "dt": stepper.dt,
                           "substeps": stepper.substeps, "duration": len(t) * stepper.dt,
                           "source": source, **meta})


def simulate_compiled(plant: ArmModel, controller: Controller, trajectory: Trajectory,
                      dt: float = 1e-3, duration: float = 10.0, substeps: int | None = None,
                      x0=(0.0, 0.0, 0.0, 0.0), max_rate: float | None = None) -> SimResult:
    """:func:`simulate` as one compiled loop (:func:`uw_manipulator._kernels.closed_loop`).

    The same kernels are called in the same order at the same times, so the result equals
    :func:`simulate`'s to the last bit (tested on every controller and trajectory preset); it
    runs about ten times faster.  Parameters as :func:`simulate`, plus:

    max_rate : float, optional
        Divergence guard, rad/s: stop after the first step whose state is not finite or has
        |θ̇| above this.  The result then holds the rows up to that step and
        ``meta["diverged"]`` is True.  ``None`` (default) never stops early.
    """
    stepper = PlantStepper(plant, dt, substeps, x0)
    if period_ns(controller.dt) != stepper.dt_ns:
        raise ValueError(f"controller dt {controller.dt} s differs from plant dt {dt} s")
    kind, packed = trajectory.kernel_args()
    head, fuzzy = controller.kernel_args()
    n = steps_for(duration, stepper.dt)
    t, X, R, OUT = np.empty(n), np.empty((n, 4)), np.empty((n, 6)), np.empty((n, K.N_OUT))
    controller.reset()
    guard = -1.0 if max_rate is None else float(max_rate)
    rows = 0
    diverged = False
    # In pieces of CHUNK_STEPS: Python handles a signal (Ctrl-C) only between two calls.
    while rows < n and not diverged:
        end = min(n, rows + CHUNK_STEPS)
        done = K.closed_loop(plant.P, plant.D, stepper.x, stepper.dt_ns, stepper.substeps, kind,
                             packed, *head, controller.mem, *fuzzy, guard, rows, t[rows:end],
                             X[rows:end], R[rows:end], OUT[rows:end])
        diverged = done < 0                         # max_rate stopped it (negated count)
        rows += abs(done)
    stepper.k = rows
    return _result(t[:rows], X[:rows], R[:rows], OUT[:rows], controller, stepper,
                   "simulate_compiled", diverged=diverged)


