"""What every node shares: parameters declared from the schema, the run idiom, throttled logs."""

from __future__ import annotations

import array
import copy
import faulthandler
import gc
import os
import sys
import time
import traceback

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uw_manipulator import names, serialized
from uw_manipulator import schema as config
from uw_manipulator.nodes import _boot, _ddslock, _peers, _spin
from uw_manipulator.simtime import set_stamp

# The names are spelled in uw_manipulator.names; these are the nodes' short forms.
JOINT_NAMES = names.JOINT_NAMES
CMD_TOPIC = names.COMMANDS
STATE_TOPIC = names.JOINT_STATES
REF_TOPIC = names.REFERENCE
CLOCK_TOPIC = names.CLOCK

#: Lockstep data topics: reliable and deep enough that no step is ever dropped.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
STEADY = ClockType.STEADY_TIME
#: How long a stopping node waits for its subscribers to acknowledge what it published (s):
#: samples a lagging reader missed are resent only after Fast DDS's next heartbeat (3 s).
ACK_TIMEOUT_S = 8.0
#: ... and at least this long, even when asked to stop waiting (a live subscriber's last
#: acknowledgement is a heartbeat away, 100 ms).
ACK_MIN_S = 0.2
#: When that wait first looks for subscribers whose process has gone, and how often after (s):
#: a live subscriber acknowledges within a heartbeat (100 ms) unless it is frozen.
ACK_GONE_READER_S = 1.0
ACK_LOOK_AGAIN_S = 0.5
#: Why :meth:`SchemaNode.wait_for_acks` stopped waiting for a topic.
ACK_TIMED_OUT = f"within {ACK_TIMEOUT_S:g} s"
ACK_GIVEN_UP = "asked to stop meanwhile"
ACK_GONE = "a subscriber's process has gone"
#: A teardown (departure order, clean-up, acknowledgements) longer than this says where its
#: time went, on stdout (wall s).
SLOW_TEARDOWN_S = 1.0
#: How often controllers and trajectory check that their input has a single source (wall s),
#: and how long a second source is tolerated once the node runs (wall s).
SOURCE_CHECK_S = 0.1
SOLE_SOURCE_GRACE_S = 2.0
#: How long a node waits for discovery to name another publisher it has seen (wall s).
NAME_DISCOVERY_S = 1.0
#: Longest wait for the nodes that leave a graph before this one (s), and how long after they
#: have gone from the graph (their node, then their DDS participant) a node still waits.
PREDECESSOR_TIMEOUT_S = 3.0
DEPARTURE_SETTLE_S = 0.1
#: After a stop signal, how long a node waits for one of the nodes that leave before it to
#: start leaving too (a graph signalled at once) before it takes itself to be stopped alone.
SIGNALLED_GRACE_S = 0.5
#: A teardown that takes longer than this is reported with a traceback and exit code 1.
TEARDOWN_GUARD_S = 10.0
#: Readiness flags: a late subscriber still gets the last value.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


class StartupError(Exception):
    """Raised while a node starts; reported as one line, exit code 1."""


class NodeFinished(Exception):
    """Raised inside a callback to end the node with an exit code."""

    def __init__(self, code: int, message: str = ""):
        super().__init__(message)
        self.code = code


def _descriptor(p: config.Param, read_only: bool | None = None) -> ParameterDescriptor:
    """The ROS descriptor of ``p``: its description and range, read-only unless a change
    while the node runs is safe (``ros2 param describe`` and rqt_reconfigure show it so, and
    rclpy refuses the change)."""
    read_only = not p.runtime if read_only is None else read_only
    fixed = "" if not read_only else " Fixed while the node runs: restart it to change it."
    d = ParameterDescriptor(description=f"{p.description}. Allowed: {p.allowed()}.{fixed}",
                            read_only=read_only)
    if p.kind == "double" and p.lo is not None and p.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo),
                                                     to_value=float(p.hi), step=0.0)]
    elif p.kind == "int" and p.lo is not None and p.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=1)]
    return d


def _to_ros(p: config.Param, value):
    if p.kind == "double_array":
        return array.array("d", value)
    return value


def _from_ros(value):
    if isinstance(value, array.array):
        return list(value)
    return list(value) if isinstance(value, tuple) else value


