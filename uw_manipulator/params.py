"""Validated physical parameters of the two-link underwater arm (MODEL.md, Geometry)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np

PAPER_AREA = 19.64e-4  # m², Table 2 of the paper (D = 0.05 m gives 19.635 cm²)


def _check_positive(owner, name, value, allow_zero=False):
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be a finite number (got {value!r})")
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{owner}.{name} must be {bound} (got {value!r})")


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters and model switches of the arm.

    Parameters
    ----------
    m1, m2 : float
        Point masses at the link ends, kg.
    l1, l2 : float
        Link lengths, m.
    diameter1, diameter2 : float
        Link diameters, m (drag and added mass).
    area1, area2 : float or None
        Cross-sections for the displaced volume ``V_i = A_i l_i``, m²; ``None`` means π D²/4.
    rho : float
        Water density, kg/m³.
    cd, cm : float
        Drag and added-mass coefficients (dimensionless).
    g : float
        Gravitational acceleration, m/s².
    drag, added_mass, buoyancy, gravity : bool
        Switches for each term of the model.
    current : tuple of float
        Uniform water velocity (w_x, w_y) in the arm's plane, m/s.
    """

    m1: float = 1.5
    m2: float = 1.5
    l1: float = 0.4
    l2: float = 0.4
    diameter1: float = 0.05
    diameter2: float = 0.05
    area1: float | None = PAPER_AREA
    area2: float | None = PAPER_AREA
    rho: float = 1000.0
    cd: float = 1.0
    cm: float = 1.0
    g: float = 9.81
    drag: bool = True
    added_mass: bool = True
    buoyancy: bool = True
    gravity: bool = True
    current: tuple = (0.0, 0.0)

    def __post_init__(self):
        owner = "ArmParams"
        for name in ("m1", "m2", "l1", "l2", "diameter1", "diameter2"):
            _check_positive(owner, name, getattr(self, name))
        for name in ("rho", "cd", "cm", "g"):
            _check_positive(owner, name, getattr(self, name), allow_zero=True)
        for name in ("area1", "area2"):
            if getattr(self, name) is not None:
                _check_positive(owner, name, getattr(self, name))
        for name in ("drag", "added_mass", "buoyancy", "gravity"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{owner}.{name} must be true or false "
                                 f"(got {getattr(self, name)!r})")
        cur = tuple(self.current)
        if len(cur) != 2 or not all(isinstance(c, (int, float)) and math.isfinite(c)
                                    for c in cur):
            raise ValueError(f"{owner}.current must be two finite numbers in m/s "
                             f"(got {self.current!r})")
        object.__setattr__(self, "current", (float(cur[0]), float(cur[1])))

    def replace(self, **changes) -> "ArmParams":
        """Copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def area(self, i: int) -> float:
        """Cross-section of link ``i`` (1 or 2), m²."""
        a = self.area1 if i == 1 else self.area2
        d = self.diameter1 if i == 1 else self.diameter2
        return math.pi * d * d / 4.0 if a is None else a

    def net_mass(self, i: int) -> float:
        """Mass minus displaced water of link ``i`` when buoyancy is on, kg."""
        m = self.m1 if i == 1 else self.m2
        length = self.l1 if i == 1 else self.l2
        return m - self.rho * self.area(i) * length if self.buoyancy else m

    def packed(self) -> np.ndarray:
        """Coefficient vector used by the compiled kernels (layout in ``_kernels``)."""
        from uw_manipulator._kernels import N_PACKED    # numba only once a model is built

        p = np.zeros(N_PACKED)
        p[0], p[1], p[2], p[3] = self.l1, self.l2, self.m1, self.m2
        if self.added_mass:
            p[4] = self.cm * self.rho * math.pi * self.diameter1 ** 2 / 4.0
            p[5] = self.cm * self.rho * math.pi * self.diameter2 ** 2 / 4.0
        if self.drag:
            p[6] = 0.5 * self.rho * self.cd * self.diameter1
            p[7] = 0.5 * self.rho * self.cd * self.diameter2
        if self.gravity:
            p[8] = self.g * self.net_mass(1)
            p[9] = self.g * self.net_mass(2)
        p[10], p[11] = self.current
        return p

    @classmethod
    def from_dict(cls, values: dict, owner: str = "ArmParams") -> "ArmParams":
        """Build from a flat mapping, refusing unknown keys with a message naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{owner}: unknown parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
        return cls(**values)


def in_air(params: ArmParams) -> ArmParams:
    """The same arm with every water term switched off (rigid arm in air)."""
    return params.replace(drag=False, added_mass=False, buoyancy=False)


ARM_FIELDS = tuple(f.name for f in fields(ArmParams))
