"""A bad parameter through the launch file: the node exits 1 with a line naming it.

Runs where launch_testing is installed (a ROS 2 Jazzy install, ``colcon test``).
"""

import os
import tempfile
import unittest

import pytest

pytest.importorskip(
    "launch_testing", reason="launch_testing is not installed (it comes with ROS 2 Jazzy; "
                             "run these with colcon test on a Jazzy install)")

import launch  # noqa: E402
import launch_testing  # noqa: E402
import launch_testing.actions  # noqa: E402
import launch_testing.asserts  # noqa: E402
from ament_index_python.packages import get_package_share_directory  # noqa: E402
from launch.actions import IncludeLaunchDescription, SetEnvironmentVariable  # noqa: E402,E501
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402

SHARE = get_package_share_directory("uw_manipulator")
BAD = os.path.join(tempfile.mkdtemp(prefix="uw_launch_bad_"), "bad.yaml")
with open(os.path.join(SHARE, "config", "paper.yaml")) as src, open(BAD, "w") as dst:
    dst.write(src.read() + "\nfsmc_controller:\n  ros__parameters:\n    kd: [0.0, 5.0]\n")


@pytest.mark.launch_test
def generate_test_description():
    from graphutil import use_own_domain

    domain = use_own_domain()     # the nodes' and the launch file's claim
    return launch.LaunchDescription([
        SetEnvironmentVariable("ROS_DOMAIN_ID", domain),
        IncludeLaunchDescription(
            PythonLaunchDescriptionSource(os.path.join(SHARE, "launch",
                                                       "uw_manipulator.launch.py")),
            launch_arguments={"controller": "fsmc", "params_file": BAD}.items()),
        launch_testing.actions.ReadyToTest(),
    ])


class TestBadParameter(unittest.TestCase):

    def test_the_controller_stops_at_start(self, proc_info):
        proc_info.assertWaitForShutdown(process="fsmc_controller", timeout=60.0)


@launch_testing.post_shutdown_test()
class TestAfterShutdown(unittest.TestCase):

    def test_exit_1_with_the_parameter_named(self, proc_info, proc_output):
        launch_testing.asserts.assertExitCodes(proc_info, [1], process="fsmc_controller")
        launch_testing.asserts.assertInStdout(proc_output, "'kd' = [0.0, 5.0]",
                                              process="fsmc_controller")