def full_name(name: str, namespace: str) -> str:
    """``/ns/node`` of a node's name and namespace."""
    return f"{namespace.rstrip('/')}/{name}"


def publisher_node(info) -> str:
    """The full name (``/ns/node``) of the node behind a ``TopicEndpointInfo``."""
    return full_name(info.node_name, info.node_namespace)


def publisher_names(infos) -> str:
    """The nodes behind ``TopicEndpointInfo``s, one entry per publisher (two graphs of one kind
    have the same node names: "/plant, /plant" says two where a set said one)."""
    return ", ".join(sorted(publisher_node(i) for i in infos))


#: The reader (:mod:`uw_manipulator.serialized`) of each type the nodes send or take as bytes.
_READERS = {JointState: serialized.joint_state, JointTrajectory: serialized.joint_trajectory,
            Float64MultiArray: serialized.float64_multiarray, ClockMsg: serialized.stamp_ns}


def encoder(template) -> "serialized.Encoder":
    """A :class:`~uw_manipulator.serialized.Encoder` for messages laid out as ``template`` (a
    JointState, JointTrajectory, Float64MultiArray or Clock): a node on the lockstep critical
    path sends bytes with its numbers rewritten, which costs a fraction of rclpy's conversion
    of a message object."""
    return serialized.Encoder(serialize_message(template), _READERS[type(template)])


def fixed_reader(template) -> "serialized.FixedLayout":
    """The reader of ``template``'s type (a JointState, JointTrajectory or Float64MultiArray),
    fast for messages laid out as ``template`` (:class:`~uw_manipulator.serialized.
    FixedLayout`): what the graph's own nodes send."""
    return serialized.FixedLayout(serialize_message(template), _READERS[type(template)])


def state_message() -> JointState:
    """The layout of the plant's states (:data:`JOINT_NAMES`; position rad, velocity rad/s,
    effort N·m), all zero."""
    zeros = [0.0] * len(JOINT_NAMES)
    return JointState(name=list(JOINT_NAMES), position=zeros, velocity=zeros, effort=zeros)


def reference_message() -> JointTrajectory:
    """The layout of the trajectory's references: one point of θd (rad), θ̇d (rad/s), θ̈d
    (rad/s²) for :data:`JOINT_NAMES`, all zero."""
    zeros = [0.0] * len(JOINT_NAMES)
    return JointTrajectory(joint_names=list(JOINT_NAMES), points=[JointTrajectoryPoint(
        positions=zeros, velocities=zeros, accelerations=zeros)])


def command_message() -> Float64MultiArray:
    """The layout of a controller's command: one torque per joint (N·m), all zero."""
    return Float64MultiArray(data=[0.0] * len(JOINT_NAMES))


def name_unknown(node: str) -> bool:
    """Whether ``node`` (from :func:`publisher_node`) is rmw's placeholder
    (``_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_``): discovery announces endpoints before
    their participant's node names."""
    return "_UNKNOWN_" in node


