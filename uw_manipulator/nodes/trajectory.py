"""``trajectory``: publishes θd, θ̇d, θ̈d on ``/reference_trajectory`` for every ``/clock`` tick.

Each reference carries the stamp of the clock tick it is for, so a controller can pair it with
the state of the same stamp.
"""

from __future__ import annotations

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uw_manipulator import config
from uw_manipulator.nodes._common import (CLOCK_TOPIC, DATA_QOS, JOINT_NAMES, REF_TOPIC,
                                          SchemaNode, StartupError, run_node, stamp_ns)
from uw_manipulator.simulator import ns_to_s


class TrajectoryNode(SchemaNode):
    NODE_NAME = "trajectory"

    def __init__(self):
        super().__init__("trajectory")
        try:
            self.trajectory = config.build_trajectory(self.values)
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        self.pub = self.create_publisher(JointTrajectory, REF_TOPIC, DATA_QOS)
        self.sub = self.create_subscription(Clock, CLOCK_TOPIC, self.on_clock, DATA_QOS)
        self.signal_ready_when_connected([self.sub], CLOCK_TOPIC)
        self.last_ns = None
        self.msg = JointTrajectory()
        self.msg.joint_names = list(JOINT_NAMES)
        self.get_logger().info(f"trajectory {self.values['preset']} on {REF_TOPIC}")

    def on_clock(self, msg: Clock):
        t_ns = stamp_ns(msg.clock)
        if t_ns == self.last_ns:
            return                      # one reference per tick
        self.last_ns = t_ns
        pos, vel, acc = self.trajectory.evaluate(ns_to_s(t_ns))
        self.msg.header.stamp = msg.clock
        self.msg.points = [JointTrajectoryPoint(positions=pos.tolist(), velocities=vel.tolist(),
                                                accelerations=acc.tolist())]
        self.pub.publish(self.msg)


def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
