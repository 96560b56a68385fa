"""The launch file's arguments reach the nodes they are for (needs launch and launch_ros)."""

import runpy
from pathlib import Path

import pytest
import yaml

pytest.importorskip("launch_ros", reason="launch and launch_ros are not installed (they come "
                                         "with ROS 2 Jazzy; run these with colcon test)")

LAUNCH_FILE = Path(__file__).resolve().parents[2] / "launch" / "uw_manipulator.launch.py"
PLAN = runpy.run_path(str(LAUNCH_FILE))["plan"]
DEFAULTS = {"controller": "fsmc", "params_file": "/somewhere/paper.yaml", "mode": "",
            "duration": "", "record": "false", "bag": "uw_bag", "namespace": "/"}


def plan(**args):
    return PLAN({**DEFAULTS, **args})


def section(files, node):
    return yaml.safe_load(Path(files[-1]).read_text())[f"/**/{node}"]["ros__parameters"]


def test_unknown_controller_is_a_clear_error():
    with pytest.raises(RuntimeError, match="controller:=pid is not one of smc, fsmc"):
        plan(controller="pid")


def test_duration_mode_and_bag_reach_their_nodes():
    nodes = plan(duration="2.0", mode="realtime", record="true", bag="/tmp/b")
    assert [n[0] for n in nodes] == ["recorder", "trajectory", "fsmc_controller", "plant"]
    plant_files = nodes[-1][3]
    assert plant_files[0] == DEFAULTS["params_file"]      # the overlay comes after it
    plant = section(plant_files, "plant")
    assert plant["duration"] == 2.0 and plant["mode"] == "realtime"
    assert set(plant["wait_for"]) == {"trajectory/ready", "fsmc_controller/ready",
                                      "recorder/ready"}
    assert section(nodes[0][3], "recorder")["bag"] == "/tmp/b"
    assert nodes[1][3] == [DEFAULTS["params_file"]]       # no overlay for the trajectory


def test_without_arguments_the_params_file_decides():
    nodes = plan()
    plant = section(nodes[-1][3], "plant")
    assert "duration" not in plant and "mode" not in plant
