"""The launch file's arguments reach the nodes they are for, and it claims its domain.

These call the launch file's own functions (``plan``, ``claim_domain``), which use none of
launch's machinery: where launch and launch_ros are installed (a Jazzy install, ``colcon
test``) the file is loaded with them; where they are not (PyPI has neither), with stand-ins
for the names it imports, put in ``sys.modules`` only while the file is loaded.  (Run only
through the stand-ins, an assertion here had gone stale unnoticed.)
"""

import contextlib
import runpy
import sys
import types
from pathlib import Path

import pytest
import yaml

LAUNCH_FILE = Path(__file__).resolve().parents[2] / "launch" / "uw_manipulator.launch.py"
#: What the launch file imports from launch, launch_ros and ament_index_python.
IMPORTED = {"launch": ["LaunchDescription"],
            "launch.actions": ["DeclareLaunchArgument", "OpaqueFunction"],
            "launch.substitutions": ["LaunchConfiguration"],
            "launch_ros": [], "launch_ros.actions": ["Node"],
            "ament_index_python": [], "ament_index_python.packages":
                ["get_package_share_directory"]}


@contextlib.contextmanager
def stand_ins():
    """Stand-in modules for launch's, unless the real ones are there; removed afterwards."""
    try:
        import launch_ros.actions  # noqa: F401
        import launch.actions  # noqa: F401
        real = True
    except ImportError:
        real = False
    if real:
        yield
        return
    saved = {name: sys.modules.get(name) for name in IMPORTED}
    for name, attrs in IMPORTED.items():
        mod = types.ModuleType(name)
        for attr in attrs:
            setattr(mod, attr, type(attr, (), {}))
        sys.modules[name] = mod
    try:
        yield
    finally:
        for name, mod in saved.items():
            if mod is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = mod


with stand_ins():
    LAUNCH = runpy.run_path(str(LAUNCH_FILE))
PLAN = LAUNCH["plan"]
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
    # The trajectory's references have two readers to reach before it is ready: the
    # controller and the recorder.
    assert section(nodes[1][3], "trajectory") == {"ready_subscribers": 2}


def test_without_arguments_the_params_file_decides():
    nodes = plan()
    plant = section(nodes[-1][3], "plant")
    assert "duration" not in plant and "mode" not in plant


class _Context:
    """What ``_nodes`` reads of a launch context: the arguments and the environment."""

    def __init__(self, args: dict, env: dict):
        self.args, self.environment = args, env


def _nodes(context):
    """The launch file's OpaqueFunction, with stand-ins for LaunchConfiguration and Node
    (whatever launch is installed): the node actions' arguments it would return."""
    g = LAUNCH["_nodes"].__globals__
    saved = {k: g[k] for k in ("LaunchConfiguration", "Node")}

    class Configuration:
        def __init__(self, name):
            self.name = name

        def perform(self, ctx):
            return ctx.args[self.name]
    g["LaunchConfiguration"], g["Node"] = Configuration, lambda **kw: kw
    try:
        return g["_nodes"](context)
    finally:
        g.update(saved)


def test_the_launch_claims_its_domain_as_run_does():
    """While the launch holds its nodes' domain (its context's ROS_DOMAIN_ID) a ``run`` there
    is refused; a launch on a domain that a ``run`` holds is refused before any node starts,
    with the holder named; a second launch in the same process (launch_testing runs them one
    after another) takes the claim it holds already."""
    import os

    from graphutil import next_domain
    from test_domainclaim import try_claim_elsewhere
    from uw_manipulator import domainclaim

    d = next_domain()
    context = _Context(dict(DEFAULTS), {"ROS_DOMAIN_ID": str(d)})
    with domainclaim.claimed([d], "uw-manipulator run --controller smc"):
        with pytest.raises(domainclaim.DomainBusy, match="uw-manipulator run --controller smc"):
            _nodes(context)
    try:
        nodes = _nodes(context)
        assert [n["name"] for n in nodes] == ["trajectory", "fsmc_controller", "plant"]
        assert f"pid {os.getpid()}: ros2 launch uw_manipulator controller:=fsmc" in \
            try_claim_elsewhere(d)
        assert len(_nodes(_Context({**DEFAULTS, "controller": "smc"}, context.environment)))
    finally:
        domainclaim.release([fd for fd in [domainclaim._FOR_PROCESS.pop(d, None)] if fd])
    assert try_claim_elsewhere(d).strip() == "claimed"
