"""``ros2 launch uw_manipulator uw_manipulator.launch.py`` as a Jazzy user runs it.

launch_testing comes with a ROS 2 Jazzy install (``colcon test``); it is not on PyPI, so where it
is missing this module is skipped.  The graph runs a short recorded FSMC run and must end by
itself: every node exits 0 once the plant has finished, and the bag holds every step.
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
from launch_testing_ros import WaitForTopics  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from uw_manipulator.bag.reader import read_metadata  # noqa: E402

BAG = os.path.join(tempfile.mkdtemp(prefix="uw_launch_test_"), "bag")
DURATION = 3.0
DT = 0.001
NODES = ("plant", "trajectory", "fsmc_controller", "recorder")


@pytest.mark.launch_test
def generate_test_description():
    launch_file = os.path.join(get_package_share_directory("uw_manipulator"), "launch",
                               "uw_manipulator.launch.py")
    from graphutil import use_own_domain

    domain = use_own_domain()     # the nodes', the claim's and WaitForTopics'
    return launch.LaunchDescription([
        SetEnvironmentVariable("ROS_DOMAIN_ID", domain),
        IncludeLaunchDescription(
            PythonLaunchDescriptionSource(launch_file),
            launch_arguments={"controller": "fsmc", "duration": str(DURATION),
                              "record": "true", "bag": BAG}.items()),
        launch_testing.actions.ReadyToTest(),
    ])


class TestWhileRunning(unittest.TestCase):

    def test_joint_states_are_published(self):
        with WaitForTopics([("/joint_states", JointState)], timeout=60.0):
            pass

    def test_the_graph_ends_by_itself(self, proc_info):
        for name in NODES:
            proc_info.assertWaitForShutdown(process=name, timeout=120.0)


@launch_testing.post_shutdown_test()
class TestAfterShutdown(unittest.TestCase):

    def test_every_node_exits_0(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_the_duration_argument_reached_the_plant(self):
        # paper.yaml's plant section says 10 s: only the overlay keyed by node name beats it.
        meta = read_metadata(BAG)
        counts = {t["topic_metadata"]["name"]: t["message_count"]
                  for t in meta["topics_with_message_count"]}
        self.assertEqual(counts["/joint_states"], round(DURATION / DT))
        self.assertEqual(counts["/effort_controller/commands"], round(DURATION / DT))
        self.assertEqual(meta["custom_data"]["lost_messages_total"], "0")
