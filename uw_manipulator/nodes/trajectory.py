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
from trajectory_msgs.msg import JointTrajectory

from uw_manipulator import config, serialized
from uw_manipulator.nodes._common import (CLOCK_TOPIC, DATA_QOS, REF_TOPIC,
                                          HeldUntilMatched, NodeFinished, SchemaNode,
                                          StartupError, encoder, reference_message, run_node)
from uw_manipulator.serialized import MalformedMessage
from uw_manipulator.simtime import ns_to_s, period_ns


class TrajectoryNode(SchemaNode):
    NODE_NAME = "trajectory"

    def __init__(self):
        super().__init__("trajectory")
        try:
            self.trajectory = config.build_trajectory(self.values)
            self.dt_ns = period_ns(self.values["dt"])
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        # Load the trajectory kernel now, before ~/ready, not on the first tick (the lockstep
        # plant's first step would wait for it).
        self.trajectory.evaluate(0.0)
        self.lookahead = self.values["lookahead"]
        self.pub = self.create_publisher(JointTrajectory, REF_TOPIC, DATA_QOS)
        # Ticks taken serialized: the stamp is all we read (uw_manipulator.serialized).
        self.sub = self.create_subscription(Clock, CLOCK_TOPIC, self.on_clock, DATA_QOS,
                                            raw=True)
        self.signal_ready_when_connected([self.sub], self.sub.topic_name, publishers=[self.pub],
                                         at_least=[self.values["ready_subscribers"]])
        # A tick can come before our writer knows the controller (a graph started by hand).
        self.out = HeldUntilMatched(self, self.pub)
        self.take_over_sim_clock()
        self.watch_single_source(self.sub, "ticks")
        self.follow_plant(self.on_plant_finished)
        # Stamps already published that a later tick may still ask for.
        self.sent: deque[int] = deque()
        self.last_tick = -1
        self.n_published = 0
        # Sent as bytes, a template's numbers rewritten for every stamp (_common.encoder).
        self.ref_bytes = encoder(reference_message())
        self.get_logger().info(f"trajectory {self.values['preset']} on {self.pub.topic_name}, "
                               f"lookahead {self.lookahead} step(s) of {self.values['dt']:g} s")

    def on_plant_finished(self):
        raise NodeFinished(0, f"the plant finished its run; {self.n_published} references "
                              "published")

    def on_clock(self, data: bytes):
        try:
            t_ns = serialized.stamp_ns(data)
            if t_ns < 0:            # ROS time is never negative (rclpy raises on it)
                raise MalformedMessage(f"negative time {t_ns} ns")
        except MalformedMessage as exc:
            self.warn_throttled("bad_tick", f"ignored a tick on {self.sub.topic_name}: {exc}")
            return
        if t_ns < self.last_tick:
            if self.older_from_a_second_source(self.sub, t_ns, self.last_tick, "a tick"):
                return
            # A plant started again: a new run from its first tick.
            self.get_logger().info(f"sim time went back from {ns_to_s(self.last_tick):.6f} s to "
                                   f"{ns_to_s(t_ns):.6f} s: a new run, starting over")
            self.sent.clear()
            self.note_peer_processes(fresh=True)     # the new plant is another process
        self.last_tick = t_ns
        self.set_sim_time_ns(t_ns)
        while self.sent and self.sent[0] < t_ns:
            self.sent.popleft()
        for j in range(self.lookahead + 1):
            t = t_ns + j * self.dt_ns
            if t not in self.sent:      # one reference per stamp, even for a repeated tick
                self.publish(t)
                self.sent.append(t)

    def publish(self, t_ns: int):
        pos, vel, acc = self.trajectory.evaluate(ns_to_s(t_ns))
        # stamp; the point's positions, velocities, accelerations, effort, time_from_start
        self.out.publish(self.ref_bytes.write(t_ns, pos, vel, acc, (), 0))
        self.n_published += 1


def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