class SchemaNode(Node):
    """A node whose parameters come from :data:`uw_manipulator.schema.SCHEMAS`.

    Overrides (``-p``, ``--params-file``) are validated with the schema's own messages before
    declaration, so a bad value stops the node with a line naming parameter, value and range.
    Runtime changes are accepted only for parameters marked safe, and validated the same way.
    """

    def __init__(self, node_name: str, schema_name: str | None = None, **kw):
        context = kw.get("context") or rclpy.get_default_context()
        with _ddslock.creating_participant(context.get_domain_id()):
            super().__init__(node_name, **kw)
        # Parameters rclpy declares itself (use_sim_time, start_type_description_service):
        # a reloaded `ros2 param dump` holds them, and they are not foreign.
        rclpy_own = set(self._parameters)
        self._schema = config.schema(schema_name or node_name)
        overrides = {name: _from_ros(p.value) for name, p in self._parameter_overrides.items()}
        values = {}
        for name, p in self._schema.items():
            raw = overrides.get(name, p.default)
            try:
                values[name] = p.check(raw)
            except config.ParameterError as exc:
                raise StartupError(str(exc)) from None
            if p.kind == "double_array" and not values[name]:
                # An empty list has no inferable type: declare the type, then set the value.
                self.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                       _descriptor(p, read_only=False), ignore_override=True)
                self.set_parameters([Parameter(name, Parameter.Type.DOUBLE_ARRAY, [])])
                fixed = _descriptor(p)
                fixed.type = Parameter.Type.DOUBLE_ARRAY.value   # set_descriptor checks it
                self.set_descriptor(name, fixed)
            else:
                self.declare_parameter(name, _to_ros(p, values[name]), _descriptor(p),
                                       ignore_override=True)
        self._refuse_typos(schema_name or node_name)
        # What is left unknown came from a '/**' section, shared with other nodes (of other
        # packages, too): said, not refused.
        unknown = sorted(n for n in set(overrides) - rclpy_own
                         if all(config.is_foreign(n, other) for other in config.SCHEMAS))
        if unknown:
            self.get_logger().warning(f"ignoring parameters this node does not have: "
                                      f"{', '.join(unknown)}")
        self.values = values
        self._steady = Clock(clock_type=STEADY)
        self._throttle: dict[str, float] = {}
        #: The processes of the nodes that publish what we take (:meth:`note_peer_processes`).
        self.peer_processes: dict[tuple[str, str], set[int]] = {}
        self._sim_tick = ClockMsg()         # reused by set_sim_time
        self._stamp = ClockMsg().clock      # reused by set_sim_time_ns
        #: Set when the node ends with the rest of its graph (the run is over): it then leaves
        #: after the nodes before it (wait_for_predecessors).
        self.leaving_with_graph = False
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _refuse_typos(self, schema_name: str) -> None:
        """A StartupError for a name this node does not have, given to it by name: in a
        section of a ``--params-file`` keyed by its name (as ``simulate`` refuses it,
        :func:`uw_manipulator.schema.check_own_sections`), or by ``-p`` (``name:=v`` or
        ``node:name:=v``).  rclpy merges every matching section into one set of overrides,
        so the sections are read again from the process's arguments."""
        fqn = self.get_fully_qualified_name()
        files, given = ros_parameter_arguments(PROCESS_ARGS, fqn)
        for path in files:
            try:
                sections = config.load_yaml([path])
            except (config.ParameterError, OSError):
                continue            # rcl read it (or said why): nothing more to learn here
            try:
                config.check_own_sections(sections, schema_name, fqn)
            except config.ParameterError as exc:
                raise StartupError(str(exc)) from None
        for name in given:
            if config.is_foreign(name, schema_name):
                raise StartupError(config.unknown_parameter(name, schema_name, "-p"))

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for prm in params:
            if prm.name == "use_sim_time":
                continue
            spec = self._schema.get(prm.name)
            if spec is None:
                return SetParametersResult(successful=False,
                                           reason=f"'{prm.name}' is not a parameter of "
                                                  f"{self.get_name()}")
            if not spec.runtime:
                # Read-only (_descriptor), so rclpy refuses them before this call; this holds
                # should a parameter ever be declared otherwise.
                return SetParametersResult(
                    successful=False,
                    reason=f"'{prm.name}' cannot change while {self.get_name()} runs; restart "
                           "the node with the new value")
            try:
                changes[prm.name] = spec.check(_from_ros(prm.value))
            except config.ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            new = dict(self.values, **changes)
            try:
                self.apply_runtime(new, changes)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            self.values = new
            self.get_logger().info("parameters changed: " + ", ".join(
                f"{k}={v}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    def apply_runtime(self, values: dict, changes: dict) -> None:
        """Apply runtime-safe changes; subclasses override.  Raise ValueError to refuse."""

    def on_shutdown(self) -> None:
        """Last words before the node is destroyed (flush files, log a summary)."""

    def note_peer_processes(self, fresh: bool = False) -> None:
        """Note which processes the publishers of our subscriptions' topics run in, while the
        graph view shows them, so that a predecessor killed, or whose departure discovery
        loses, counts as gone once its processes have ended (:meth:`wait_for_predecessors`).
        ``fresh``: forget the earlier notes first (a plant started again is another process).
        """
        try:
            seen = _peers.publisher_processes(self, {s.topic_name for s in self.subscriptions})
        except Exception as exc:  # the view is an aid here, never a reason to fail
            self.warn_throttled("peers", f"could not look at the publishers' processes: {exc}")
            return
        if fresh:
            self.peer_processes.clear()
        for key, pids in seen.items():
            self.peer_processes.setdefault(key, set()).update(pids)

    def warn_throttled(self, key: str, message: str, period: float = 1.0) -> None:
        """Log ``message`` at most once per ``period`` wall seconds for ``key``."""
        now = time.monotonic()
        if now - self._throttle.get(key, -1e9) >= period:
            self._throttle[key] = now
            self.get_logger().warning(message)

    def signal_ready_when_connected(self, subscriptions, what: str, publishers=(),
                                    at_least=()) -> None:
        """Publish ``True`` once on the latched ``~/ready`` when every subscription has a
        matched publisher and every one of ``publishers`` has matched every subscription the
        graph shows on its topic, and at least the matching number of ``at_least`` (default
        0), so a lockstep plant can wait for this node (``wait_for``).

        The second half matters for a recorder started before us: a volatile message sent
        before our writer has matched its reader never reaches the bag, whatever the
        recorder's own ready flag says (that one proves only its reader side), and our graph
        view may not show the recorder yet either; ``at_least`` closes that gap."""
        self._ready_pub = self.create_publisher(Bool, "~/ready", LATCHED_QOS)
        subs = list(subscriptions)
        pubs = list(publishers)
        least = list(at_least) + [0] * (len(pubs) - len(at_least))

        def check():
            if all(s.get_publisher_count() >= 1 for s in subs) and all(
                    self.reaches_graph(p, n) for p, n in zip(pubs, least)):
                self._ready_pub.publish(Bool(data=True))
                self.note_peer_processes()
                self.get_logger().info(f"connected: {what}")
                self.destroy_timer(timer)
        timer = self.wall_timer(0.02, check)

    def follow_plant(self, on_finished) -> None:
        """Call ``on_finished()`` once the plant announces the end of its run (latched
        ``plant/finished``), if ``stop_with_plant`` is set."""
        if not self.values.get("stop_with_plant", False):
            return

        def on_msg(msg: Bool):
            if msg.data:
                self.leaving_with_graph = True
                self.note_peer_processes()      # the nodes before us are still there
                on_finished()
        self.finished_sub = self.create_subscription(Bool, names.plant_finished_relative(),
                                                     on_msg, LATCHED_QOS)

    def older_from_a_second_source(self, sub, t_ns: int, last_ns: int, what: str) -> bool:
        """Whether a message of ``sub`` stamped ``t_ns``, before the last one taken
        (``last_ns``), is to be ignored: it would start a new run, but ``sub`` has another
        publisher too.  A plant started again sends its first tick after ours has left; one
        that comes while ours is still there is another graph's plant, which refuses itself
        within moments (:meth:`watch_single_source` ends us if it stays).  Taken as a new run,
        its tick 0 reset the trajectory and controller of the graph that was there first,
        which then never stepped again."""
        n = sub.get_publisher_count()
        if n <= 1:
            return False
        self.warn_throttled(f"second:{sub.topic_name}", (
            f"ignored {what} at t={t_ns / 1e9:.6f} s on {sub.topic_name}, before the last one "
            f"(t={last_ns / 1e9:.6f} s), while {n} publishers share it: another graph's "
            "plant, not ours started again"))
        return True

    def watch_single_source(self, sub, what: str) -> None:
        """End the node (exit 1) when ``sub`` has had more than one publisher for
        ``SOLE_SOURCE_GRACE_S``: two graphs on one ROS domain would otherwise mix their data
        unnoticed.  (A plant started by hand beside a running graph refuses itself at once; the
        grace lets the graph that was there first go on.)"""
        since = []

        def check():
            infos = self.get_publishers_info_by_topic(sub.topic_name)
            if len(infos) <= 1:
                since.clear()
                return
            if not since:
                since.append(time.monotonic())
            if time.monotonic() - since[0] >= SOLE_SOURCE_GRACE_S:
                raise NodeFinished(
                    1, f"error: {what} from {len(infos)} publishers on {sub.topic_name} "
                       f"({publisher_names(infos)}): another graph shares ROS_DOMAIN_ID "
                       f"{self.context.get_domain_id()}; give each graph its own domain")
        self.wall_timer(SOURCE_CHECK_S, check)

    def subscribers_reached(self, pub, at_least: int = 0) -> tuple[int, int]:
        """(matched, shown) for publisher ``pub``: the subscriptions its writer has matched and
        those the graph shows on its topic (at least ``at_least``).  A subscriber's match of our
        writer does not prove ours of it, and a volatile message sent before that never
        reaches it."""
        return (pub.get_subscription_count(),
                max(at_least, self.count_subscribers(pub.topic_name)))

    def reaches_graph(self, pub, at_least: int = 0) -> bool:
        """Whether ``pub`` has matched every subscription the graph shows on its topic."""
        matched, shown = self.subscribers_reached(pub, at_least)
        return matched >= shown

    def take_over_sim_clock(self) -> None:
        """Feed this node's ROS clock from sim times the node handles anyway.

        rclpy's TimeSource subscribes to /clock for every node with ``use_sim_time``.  For the
        plant (which makes /clock), the trajectory and the recorder (which subscribe to it) and
        a controller (whose states carry the stamp of the tick they belong to) that is one more
        delivery and one more wake-up per step, and deliveries are what a lockstep step costs.
        The node then calls :meth:`set_sim_time` with each tick's time.  ``use_sim_time`` keeps
        its meaning; switching it on at runtime brings rclpy's subscription back.
        """
        ts = getattr(self, "_time_source", None)
        sub = getattr(ts, "_clock_sub", None)
        if sub is not None:
            self.destroy_subscription(sub)
            ts._clock_sub = None

    def set_sim_time(self, stamp) -> None:
        """Advance this node's ROS clock to ``stamp`` (builtin_interfaces/Time) when
        use_sim_time is on."""
        ts = self._time_source
        if ts.ros_time_is_active:
            self._sim_tick.clock = stamp
            ts.clock_callback(self._sim_tick)

    def set_sim_time_ns(self, t_ns: int) -> None:
        """:meth:`set_sim_time` for a time in integer ns."""
        if self._time_source.ros_time_is_active:
            set_stamp(self._stamp, t_ns)
            self.set_sim_time(self._stamp)

    def report_status(self, pub, aspect: str, level, message: str) -> None:
        """Publish one DiagnosticStatus ``<node>: <aspect>`` on ``pub`` (/diagnostics), logged
        as a warning unless OK, before it goes out (who sees the status finds the line)."""
        if level != DiagnosticStatus.OK:
            self.get_logger().warning(message)
        status = DiagnosticStatus(level=level, name=f"{self.get_name()}: {aspect}",
                                  message=message, hardware_id="uw_manipulator")
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        pub.publish(arr)

    def wait_for_predecessors(self, timeout: float, serve=None, give_up=None,
                              grace: float | None = None) -> None:
        """Wait (at most ``timeout`` wall s) until the nodes of our namespace that leave a graph
        before us (:data:`uw_manipulator.names.STOP_ORDER`) are gone from the graph.

        Fast DDS's participant deletion (``set_listener(nullptr)`` in ``destroy_node``) waits for
        any discovery callback in flight while holding the lock that callback needs
        (eProsima/Fast-DDS#6513): a node deleting its participant while a peer leaves can spin
        for ever.  Leaving one after the other, each once the departure before it has been
        seen, keeps such callbacks out of the way: for a run that ends by itself (the plant's
        ``finished``) and, with ``grace``, after a stop signal (:func:`~uw_manipulator.nodes.
        _spin.follow_out`: a graph signalled at once, as by Ctrl-C on ``ros2 launch``, leaves in
        order; a node stopped alone waits ``grace`` s at most for peers that stay).
        ``uw-manipulator run`` stops a graph in this order itself, so its nodes find their
        predecessors gone.  A node that was killed stays in the graph until its lease ends
        (20 s): ``give_up()`` ends the wait early."""
        rank = names.stop_rank(self.get_name())
        if not rank:
            return
        ns = self.get_namespace()

        def before_us(name, namespace):
            r = names.stop_rank(name)
            return namespace == ns and r is not None and r < rank

        def lost(name, namespace, why):
            print(f"[{self.get_name()}] {full_name(name, namespace)}: {why}: not waited for",
                  flush=True)
        self.note_peer_processes()
        leaving = _spin.unless_hollow(self, before_us, say=lost,
                                      processes=self.peer_processes)
        if grace is None:
            timed_out = not _spin.wait_until_gone(self, leaving, timeout, DEPARTURE_SETTLE_S,
                                                  serve, give_up) and not (give_up and give_up())
        else:
            timed_out = _spin.follow_out(self, leaving, grace, timeout, DEPARTURE_SETTLE_S,
                                         serve, give_up) == "timeout"
        if timed_out:
            # Rare (about one run in 100): the log says whose departure never showed.
            left = sorted(full_name(n, n_ns) for n, n_ns in
                          self.get_node_names_and_namespaces() if before_us(n, n_ns))
            print(f"[{self.get_name()}] still in the graph {timeout:g} s after the end: "
                  + (", ".join(left) if left else "none, but they left only just before"),
                  flush=True)

    def wait_for_acks(self, timeout: float, serve=None, give_up=None) -> dict[str, str]:
        """Wait up to ``timeout`` wall seconds in all until every reliable subscriber has
        acknowledged what this node published; the topics still unacknowledged, each with why
        the wait for it ended (:data:`ACK_TIMED_OUT`, :data:`ACK_GIVEN_UP`, :data:`ACK_GONE`).

        Returns at once when everything is acknowledged already (the normal end of a run); only
        a subscriber that really lags (a frozen recorder) makes it wait, or one that died
        (killed: it stays matched until its lease ends, 20 s).  A node that exits right after
        its last publish would take with it whatever a lagging subscriber had not received
        yet: a reliable writer resends only while it lives.  The wait ends too once every topic
        still unacknowledged has a reliable subscriber whose process has gone (:mod:`._peers`;
        looked at after :data:`ACK_GONE_READER_S`, by which live subscribers have acknowledged
        unless frozen: which subscriber holds a topic up is not known, and a frozen one sharing
        the topic with a dead one then misses what it had not received).  ``serve()``, called
        between checks, keeps the node's services answering meanwhile; the wait ends early once
        ``give_up()`` is true.
        """
        start = time.monotonic()
        end = start + timeout
        pending = list(self.publishers)
        slice_ = Duration(nanoseconds=1_000_000)
        gone: set[str] = set()
        look_at = start + ACK_GONE_READER_S
        why = ACK_TIMED_OUT
        while pending:
            still = []
            for pub in pending:
                try:
                    if not pub.wait_for_all_acked(slice_):
                        still.append(pub)
                except Exception:  # destroyed meanwhile: nothing to wait for
                    continue
            pending = still
            now = time.monotonic()
            if pending and now >= look_at:
                look_at = now + ACK_LOOK_AGAIN_S
                try:
                    gone |= _peers.topics_with_gone_readers(
                        self, {p.topic_name for p in pending} - gone)
                except Exception as exc:  # an aid only: the wait goes on as before
                    self.warn_throttled("peers", f"could not look at the subscribers: {exc}")
                if gone and all(p.topic_name in gone for p in pending):
                    why = ACK_GONE
                    break
            if not pending or now >= end:
                break
            if give_up is not None and give_up() and now - start >= ACK_MIN_S:
                why = ACK_GIVEN_UP
                break
            if serve is not None:
                serve()
        return {p.topic_name: ACK_GONE if p.topic_name in gone else why for p in pending}

    def wall_timer(self, period: float, callback):
        """A timer on the steady clock (sim time may not advance while we wait)."""
        return self.create_timer(period, callback, clock=self._steady)


class HeldUntilMatched:
    """A publisher whose messages wait until its writer has matched a subscriber.

    A lockstep output sent before our writer knows its reader is lost for good (volatile
    durability), and the plant then waits for a reply that never comes.  In a graph started by
    hand the plant starts once *it* sees every node, which says nothing of the matches between
    the others: the first reference or command can go out too early.  Messages are held, in
    order, until the writer has matched a subscription, then sent; from then on
    :meth:`publish` is the publisher's own.  (One match, not every subscriber the graph shows:
    a subscriber with an incompatible QoS, say a latched ``ros2 topic echo``, never matches
    and must not silence the node; a graph with a recorder waits for ready flags anyway.)

    Parameters
    ----------
    node : SchemaNode
        The node that owns ``pub`` (its wall timers retry).
    pub : rclpy.publisher.Publisher
        The output.
    """

    RETRY_S = 0.005
    MAX_HELD = 1000          # the oldest go first if nobody ever subscribes

    def __init__(self, node: "SchemaNode", pub):
        self.node, self.pub = node, pub
        self.open = False
        self.held: list = []
        self._timer = None

    def publish(self, msg) -> None:
        if self.open or self._matched():
            self.pub.publish(msg)
            return
        self.held.append(copy.deepcopy(msg))     # the caller reuses its message object
        del self.held[:-self.MAX_HELD]
        if self._timer is None:
            self._timer = self.node.wall_timer(self.RETRY_S, self._matched)

    def _matched(self) -> bool:
        if self.pub.get_subscription_count() >= 1:
            self.open = True
            for held in self.held:
                self.pub.publish(held)
            self.held.clear()
            if self._timer is not None:
                self.node.destroy_timer(self._timer)
                self._timer = None
        return self.open


def lower_priority(nice: int) -> None:
    """Add ``nice`` to the niceness of every thread of this process (after start-up: the
    imports and the participant, on which a graph's first step waits, run at full priority).

    On Linux a niceness belongs to a thread, and ``os.nice`` changes only the caller's: Fast
    DDS's receive and event threads, started with the participant, would stay at full
    priority (a recorder's receive thread is a quarter of its CPU).  Threads started later
    inherit the niceness of the thread that starts them."""
    if nice <= 0:
        return
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:               # no /proc: the process's niceness, as POSIX has it
        tids = []
    if not tids:
        try:
            os.nice(nice)
        except OSError:           # not allowed here: the node runs as it is
            pass
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid,
                           min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
        except OSError:           # ended meanwhile, or not allowed: that thread as it is
            pass


#: The command-line arguments of this process's node (``run_node``'s), for what rclpy keeps to
#: itself: which parameter file sections and ``-p`` names were meant for the node by name.
PROCESS_ARGS: list[str] = []


def ros_parameter_arguments(argv, fqn: str) -> tuple[list[str], list[str]]:
    """The ``--params-file`` paths and the names of the ``-p``/``--param`` entries meant for
    the node ``fqn`` (``name:=value``, or ``node:name:=value`` whose ``node`` rcl applies to
    it, as a file's section key) in ``--ros-args`` blocks of ``argv``."""
    files, names_ = [], []
    inside = False
    it = iter(argv)
    for arg in it:
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside and arg == "--params-file":
            files.append(next(it, ""))
        elif inside and arg in ("-p", "--param"):
            target, _, _ = next(it, "").partition(":=")
            who, sep, param = target.rpartition(":")
            if not sep or config.applies_to(who, fqn):
                names_.append(param)
    return [f for f in files if f], [n for n in names_ if n]


def run_node(factory, args=None, name: str | None = None, signal_code: int = 0,
             error_prefix: str | None = None) -> int:
    """The Jazzy init / spin / shutdown idiom, with exit codes.

    0 after a normal finish, ``signal_code`` after SIGINT/SIGTERM (0 for a node; a command
    that runs a node in its own process, as ``uw-manipulator replay`` does, gives 130), 1 for
    a start-up error or a :class:`NodeFinished` with code 1.  Errors print one line on
    stderr, after ``error_prefix`` (default ``[<node name>] ``; a command running the node
    gives its own name, as its other errors do).  Signals are taken by
    :class:`~uw_manipulator.nodes._spin.SignalStop`, so the node is always torn down by this
    thread alone, after the callback it was in has finished.
    A node may define ``after_round()``, run after every wait of its loop.
    """
    if _boot.stopping():
        # A stop during the imports whose SystemExit an import swallowed (reported as an
        # ImportError and fallen back from): it still stands, and no node is built.
        return 0
    stop = _spin.SignalStop()
    PROCESS_ARGS[:] = sys.argv if args is None else args
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = loop = None
    code = 0
    signalled = False               # the loop ended because of a stop signal
    try:
        node = factory()
        lower_priority(node.values.get("nice", 0))
        # What start-up made (rclpy, the node and its entities) lives as long as the node:
        # frozen, the run's garbage collections walk only the objects the run makes.  The
        # collector is on from here (_boot turned it off for the imports).
        gc.freeze()
        gc.enable()
        loop = _spin.WaitLoop(node, stop)
        loop.spin(getattr(node, "after_round", None))
        signalled = True
    except StartupError as exc:
        name = name or getattr(factory, "NODE_NAME", "node")
        prefix = f"[{name}] " if error_prefix is None else error_prefix
        print(f"{prefix}error: {exc}", file=sys.stderr, flush=True)
        code = 1
    except NodeFinished as fin:
        code = fin.code
        if str(fin):
            stream = sys.stderr if code else sys.stdout
            print(f"[{node.get_name() if node else 'node'}] {fin}", file=stream, flush=True)
    except KeyboardInterrupt:           # a signal while the node was being built
        code = 0
        signalled = True
    except Exception:
        traceback.print_exc()
        code = 1
    finally:
        gc.enable()                     # also when the node's start ended in an error
        if node is not None:
            code = _teardown(node, loop, code, stop, signalled)
        rclpy.try_shutdown()
    return signal_code if signalled and code == 0 else code


def slow_teardown(name: str, phases, limit: float = SLOW_TEARDOWN_S,
                  stage: str = "teardown") -> str | None:
    """A line saying where a ``stage`` longer than ``limit`` s went, else None: ``phases`` are
    ``(what, start)`` in order, the last one's start being the end (monotonic s).  A rare slow
    stop (3.6 s once in a soak of 50, the eighth session's too) is told that way."""
    total = phases[-1][1] - phases[0][1]
    if total <= limit:
        return None
    return (f"[{name}] {stage} took {total:.2f} s: "
            + ", ".join(f"{what} {t1 - t0:.2f} s"
                        for (what, t0), (_, t1) in zip(phases, phases[1:])))


def _teardown(node: SchemaNode, loop, code: int, stop: _spin.SignalStop,
              signalled: bool) -> int:
    """The nodes before us gone, clean-up, acknowledgements (services answered all along), then
    the node's entities.  ``signalled``: a stop signal ended the node."""
    serve = loop.serve_services if loop is not None else None
    stop.tearing_down()
    # A stop signal beyond the one that ended the loop (any, for a node that finished by
    # itself; a second after a Ctrl-C, whenever it came) means: do not wait for other nodes
    # any longer.  Counted, not timed: the watcher thread may count the first one late.
    asked = 1 if signalled else 0

    def insisted() -> bool:
        return stop.count > asked
    phases = [("predecessors", time.monotonic())]
    if node.leaving_with_graph:
        node.wait_for_predecessors(PREDECESSOR_TIMEOUT_S, serve, insisted)
    elif signalled:
        node.wait_for_predecessors(PREDECESSOR_TIMEOUT_S, serve, insisted,
                                   grace=SIGNALLED_GRACE_S)
    phases.append(("clean-up", time.monotonic()))
    try:
        node.on_shutdown()
    except Exception as exc:  # a failing clean-up must not hide the exit status
        print(f"[{node.get_name()}] error during shutdown: {exc}", file=sys.stderr, flush=True)
        code = code or 1
    phases.append(("acknowledgements", time.monotonic()))
    missing = node.wait_for_acks(ACK_TIMEOUT_S, serve, insisted)
    phases.append(("", time.monotonic()))
    slow = slow_teardown(node.get_name(), phases)
    if slow:
        print(slow, flush=True)
    for why in dict.fromkeys(missing.values()):
        topics = ", ".join(t for t, w in missing.items() if w == why)
        print(f"[{node.get_name()}] not acknowledged by every subscriber ({why}): {topics}",
              file=sys.stderr, flush=True)
    # Insurance: should rclpy's teardown ever block, end with a traceback (exit 1) rather
    # than hang the graph's stop.  It covers destroying the node (which deletes the DDS
    # participant) and rclpy's shutdown, nothing after: armed over the interpreter's exit too,
    # it once turned a finished teardown's exit 0 into 1 on a loaded machine.
    faulthandler.dump_traceback_later(TEARDOWN_GUARD_S, exit=True)
    name = node.get_name()
    steps = [("the last requests", time.monotonic())]
    try:
        if serve is not None:
            serve()             # the last requests that reached us get their answer
        steps.append(("the services", time.monotonic()))
        for srv in list(node.services):
            node.destroy_service(srv)
        steps.append(("the wait set", time.monotonic()))
        if loop is not None:
            loop.destroy()
        steps.append(("the node", time.monotonic()))
        node.destroy_node()
        steps.append(("rclpy's shutdown", time.monotonic()))
        rclpy.try_shutdown()
        steps.append(("", time.monotonic()))
    finally:
        faulthandler.cancel_dump_traceback_later()
    slow = slow_teardown(name, steps, stage="destroying")
    if slow:
        print(slow, flush=True)
    return code
