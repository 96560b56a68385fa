"""Mamdani fuzzy inference on (s, ṡ) for the FSMC switching term (MODEL.md, FSMC).

Membership functions are scikit-fuzzy's Gaussians (:func:`gaussmf`, the same formula as
``skfuzzy.gaussmf``, so that a node need not import scikit-fuzzy and SciPy); evaluation runs a
compiled copy of scikit-fuzzy's own pipeline, so :meth:`FuzzyEngine.evaluate` equals
``skfuzzy.control.ControlSystemSimulation`` on the same definition (see :meth:`to_skfuzzy`),
at a small fraction of the cost.  An optional bilinear lookup surface trades exactness for speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SET_NAMES = ("NB", "NS", "ZO", "PS", "PB")
#: σ such that neighbouring sets 0.5 apart cross at half height.
HALF_HEIGHT_SIGMA = 0.5 / (2.0 * math.sqrt(2.0 * math.log(2.0)))
#: Paper Table 1 ("NM" read as NS), indexed [s set][ṡ set] with sets ordered NB..PB.
PAPER_TABLE = (
    ("NB", "NB", "NB", "NS", "ZO"),   # s = NB
    ("NB", "NS", "NS", "ZO", "PS"),   # s = NS
    ("NB", "NS", "ZO", "PS", "PB"),   # s = ZO
    ("NS", "ZO", "PS", "PB", "PB"),   # s = PS
    ("ZO", "PS", "PB", "PB", "PB"),   # s = PB
)


def gaussmf(x, mean: float, sigma: float) -> np.ndarray:
    """Gaussian membership ``exp(-(x - mean)² / (2 σ²))``, written exactly as
    ``skfuzzy.gaussmf`` writes it (same operations, same bits; tested)."""
    return np.exp(-((x - mean) ** 2.) / (2 * sigma ** 2.))


@dataclass(frozen=True)
class FuzzySpec:
    """Definition of the fuzzy system.

    Parameters
    ----------
    universe_points : int
        Samples of the universe [−1, 1] shared by both inputs and the output.
    centers : tuple of float
        Centres of the five Gaussian sets NB..PB.
    sigma_input, sigma_output : float
        Widths of the input and output sets.
    table : tuple of tuple of str
        Output set per (s set, ṡ set), sets named NB, NS, ZO, PS, PB.
    """

    universe_points: int = 201
    centers: tuple = (-1.0, -0.5, 0.0, 0.5, 1.0)
    sigma_input: float = HALF_HEIGHT_SIGMA
    sigma_output: float = HALF_HEIGHT_SIGMA
    table: tuple = PAPER_TABLE

    def __post_init__(self):
        if not (isinstance(self.universe_points, int) and 3 <= self.universe_points <= 100001):
            raise ValueError("FuzzySpec.universe_points must be an integer in [3, 100001] "
                             f"(got {self.universe_points!r})")
        if len(self.centers) != len(SET_NAMES):
            raise ValueError(f"FuzzySpec.centers needs {len(SET_NAMES)} values")
        for name in ("sigma_input", "sigma_output"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FuzzySpec.{name} must be > 0 (got {v!r})")
        if len(self.table) != 5 or any(len(r) != 5 for r in self.table):
            raise ValueError("FuzzySpec.table must be 5×5")
        for row in self.table:
            for c in row:
                if c not in SET_NAMES:
                    raise ValueError(f"FuzzySpec.table entry {c!r} is not one of {SET_NAMES}")

    @classmethod
    def from_flat_table(cls, flat, **kw) -> "FuzzySpec":
        """Build from 25 set names row by row (s = NB first, ṡ = NB first)."""
        flat = list(flat)
        if len(flat) != 25:
            raise ValueError(f"fuzzy rule table needs 25 entries (got {len(flat)})")
        return cls(table=tuple(tuple(flat[5 * i:5 * i + 5]) for i in range(5)), **kw)


def monotone_runs(sets: np.ndarray) -> np.ndarray:
    """Index ranges ``[first, last]`` on which each row of ``sets`` is monotone (ties allowed),
    as an int64 array (rows, runs, 3) with ``(first, last, direction)``; rows with fewer runs are
    padded with empty ranges."""
    rows = []
    for f in np.asarray(sets, dtype=float):
        runs, start, direction = [], 0, 0
        for i in range(1, len(f)):
            step = int(np.sign(f[i] - f[i - 1]))
            if step and direction and step != direction:
                runs.append((start, i - 1, direction))
                start, direction = i - 1, step
            elif step:
                direction = direction or step
        runs.append((start, len(f) - 1, direction))
        rows.append(runs)
    width = max(len(r) for r in rows)
    out = np.zeros((len(rows), width, 3), dtype=np.int64)
    for k, runs in enumerate(rows):
        out[k, :len(runs)] = runs
    return out


class FuzzyEngine:
    """Fast exact evaluation of a :class:`FuzzySpec`.

    Parameters
    ----------
    spec : FuzzySpec, optional
        The fuzzy system; defaults to the paper's.
    lookup_points : int, optional
        If given, also precompute a lookup surface of that many points per axis
        for :meth:`evaluate_lookup`.
    """

    def __init__(self, spec: FuzzySpec | None = None, lookup_points: int | None = None):
        self.spec = spec if spec is not None else FuzzySpec()
        s = self.spec
        self.universe = np.linspace(-1.0, 1.0, s.universe_points)
        self.mf_input = np.array([gaussmf(self.universe, c, s.sigma_input)
                                  for c in s.centers])
        self.mf_output = np.array([gaussmf(self.universe, c, s.sigma_output)
                                   for c in s.centers])
        self.table = np.array([[SET_NAMES.index(c) for c in row] for row in s.table],
                              dtype=np.int64)
        # What the inference kernel would otherwise recompute on every call: the output sets'
        # slope on each segment (np.interp's own expression, so the same bits), the index
        # ranges on which each is monotone (a Gaussian has two), where cut crossings are found
        # by bisection, and the centroid's weight of each grid point.
        self.slopes = (np.diff(self.mf_output, axis=1) / np.diff(self.universe))
        self.runs = monotone_runs(self.mf_output)
        self.weights = self.centroid_weights(self.universe)
        self.grid = np.linspace(-1.0, 1.0, 2)
        self.surface = np.zeros((2, 2))
        if lookup_points:
            self.grid, self.surface = self.control_surface(lookup_points)

    @staticmethod
    def centroid_weights(u) -> np.ndarray:
        """Weights (2, len(u)) such that, for a membership ``y`` linear between the points
        ``u``, ``6 ∫ x y dx = W[0] · y`` and ``2 ∫ y dx = W[1] · y``.

        A piece from (x1, y1) to (x2, y2) has ``6 ∫ x y = Δx (x1 (2 y1 + y2) + x2 (y1 + 2 y2))``
        and ``2 ∫ y = Δx (y1 + y2)``; each point collects its share of its two pieces.
        """
        u = np.asarray(u, dtype=float)
        dx = np.diff(u)
        w = np.zeros((2, len(u)))
        w[0, :-1] += dx * (2.0 * u[:-1] + u[1:])
        w[0, 1:] += dx * (u[:-1] + 2.0 * u[1:])
        w[1, :-1] += dx
        w[1, 1:] += dx
        return w

    def evaluate(self, s_norm: float, sdot_norm: float) -> float:
        """Crisp output τ_f ∈ [−1, 1] for normalised inputs (clipped to [−1, 1])."""
        from uw_manipulator import _kernels as K    # numba only when inference runs

        return K.fuzzy_eval(*self.kernel_args()[:8], float(s_norm), float(sdot_norm))

    def evaluate_lookup(self, s_norm: float, sdot_norm: float) -> float:
        """Bilinear interpolation of the precomputed control surface."""
        if self.surface.shape[0] < 3:
            raise RuntimeError("FuzzyEngine was built without lookup_points")
        from uw_manipulator import _kernels as K

        return K.surface_eval(self.grid, self.surface, float(s_norm), float(sdot_norm))

    def control_surface(self, points: int = 101):
        """τ_f on a ``points`` × ``points`` grid over [−1, 1]² (axis 0: s, axis 1: ṡ)."""
        g = np.linspace(-1.0, 1.0, int(points))
        S = np.array([[self.evaluate(a, b) for b in g] for a in g])
        return g, S

    def kernel_args(self):
        """Arrays the compiled controller kernel needs (``U, MS, MD, MO, SL, RUNS, W,
        table, grid, S``; the first eight are :func:`~uw_manipulator._kernels.fuzzy_eval`'s)."""
        return (self.universe, self.mf_input, self.mf_input, self.mf_output, self.slopes,
                self.runs, self.weights, self.table, self.grid, self.surface)

    def to_skfuzzy(self):
        """The same system as a ``skfuzzy.control.ControlSystemSimulation`` (for checks)."""
        from skfuzzy import control as ctrl

        s_var = ctrl.Antecedent(self.universe, "s")
        d_var = ctrl.Antecedent(self.universe, "sdot")
        out = ctrl.Consequent(self.universe, "tau_f", defuzzify_method="centroid")
        for i, name in enumerate(SET_NAMES):
            s_var[name] = self.mf_input[i]
            d_var[name] = self.mf_input[i]
            out[name] = self.mf_output[i]
        rules = [ctrl.Rule(s_var[SET_NAMES[i]] & d_var[SET_NAMES[j]],
                           out[SET_NAMES[self.table[i, j]]])
                 for i in range(5) for j in range(5)]
        return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)
