"""Sampled-data joint controllers sharing one interface (MODEL.md, Control law).

* :class:`SMC` — PID sliding surface, ``τ = τ_eq + ε ⊙ sgn(s)`` (the paper's SMC).
* :class:`BoundaryLayerSMC` — ``τ = τ_eq + ε ⊙ sat(s/φ)``.
* :class:`FSMC` — ``τ = τ_eq + ε ⊙ τ_f(s/S_s, ṡ/S_ṡ)`` with Mamdani inference (the paper's FSMC).
* :class:`ComputedTorquePD` — ``τ = M̂ (θ̈d + Kv ė + Kp e) + ĉ + Ĝ + τ̂_w``.

Every controller runs at a fixed period ``dt`` (s) and takes its equivalent control from a
*nominal model* (:class:`~uw_manipulator.params.ArmParams`, or ``None`` for no model term), which
is configured independently of the plant.  Torques in N·m, angles in rad.
"""

from __future__ import annotations

import math

import numpy as np

from uw_manipulator import _kernels as K
from uw_manipulator.fuzzy import FuzzyEngine, FuzzySpec
from uw_manipulator.params import ArmParams

INTERNAL_NAMES = ("s", "sdot", "tau_eq", "tau_sw", "tau_f")


# Gains that may be zero; every other gain must be strictly positive.
_MAY_BE_ZERO = {"ki"}

# Same dtypes and ranks as a real engine's arrays, for controllers without fuzzy inference.
_NO_FUZZY = (np.linspace(-1.0, 1.0, 3), np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 3)),
             np.zeros((5, 2)), np.zeros((5, 0, 3), dtype=np.int64),
             np.zeros((2, 3)), np.zeros((5, 5), dtype=np.int64),
             np.linspace(-1.0, 1.0, 2), np.zeros((2, 2)))


