"""Plant, trajectory and one controller (and optionally the recorder) for ``ros2 launch``.

    ros2 launch uw_manipulator uw_manipulator.launch.py controller:=fsmc
    ros2 launch uw_manipulator uw_manipulator.launch.py controller:=smc duration:=2.0 \\
        params_file:=/path/to/my.yaml record:=true bag:=/tmp/smc_run

The same graph as ``uw-manipulator run`` (both are built by ``uw_manipulator.graphspec``): the
arguments reach the nodes they are for through a per-run parameter file keyed by node name, and
the launch ends by itself, exit 0, once the plant has finished its run (every node exits 0).
"""

import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from uw_manipulator import domainclaim, graphspec, names


def _truthy(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def plan(args: dict) -> list[tuple[str, str, str, list[str]]]:
    """The graph the launch arguments ``args`` ask for: ``(node, executable, namespace,
    parameter files)`` in start order (the per-run overlay written to a temporary file)."""
    controller = args["controller"]
    if controller not in names.CONTROLLERS:
        raise RuntimeError(f"controller:={controller} is not one of "
                           f"{', '.join(names.CONTROLLERS)}")
    mode = args["mode"]
    if mode not in ("", "lockstep", "realtime"):
        raise RuntimeError(f"mode:={mode} is not one of lockstep, realtime")
    duration = args["duration"]
    try:
        duration = float(duration) if duration else None
    except ValueError:
        raise RuntimeError(f"duration:={duration} is not a number of seconds") from None
    record = _truthy(args["record"])
    namespace = args["namespace"] or "/"
    overlay = graphspec.overlay(controller, mode=mode or None, duration=duration,
                                bag=args["bag"] if record else None, namespace=namespace,
                                params=[args["params_file"]])
    overlay_file = str(graphspec.write_overlay(
        os.path.join(tempfile.mkdtemp(prefix="uw_manipulator_launch_"), "overrides.yaml"),
        overlay))
    return [(name, exe, namespace,
             [args["params_file"]] + ([overlay_file] if name in overlay else []))
            for name, exe in graphspec.graph_nodes(controller, record)]


def claim_domain(controller: str, env=None) -> None:
    """Claim the ROS domain of this launch's nodes (``ROS_DOMAIN_ID`` of the launch context's
    environment ``env``) as ``uw-manipulator run`` does (:mod:`uw_manipulator.domainclaim`),
    until the launch process ends: a ``run`` or ``paper`` started on it meanwhile is refused at
    once, and where one of those runs this launch is refused (``DomainBusy``, a RuntimeError:
    launch prints its message and exits 1) before any node starts."""
    domainclaim.hold_for_process(domainclaim.current_domain(None, env),
                                 f"ros2 launch uw_manipulator controller:={controller}")


def _nodes(context):
    args = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    graph = plan(args)
    claim_domain(args["controller"], getattr(context, "environment", None))
    return [Node(package=names.PACKAGE, executable=exe, name=name, namespace=namespace,
                 parameters=files, output="screen")
            for name, exe, namespace, files in graph]


#: Launch arguments: name -> (default, description); params_file's default is paper.yaml.
ARGUMENTS = {
    "controller": ("fsmc", ", ".join(names.CONTROLLERS)),
    "params_file": (None, "ROS parameter YAML for every node"),
    "mode": ("", "plant mode: lockstep or realtime (default: from params_file)"),
    "duration": ("", "simulated time in s (default: from params_file)"),
    "record": ("false", "also start the recorder"),
    "bag": ("uw_bag", "bag directory"),
    "namespace": ("/", "namespace of the graph's nodes and topics (/clock stays global)"),
}


def generate_launch_description():
    paper = os.path.join(get_package_share_directory(names.PACKAGE), "config", "paper.yaml")
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=paper if default is None else default,
                               description=desc)
         for name, (default, desc) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
