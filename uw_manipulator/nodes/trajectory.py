"""``trajectory``: publishes θd, θ̇d, θ̈d on ``/reference_trajectory`` for the ``/clock`` ticks.

Each reference carries the stamp of the tick it is for, so a controller can pair it with the
state of the same stamp.  On the tick t_k the node publishes the reference for t_k and, with
``lookahead`` = L > 0, those for t_k + dt … t_k + L·dt that it has not published yet: the
controller then holds its reference before the plant's state arrives, and a lockstep step costs
one round trip (plant → controller → plant) instead of two.
"""

from __future__ import annotations

from collections import deque

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uw_manipulator import config
from uw_manipulator.nodes._common import (CLOCK_TOPIC, DATA_QOS, JOINT_NAMES, REF_TOPIC,
                                          SchemaNode, StartupError, run_node)
from uw_manipulator.simtime import ns_to_s, period_ns, set_stamp, stamp_ns


class TrajectoryNode(SchemaNode):
    NODE_NAME = "trajectory"

    def __init__(self):
        super().__init__("trajectory")
        try:
            self.trajectory = config.build_trajectory(self.values)
            self.dt_ns = period_ns(self.values["dt"])
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        self.lookahead = self.values["lookahead"]
        self.pub = self.create_publisher(JointTrajectory, REF_TOPIC, DATA_QOS)
        self.sub = self.create_subscription(Clock, CLOCK_TOPIC, self.on_clock, DATA_QOS)
        self.signal_ready_when_connected([self.sub], CLOCK_TOPIC, publishers=[self.pub])
        self.take_over_sim_clock()
        # Stamps already published that a later tick may still ask for.
        self.sent: deque[int] = deque()
        self.msg = JointTrajectory()
        self.msg.joint_names = list(JOINT_NAMES)
        self.get_logger().info(f"trajectory {self.values['preset']} on {REF_TOPIC}, "
                               f"lookahead {self.lookahead} step(s) of {self.values['dt']:g} s")

    def on_clock(self, msg: Clock):
        self.set_sim_time(msg.clock)
        t_ns = stamp_ns(msg.clock)
        while self.sent and self.sent[0] < t_ns:
            self.sent.popleft()
        for j in range(self.lookahead + 1):
            t = t_ns + j * self.dt_ns
            if t not in self.sent:      # one reference per stamp, even for a repeated tick
                self.publish(t)
                self.sent.append(t)

    def publish(self, t_ns: int):
        pos, vel, acc = self.trajectory.evaluate(ns_to_s(t_ns))
        set_stamp(self.msg.header.stamp, t_ns)
        self.msg.points = [JointTrajectoryPoint(positions=pos.tolist(), velocities=vel.tolist(),
                                                accelerations=acc.tolist())]
        self.pub.publish(self.msg)


def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
