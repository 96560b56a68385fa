"""Factories: the core objects (plant model, controller, trajectory) from validated parameters.

The parameters themselves (schema, YAML loading, validation) live in :mod:`uw_manipulator.schema`;
the names below that come from there are re-exported for scripts written against this module.
"""

from __future__ import annotations

import math

from uw_manipulator.controllers import (SMC, BoundaryLayerSMC, ComputedTorquePD, Controller,
                                        FSMC)
from uw_manipulator.fuzzy import FuzzySpec
from uw_manipulator.model import ArmModel
from uw_manipulator.params import ArmParams
from uw_manipulator.schema import (CONTROLLER_NODES, SCHEMAS, Param,  # noqa: F401
                                   ParameterError, load_yaml, node_params, schema)
from uw_manipulator.trajectories import (PRESETS, ConstantTrajectory, QuinticTrajectory,
                                         SinusoidTrajectory, Trajectory)


def _arm_from(values: dict, prefix: str = "") -> ArmParams:
    get = lambda n: values[prefix + n]  # noqa: E731
    return ArmParams(m1=get("m1"), m2=get("m2"), l1=get("l1"), l2=get("l2"),
                     diameter1=get("diameter1"), diameter2=get("diameter2"),
                     area1=get("area1") or None, area2=get("area2") or None, rho=get("rho"),
                     cd=get("cd"), cm=get("cm"), g=get("g"), drag=get("drag"),
                     added_mass=get("added_mass"), buoyancy=get("buoyancy"),
                     gravity=get("gravity"), current=tuple(get("current")))


def build_plant(values: dict) -> ArmModel:
    """The plant model from validated ``plant`` parameters."""
    dist = values["disturbance"]
    terms = [dist[i:i + 4] for i in range(0, len(dist), 4)]
    return ArmModel(_arm_from(values), disturbance=terms)


def initial_state(values: dict) -> list[float]:
    return list(values["initial_position"]) + list(values["initial_velocity"])


def build_trajectory(values: dict) -> Trajectory:
    """The trajectory from validated ``trajectory`` parameters."""
    preset = values["preset"]
    if preset in PRESETS:
        return PRESETS[preset]
    if preset == "constant":
        return ConstantTrajectory(tuple(values["hold_position"]))
    if preset == "quintic":
        return QuinticTrajectory(tuple(values["start"]), tuple(values["goal"]),
                                 values["t_start"], values["move_duration"])

    def triples(v):
        return tuple(tuple(v[i:i + 3]) for i in range(0, len(v), 3))
    return SinusoidTrajectory((triples(values["joint1_terms"]), triples(values["joint2_terms"])),
                              tuple(values["offset"]))


def _limit(values):
    return [v if v > 0 else math.inf for v in values["tau_max"]]


def build_controller(kind: str, values: dict) -> Controller:
    """A controller of ``kind`` (smc, fsmc, bsmc, ctpd) from its node's validated parameters."""
    nominal = _arm_from(values, "nominal.") if values["use_nominal_model"] else None
    common = dict(dt=values["dt"], nominal=nominal, tau_max=_limit(values))
    if kind == "ctpd":
        return ComputedTorquePD(kp=values["kp"], kv=values["kv"], **common)
    gains = dict(kp=values["kp"], ki=values["ki"], kd=values["kd"], epsilon=values["epsilon"])
    if kind == "smc":
        return SMC(**gains, **common)
    if kind == "bsmc":
        return BoundaryLayerSMC(boundary_layer=values["boundary_layer"], **gains, **common)
    if kind == "fsmc":
        spec = FuzzySpec.from_flat_table(values["fuzzy.rules"],
                                         universe_points=values["fuzzy.universe_points"],
                                         sigma_input=values["fuzzy.sigma_input"],
                                         sigma_output=values["fuzzy.sigma_output"])
        lookup = values["fuzzy.lookup_points"]
        if lookup and lookup < 3:
            raise ParameterError(f"parameter 'fuzzy.lookup_points' = {lookup} is not allowed: "
                                 "expected 0 or at least 3")
        return FSMC(s_scale=values["s_scale"], sdot_scale=values["sdot_scale"], fuzzy=spec,
                    lookup_points=lookup or None, **gains, **common)
    raise ParameterError(f"unknown controller {kind!r}; expected one of "
                         f"{', '.join(CONTROLLER_NODES)}")


def runtime_gains(kind: str, values: dict) -> dict:
    """The gains a running controller may change, from validated parameters."""
    gain_names = {"smc": ("kp", "ki", "kd", "epsilon"),
             "bsmc": ("kp", "ki", "kd", "epsilon", "boundary_layer"),
             "fsmc": ("kp", "ki", "kd", "epsilon", "s_scale", "sdot_scale"),
             "ctpd": ("kp", "kv")}[kind]
    out = {n: values[n] for n in gain_names}
    out["tau_max"] = _limit(values)
    return out