def _pair(name, value, allow_zero=False, allow_inf=False):
    """Validate a per-joint gain (a scalar applies to both joints)."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 2)
    if arr.size != 2:
        raise ValueError(f"{name} needs one value per joint, 2 in all (got {arr.tolist()})")
    for v in arr:
        if math.isnan(v) or (math.isinf(v) and not allow_inf) or v < 0 or (v == 0 and
                                                                           not allow_zero):
            need = ">= 0" if allow_zero else "> 0"
            raise ValueError(f"{name} values must be finite and {need} (got {arr.tolist()})")
    return arr


class Controller:
    """Common machinery: gains vector, memory, the compiled update.

    Parameters
    ----------
    dt : float
        Control period T_s, s.
    nominal : ArmParams or None
        Model used for the equivalent control; ``None`` drops the model term.
    tau_max : float or sequence
        Symmetric torque limit per joint, N·m (``inf`` for none).
    """

    name = "controller"
    mode = K.MODE_SIGN

    def __init__(self, dt: float, nominal: ArmParams | None = ArmParams(), tau_max=math.inf):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s (got {dt!r})")
        self.dt = float(dt)
        self.nominal = nominal
        self._Pn = nominal.packed() if nominal is not None else np.zeros(K.N_PACKED)
        self.G = np.zeros(K.N_GAINS)
        self.G[K.G_PHI:K.G_PHI + 2] = 1.0
        self.G[K.G_SS:K.G_SS + 2] = 1.0
        self.G[K.G_SD:K.G_SD + 2] = 1.0
        self.set_gains(tau_max=tau_max)
        self._fuzzy_args = _NO_FUZZY
        self._use_surface = False
        self.mem = np.zeros(K.N_MEM)
        self.out = np.zeros(K.N_OUT)

    _GAIN_SLOTS = {"kp": K.G_KP, "ki": K.G_KI, "kd": K.G_KD, "epsilon": K.G_EPS,
                   "boundary_layer": K.G_PHI, "s_scale": K.G_SS, "sdot_scale": K.G_SD}

    def set_gains(self, **gains):
        """Change gains (per-joint pairs) between updates; safe at any time."""
        for key, value in gains.items():
            if key == "tau_max":
                arr = _pair("tau_max", value, allow_inf=True)
                self.G[K.G_TMAX:K.G_TMAX + 2] = arr
                continue
            if key not in self._GAIN_SLOTS:
                raise ValueError(f"{type(self).__name__} has no gain {key!r}")
            slot = self._GAIN_SLOTS[key]
            self.G[slot:slot + 2] = _pair(key, value, allow_zero=key in _MAY_BE_ZERO)

    #: The gains this controller uses (the others stay unused in the gain vector).
    GAIN_NAMES = ("kp", "ki", "kd", "epsilon")

    def gains(self) -> dict:
        """Current gains as per-joint lists (those this controller uses, and the limit)."""
        out = {k: self.G[self._GAIN_SLOTS[k]:self._GAIN_SLOTS[k] + 2].tolist()
               for k in self.GAIN_NAMES}
        out["tau_max"] = self.G[K.G_TMAX:K.G_TMAX + 2].tolist()
        return out

    def reset(self):
        """Forget ∫e and the previous s (start of a new run)."""
        self.mem[:] = 0.0

    def warm_up(self):
        """Compile the kernels now (seconds on a fresh install) instead of at the first sample;
        leaves the controller reset."""
        z = np.zeros(2)
        self.compute(z, z, z, z, z)
        self.reset()

    def kernel_args(self) -> tuple:
        """The arguments of :func:`~uw_manipulator._kernels.control_step` that precede the
        sample and follow ``mem``: ``(mode, Pn, use_model, G, dt), (U, MS, MD, MO, table, grid,
        S, use_surface)``, as :meth:`compute` passes them (for the compiled closed loop)."""
        return ((self.mode, self._Pn, self.nominal is not None, self.G, self.dt),
                (*self._fuzzy_args, self._use_surface))

    def compute(self, q, dq, qd, dqd, ddqd) -> np.ndarray:
        """One control update at the current sample; returns τ (N·m), a length-2 view.

        The internals of this update are in :attr:`internals` afterwards.
        """
        K.control_step(self.mode, self._Pn, self.nominal is not None, self.G, self.dt,
                       self.mem, q, dq, qd, dqd, ddqd, *self._fuzzy_args, self._use_surface,
                       self.out)
        return self.out[10:12]

    @property
    def internals(self) -> dict:
        """s, ṡ, τ_eq, τ_sw, τ_f of the last update (each length 2)."""
        return {n: self.out[2 * i:2 * i + 2].copy() for i, n in enumerate(INTERNAL_NAMES)}


class SMC(Controller):
    """The paper's PID-surface sliding mode controller with sign switching.

    Parameters
    ----------
    kp, ki, kd : sequence of 2 float
        Surface gains (paper: 50, 20, 5), 1/s units as in s = kp e + ki ∫e + kd ė.
    epsilon : sequence of 2 float
        Switching gains ε_sw, N·m (paper: 3500, 2500).
    """

    name = "smc"
    mode = K.MODE_SIGN

    def __init__(self, dt=1e-3, kp=(50.0, 50.0), ki=(20.0, 20.0), kd=(5.0, 5.0),
                 epsilon=(3500.0, 2500.0), nominal=ArmParams(), tau_max=math.inf):
        super().__init__(dt, nominal, tau_max)
        self.set_gains(kp=kp, ki=ki, kd=kd, epsilon=epsilon)


class BoundaryLayerSMC(SMC):
    """SMC with ``sat(s/φ)`` in place of ``sgn(s)``; ``boundary_layer`` φ per joint."""

    name = "bsmc"
    mode = K.MODE_SAT
    GAIN_NAMES = ("kp", "ki", "kd", "epsilon", "boundary_layer")

    def __init__(self, dt=1e-3, kp=(50.0, 50.0), ki=(20.0, 20.0), kd=(5.0, 5.0),
                 epsilon=(3500.0, 2500.0), boundary_layer=(200.0, 200.0), nominal=ArmParams(),
                 tau_max=math.inf):
        super().__init__(dt, kp, ki, kd, epsilon, nominal, tau_max)
        self.set_gains(boundary_layer=boundary_layer)


class FSMC(Controller):
    """The paper's fuzzy-logic sliding mode controller.

    Parameters
    ----------
    epsilon : sequence of 2 float
        Output gains ε_f, N·m (paper: 1000, 750).
    s_scale, sdot_scale : sequence of 2 float
        Normalisation S_s and S_ṡ of the fuzzy inputs (MODEL.md: 30 and 1e5).
    fuzzy : FuzzySpec, optional
        Membership functions and rule table.
    lookup_points : int or None
        Use a precomputed bilinear lookup surface of this size instead of exact inference.
    """

    name = "fsmc"
    mode = K.MODE_FUZZY
    GAIN_NAMES = ("kp", "ki", "kd", "epsilon", "s_scale", "sdot_scale")

    def __init__(self, dt=1e-3, kp=(50.0, 50.0), ki=(20.0, 20.0), kd=(5.0, 5.0),
                 epsilon=(1000.0, 750.0), s_scale=(30.0, 30.0), sdot_scale=(1e5, 1e5),
                 nominal=ArmParams(), tau_max=math.inf, fuzzy: FuzzySpec | None = None,
                 lookup_points: int | None = None):
        super().__init__(dt, nominal, tau_max)
        self.set_gains(kp=kp, ki=ki, kd=kd, epsilon=epsilon, s_scale=s_scale,
                       sdot_scale=sdot_scale)
        self._engine = FuzzyEngine(fuzzy, lookup_points=lookup_points)
        self._fuzzy_args = self._engine.kernel_args()
        self._use_surface = bool(lookup_points)

    @property
    def engine(self) -> FuzzyEngine:
        return self._engine


class ComputedTorquePD(Controller):
    """Computed-torque PD on the nominal model; ``kp`` (1/s²) and ``kv`` (1/s) per joint."""

    name = "ctpd"
    mode = K.MODE_CTPD

    def __init__(self, dt=1e-3, kp=(100.0, 100.0), kv=(20.0, 20.0), nominal=ArmParams(),
                 tau_max=math.inf):
        super().__init__(dt, nominal, tau_max)
        # The kernel reads Kv from the kd slot.
        self.set_gains(kp=kp, kd=kv)

    def gains(self) -> dict:
        return {"kp": self.G[K.G_KP:K.G_KP + 2].tolist(), "kv": self.G[K.G_KD:K.G_KD + 2].tolist(),
                "tau_max": self.G[K.G_TMAX:K.G_TMAX + 2].tolist()}

    def set_gains(self, **gains):
        if "kv" in gains:
            gains["kd"] = gains.pop("kv")
        super().set_gains(**gains)


CONTROLLERS = {c.name: c for c in (SMC, BoundaryLayerSMC, FSMC, ComputedTorquePD)}
