"""The controller node behind ``smc_controller``, ``fsmc_controller``, ``bsmc_controller`` and
``ctpd_controller``: pairs each ``/joint_states`` with the ``/reference_trajectory`` of the same
stamp, runs one core control update, publishes ``[τ1, τ2]`` on ``/effort_controller/commands``
and its internals on ``~/internals``.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory

from uw_manipulator import config, names
from uw_manipulator.controllers import INTERNAL_NAMES
from uw_manipulator.nodes._common import (CMD_TOPIC, DATA_QOS, JOINT_NAMES, REF_TOPIC,
                                          STATE_TOPIC, SchemaNode, StartupError, run_node)
from uw_manipulator.simtime import stamp_ns

#: Unpaired states or references kept while waiting for their partner.
MAX_PENDING = 1000


def _finite(values, n) -> bool:
    return len(values) == n and all(math.isfinite(v) for v in values)


class ControllerNode(SchemaNode):
    """One controller of kind ``smc``, ``fsmc``, ``bsmc`` or ``ctpd`` as a ROS node."""

    def __init__(self, kind: str):
        node_name = names.CONTROLLERS[kind]
        super().__init__(node_name)
        self.kind = kind
        try:
            self.controller = config.build_controller(kind, self.values)
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        # Before ~/ready is announced, so a lockstep plant never waits on a compiler.
        self.controller.warm_up()
        self.states: OrderedDict[int, tuple] = OrderedDict()
        self.refs: OrderedDict[int, tuple] = OrderedDict()
        self.last_ns = -1
        self.rejected = 0
        self.cmd_pub = self.create_publisher(Float64MultiArray, CMD_TOPIC, DATA_QOS)
        self.int_pub = self.create_publisher(Float64MultiArray, "~/internals", DATA_QOS)
        subs = [self.create_subscription(JointState, STATE_TOPIC, self.on_state, DATA_QOS),
                self.create_subscription(JointTrajectory, REF_TOPIC, self.on_reference,
                                         DATA_QOS)]
        self.signal_ready_when_connected(subs, f"{STATE_TOPIC} and {REF_TOPIC}",
                                         publishers=[self.cmd_pub, self.int_pub])
        # A state is stamped with its clock tick: the node's sim clock follows the states, which
        # spares a /clock wake-up on the lockstep critical path.
        self.take_over_sim_clock()
        self.cmd = Float64MultiArray()
        self.internals = Float64MultiArray()
        self.internals.layout.dim = [
            MultiArrayDimension(label="quantity", size=len(INTERNAL_NAMES),
                                stride=2 * len(INTERNAL_NAMES)),
            MultiArrayDimension(label="joint", size=2, stride=2)]
        self.get_logger().info(f"{kind} controller, dt={self.values['dt']:g} s, gains "
                               f"{self.controller.gains()}")

    def reject(self, what: str, why: str):
        self.rejected += 1
        self.warn_throttled(what, f"rejected {what}: {why} ({self.rejected} rejected so far)")

    def on_state(self, msg: JointState):
        if list(msg.name) != list(JOINT_NAMES):
            names = list(msg.name)
            if sorted(names) != sorted(JOINT_NAMES):
                return self.reject("joint state", f"names {names}, need {list(JOINT_NAMES)}")
        if not (_finite(msg.position, len(msg.name)) and _finite(msg.velocity, len(msg.name))):
            return self.reject("joint state", f"{len(msg.position)} positions and "
                                              f"{len(msg.velocity)} velocities, need 2 finite each")
        self.set_sim_time(msg.header.stamp)
        idx = [list(msg.name).index(n) for n in JOINT_NAMES]
        q = np.array([msg.position[i] for i in idx])
        dq = np.array([msg.velocity[i] for i in idx])
        self.offer(self.states, stamp_ns(msg.header.stamp), (q, dq))

    def on_reference(self, msg: JointTrajectory):
        if list(msg.joint_names) != list(JOINT_NAMES) or len(msg.points) != 1:
            return self.reject("reference", f"joints {list(msg.joint_names)} with "
                                            f"{len(msg.points)} points, need {list(JOINT_NAMES)}"
                                            " and one point")
        pt = msg.points[0]
        acc = pt.accelerations if len(pt.accelerations) else [0.0, 0.0]
        if not (_finite(pt.positions, 2) and _finite(pt.velocities, 2) and _finite(acc, 2)):
            return self.reject("reference", "need 2 finite positions, velocities, accelerations")
        self.offer(self.refs, stamp_ns(msg.header.stamp),
                   (np.array(pt.positions), np.array(pt.velocities), np.array(acc)))

    def offer(self, store: OrderedDict, t_ns: int, item):
        if t_ns <= self.last_ns:
            return                           # already answered (a repeated message)
        store[t_ns] = item
        while len(store) > MAX_PENDING:
            store.popitem(last=False)
        if t_ns in self.states and t_ns in self.refs:
            self.reply(t_ns)

    def reply(self, t_ns: int):
        q, dq = self.states.pop(t_ns)
        qd, dqd, ddqd = self.refs.pop(t_ns)
        # Older unpaired entries can never be paired any more.
        for store in (self.states, self.refs):
            for k in [k for k in store if k < t_ns]:
                del store[k]
        self.last_ns = t_ns
        tau = self.controller.compute(q, dq, qd, dqd, ddqd)
        # Internals before the command: sent after it they could leave after the plant's next
        # tick, and a recorder would log them at step k or k+1 depending on that race.
        self.internals.data = self.controller.out[:2 * len(INTERNAL_NAMES)].tolist()
        self.int_pub.publish(self.internals)
        self.cmd.data = [float(tau[0]), float(tau[1])]
        self.cmd_pub.publish(self.cmd)

    def apply_runtime(self, values: dict, changes: dict) -> None:
        self.controller.set_gains(**config.runtime_gains(self.kind, values))


def make_main(kind: str):
    def main(args=None):
        return run_node(lambda: ControllerNode(kind), args, name=names.CONTROLLERS[kind])
    return main
