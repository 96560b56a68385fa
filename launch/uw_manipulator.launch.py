"""Plant, trajectory and one controller (and optionally the recorder) for ``ros2 launch``.

    ros2 launch uw_manipulator uw_manipulator.launch.py controller:=fsmc
    ros2 launch uw_manipulator uw_manipulator.launch.py controller:=smc \\
        params_file:=/path/to/my.yaml record:=true bag:=/tmp/smc_run

``uw-manipulator run`` does the same where ros2 launch is not installed.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

CONTROLLERS = ("smc", "fsmc", "bsmc", "ctpd")


def _nodes(context):
    controller = LaunchConfiguration("controller").perform(context)
    if controller not in CONTROLLERS:
        raise RuntimeError(f"controller:={controller} is not one of {', '.join(CONTROLLERS)}")
    params = LaunchConfiguration("params_file").perform(context)
    record = LaunchConfiguration("record").perform(context).lower() in ("1", "true", "yes")
    ctrl_node = f"{controller}_controller"
    ready = ["/trajectory/ready", f"/{ctrl_node}/ready"] + (["/recorder/ready"] if record
                                                             else [])
    plant_overrides = {"mode": LaunchConfiguration("mode").perform(context),
                       "wait_for": ready, "startup_subscribers": 2 if record else 1}
    duration = LaunchConfiguration("duration").perform(context)
    if duration:
        plant_overrides["duration"] = float(duration)
    nodes = [
        Node(package="uw_manipulator", executable="trajectory", name="trajectory",
             parameters=[params], output="screen"),
        Node(package="uw_manipulator", executable=ctrl_node, name=ctrl_node,
             parameters=[params], output="screen"),
        Node(package="uw_manipulator", executable="plant", name="plant",
             parameters=[params, plant_overrides], output="screen"),
    ]
    if record:
        topics = ["/clock=rosgraph_msgs/msg/Clock", "/joint_states=sensor_msgs/msg/JointState",
                  "/reference_trajectory=trajectory_msgs/msg/JointTrajectory",
                  "/effort_controller/commands=std_msgs/msg/Float64MultiArray",
                  f"/{ctrl_node}/internals=std_msgs/msg/Float64MultiArray",
                  "/plant/torque_breakdown=std_msgs/msg/Float64MultiArray"]
        nodes.insert(0, Node(package="uw_manipulator", executable="recorder", name="recorder",
                             parameters=[params, {"bag": LaunchConfiguration("bag"),
                                                  "subscribe_at_start": topics}],
                             output="screen"))
    return nodes


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("uw_manipulator"), "config",
                                  "paper.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("controller", default_value="fsmc",
                              description="smc, fsmc, bsmc or ctpd"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS parameter YAML for every node"),
        DeclareLaunchArgument("mode", default_value="lockstep",
                              description="plant mode: lockstep or realtime"),
        DeclareLaunchArgument("duration", default_value="",
                              description="simulated time in s (default: from params_file)"),
        DeclareLaunchArgument("record", default_value="false",
                              description="also start the recorder"),
        DeclareLaunchArgument("bag", default_value="uw_bag", description="bag directory"),
        OpaqueFunction(function=_nodes),
    ])
