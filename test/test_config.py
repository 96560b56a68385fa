"""Parameter schema, the paper preset, and validation messages."""

import math

import pytest

from uw_manipulator import config
from conftest import REPO

PAPER = str(REPO / "config" / "paper.yaml")


def test_paper_yaml_matches_model_md():
    files = config.load_yaml([PAPER])
    plant = config.node_params(files, "plant")
    assert plant["dt"] == 1e-3 and plant["duration"] == 10.0
    assert (plant["m1"], plant["l1"], plant["area1"], plant["rho"]) == (1.5, 0.4, 19.64e-4, 1000)
    model = config.build_plant(plant)
    assert model.params.net_mass(1) == pytest.approx(0.7144)
    smc = config.node_params(files, "smc_controller")
    fsmc = config.node_params(files, "fsmc_controller")
    assert smc["epsilon"] == [3500.0, 2500.0] and fsmc["epsilon"] == [1000.0, 750.0]
    assert fsmc["s_scale"] == [30.0, 30.0] and fsmc["sdot_scale"] == [1e5, 1e5]
    assert (fsmc["kp"], fsmc["ki"], fsmc["kd"]) == ([50.0] * 2, [20.0] * 2, [5.0] * 2)
    c = config.build_controller("fsmc", fsmc)
    assert c.dt == 1e-3 and c.nominal == model.params


def test_overlays_apply_in_order():
    root = REPO / "config"
    files = config.load_yaml([PAPER, root / "fast.yaml", root / "section41.yaml",
                              root / "plant_no_water.yaml"])
    plant = config.node_params(files, "plant")
    assert plant["dt"] == 1e-4 and not plant["drag"] and not plant["buoyancy"]
    ctpd = config.node_params(files, "ctpd_controller")
    nominal = config.build_controller("ctpd", ctpd).nominal
    assert not (nominal.drag or nominal.added_mass or nominal.buoyancy)
    assert config.node_params(files, "trajectory")["preset"] == "section41"


@pytest.mark.parametrize("node,name,value,words", [
    ("plant", "dt", -1.0, "(0, 1]"),
    ("plant", "m1", 0.0, "(0, 10000]"),
    ("plant", "mode", "fast", "'lockstep', 'realtime'"),
    ("plant", "disturbance", [1.0, 2.0, 3.0], "multiple of 4"),
    ("fsmc_controller", "kp", [50.0], "exactly 2"),
    ("fsmc_controller", "sdot_scale", [1e5, math.nan], "(0, 1e+15]"),
    ("smc_controller", "epsilon", "big", "exactly 2"),
    ("fsmc_controller", "fuzzy.rules", ["XX"] * 25, "one of"),
])
def test_bad_values_name_parameter_value_and_range(node, name, value, words):
    with pytest.raises(config.ParameterError) as err:
        config.node_params({node: {name: value}}, node)
    msg = str(err.value)
    assert f"'{name}'" in msg and repr(value) in msg and words in msg


def test_unknown_parameter_refused():
    with pytest.raises(config.ParameterError, match="not a parameter of plant"):
        config.node_params({"plant": {"mass1": 2.0}}, "plant")


def test_every_parameter_is_described():
    for node, params in config.SCHEMAS.items():
        for p in params:
            assert p.description, (node, p.name)
            assert p.check(p.default) == p.default or p.kind.endswith("array")
