"""The controller node behind ``smc_controller``, ``fsmc_controller``, ``bsmc_controller`` and
``ctpd_controller``: pairs each ``/joint_states`` with the ``/reference_trajectory`` of the same
stamp, runs one core control update, publishes ``[τ1, τ2]`` on ``/effort_controller/commands``
and its internals on ``~/internals``.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory

from uw_manipulator import config, names
from uw_manipulator.controllers import INTERNAL_NAMES
from uw_manipulator.nodes._common import (CMD_TOPIC, DATA_QOS, JOINT_NAMES, REF_TOPIC,
                                          STATE_TOPIC, HeldUntilMatched, NodeFinished,
                                          SchemaNode, StartupError, command_message, encoder,
                                          fixed_reader, reference_message, run_node,
                                          state_message)
from uw_manipulator.serialized import MalformedMessage
from uw_manipulator.simtime import ns_to_s

#: Unpaired states or references kept while waiting for their partner.
MAX_PENDING = 1000
#: A state waiting this long for its reference (wall s) is reported on diagnostics.
PAIRING_WARN_S = 0.5
PAIRING_CHECK_S = 0.1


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
        # A state can come before our writer knows the plant (a graph started by hand).
        self.cmd_out = HeldUntilMatched(self, self.cmd_pub)
        self.int_pub = self.create_publisher(Float64MultiArray, names.INTERNALS, DATA_QOS)
        # Taken serialized: the few numbers read from the bytes (uw_manipulator.serialized)
        # cost a fraction of rclpy's message objects, on the lockstep critical path.
        subs = [self.create_subscription(JointState, STATE_TOPIC, self.on_state, DATA_QOS,
                                         raw=True),
                self.create_subscription(JointTrajectory, REF_TOPIC, self.on_reference,
                                         DATA_QOS, raw=True)]
        self.refs_topic = subs[1].topic_name
        n_out = self.values["ready_subscribers"]   # plant (+ recorder); ~/internals: 1 fewer
        self.signal_ready_when_connected(subs, f"{subs[0].topic_name} and {subs[1].topic_name}",
                                         publishers=[self.cmd_pub, self.int_pub],
                                         at_least=[n_out, n_out - 1])
        self.state_sub = subs[0]
        self.watch_single_source(subs[0], "states")
        self.follow_plant(self.on_plant_finished)
        self.answered = 0
        # A state held without its reference is reported on diagnostics, where a plant
        # waiting for the command finds the reason.
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.unpaired_since: float | None = None
        self.reported = False
        self.wall_timer(PAIRING_CHECK_S, self.check_pairing)
        # A state is stamped with its clock tick: the node's sim clock follows the states, which
        # spares a /clock wake-up on the lockstep critical path.
        self.take_over_sim_clock()
        # Sent as bytes, a template's numbers rewritten at every reply (_common.encoder).
        self.n_internals = 2 * len(INTERNAL_NAMES)
        internals = Float64MultiArray(data=[0.0] * self.n_internals)
        internals.layout.dim = [
            MultiArrayDimension(label="quantity", size=len(INTERNAL_NAMES),
                                stride=2 * len(INTERNAL_NAMES)),
            MultiArrayDimension(label="joint", size=2, stride=2)]
        self.internals_bytes = encoder(internals)
        self.cmd_bytes = encoder(command_message())
        # States and references read fast when laid out as the plant and the trajectory
        # send them.
        self._read_state = fixed_reader(state_message())
        self._read_reference = fixed_reader(reference_message())
        self.get_logger().info(f"{kind} controller, dt={self.values['dt']:g} s, gains "
                               f"{self.controller.gains()}")

    def on_plant_finished(self):
        raise NodeFinished(0, f"the plant finished its run; {self.answered} states answered")

    def reject(self, what: str, why: str):
        self.rejected += 1
        self.warn_throttled(what, f"rejected {what}: {why} ({self.rejected} rejected so far)")

    def on_state(self, data: bytes):
        try:
            msg = self._read_state(data)
        except MalformedMessage as exc:
            return self.reject("joint state", str(exc))
        names = msg.names
        if names != JOINT_NAMES and sorted(names) != sorted(JOINT_NAMES):
            return self.reject("joint state", f"names {list(names)}, need {list(JOINT_NAMES)}")
        if not (_finite(msg.position, len(names)) and _finite(msg.velocity, len(names))):
            return self.reject("joint state", f"{len(msg.position)} positions and "
                                              f"{len(msg.velocity)} velocities, need 2 finite each")
        t_ns = msg.stamp_ns
        if t_ns < 0:                # ROS time is never negative (rclpy raises on it)
            return self.reject("joint state", f"negative stamp {t_ns} ns")
        if t_ns < self.last_ns:
            if self.older_from_a_second_source(self.state_sub, t_ns, self.last_ns, "a state"):
                return
            self.new_run(t_ns)
        self.set_sim_time_ns(t_ns)
        if names == JOINT_NAMES:
            q, dq = np.array(msg.position), np.array(msg.velocity)
        else:
            idx = [names.index(n) for n in JOINT_NAMES]
            q = np.array([msg.position[i] for i in idx])
            dq = np.array([msg.velocity[i] for i in idx])
        self.offer(self.states, t_ns, (q, dq))

    def new_run(self, t_ns: int):
        """A state older than the last one answered: a plant started again.  Forget the
        controller's memory (∫e, previous s) and what belonged to the old run: states, and
        references sent ahead for it (stamped after its last state)."""
        self.get_logger().info(f"sim time went back from {ns_to_s(self.last_ns):.6f} s to "
                               f"{ns_to_s(t_ns):.6f} s: a new run, controller reset")
        self.controller.reset()
        self.note_peer_processes(fresh=True)     # the new plant is another process
        self.states.clear()
        for k in [k for k in self.refs if k > self.last_ns or k < t_ns]:
            del self.refs[k]
        self.last_ns = -1

    def on_reference(self, data: bytes):
        try:
            msg = self._read_reference(data)
        except MalformedMessage as exc:
            return self.reject("reference", str(exc))
        if msg.joint_names != JOINT_NAMES or len(msg.points) != 1:
            return self.reject("reference", f"joints {list(msg.joint_names)} with "
                                            f"{len(msg.points)} points, need {list(JOINT_NAMES)}"
                                            " and one point")
        pt = msg.points[0]
        acc = pt.accelerations or (0.0, 0.0)
        if not (_finite(pt.positions, 2) and _finite(pt.velocities, 2) and _finite(acc, 2)):
            return self.reject("reference", "need 2 finite positions, velocities, accelerations")
        self.offer(self.refs, msg.stamp_ns,
                   (np.array(pt.positions), np.array(pt.velocities), np.array(acc)))

    def check_pairing(self):
        waiting = self.unpaired_since is not None and \
            time.monotonic() - self.unpaired_since > PAIRING_WARN_S
        if waiting and not self.reported:
            t_state = next(reversed(self.states), None)
            latest = max(self.refs) if self.refs else None
            self.report(DiagnosticStatus.WARN,
                        f"holding the state at t={ns_to_s(t_state or 0):.6f} s without a "
                        f"reference of that stamp on {self.refs_topic} (latest reference: "
                        + (f"t={ns_to_s(latest):.6f} s)" if latest is not None else "none)"))
        elif self.reported and not waiting:
            self.report(DiagnosticStatus.OK, "every state paired with its reference")

    def report(self, level, message: str):
        self.reported = level != DiagnosticStatus.OK
        self.report_status(self.diag_pub, "pairing", level, message)

    def offer(self, store: OrderedDict, t_ns: int, item):
        if t_ns <= self.last_ns and store is self.states:
            return                           # already answered (a repeated message)
        # A reference stamped before the last answered state may belong to a new run whose
        # first state is still on its way: keep it (old ones are pruned at the next reply).
        store[t_ns] = item
        while len(store) > MAX_PENDING:
            store.popitem(last=False)
        if t_ns in self.states and t_ns in self.refs:
            self.reply(t_ns)
        elif store is self.states and self.unpaired_since is None:
            self.unpaired_since = time.monotonic()

    def reply(self, t_ns: int):
        q, dq = self.states.pop(t_ns)
        qd, dqd, ddqd = self.refs.pop(t_ns)
        # Older unpaired entries can never be paired any more.
        for store in (self.states, self.refs):
            for k in [k for k in store if k < t_ns]:
                del store[k]
        self.last_ns = t_ns
        self.answered += 1
        self.unpaired_since = None
        tau = self.controller.compute(q, dq, qd, dqd, ddqd)
        # Internals before the command: sent after it they could leave after the plant's next
        # tick, and a recorder would log them at step k or k+1 depending on that race.
        self.int_pub.publish(self.internals_bytes.write(self.controller.out[:self.n_internals]))
        self.cmd_out.publish(self.cmd_bytes.write(tau[:2]))

    def apply_runtime(self, values: dict, changes: dict) -> None:
        self.controller.set_gains(**config.runtime_gains(self.kind, values))


def make_main(kind: str):
    def main(args=None):
        return run_node(lambda: ControllerNode(kind), args, name=names.CONTROLLERS[kind])
    return main
