"""``plant``: integrates the arm (MODEL.md) and publishes ``/clock`` and ``/joint_states``.

Lockstep (default): publish the state for t_k, wait for exactly one command, hold it over one
period (ZOH), integrate to t_{k+1}; deterministic and equal to ``uw-manipulator simulate``.
Realtime: step on a wall timer at 1/dt with the latest valid command held.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from uw_manipulator import config, names
from uw_manipulator.bag.logtime import cdr_stamp_ns
from uw_manipulator.bag.loss import sequence_number
from uw_manipulator.serialized import MalformedMessage
from uw_manipulator.nodes._common import (CLOCK_TOPIC, CMD_TOPIC, DATA_QOS, LATCHED_QOS,
                                          NAME_DISCOVERY_S, REF_TOPIC, SOLE_SOURCE_GRACE_S,
                                          STATE_TOPIC, NodeFinished, SchemaNode, StartupError,
                                          command_message, encoder, fixed_reader, name_unknown,
                                          publisher_names, publisher_node, run_node,
                                          state_message)
from uw_manipulator.simtime import set_stamp, steps_for
from uw_manipulator.simulator import PlantStepper

BREAKDOWN_ROWS = ("drag", "added_mass", "net_weight")
LATENCY_WINDOW = 100000
#: Grace period after the graph looks complete when no ready flags are awaited (a hand-made
#: graph); with ``wait_for`` the flags make it safe to start at once.
SETTLE_S = 0.2
#: How often the plant looks at the graph before the first step, and while it runs (wall s).
STARTUP_POLL_S = 0.01
#: A plant still waiting for its graph this long after it came up says what it waits for, in
#: its log and on /diagnostics, and again whenever that changes (looked at every
#: STARTUP_REPORT_POLL_S); ``startup_timeout`` only ends the wait (wall s).
STARTUP_REPORT_S = 2.0
STARTUP_REPORT_POLL_S = 0.5
WATCH_S = 0.05
#: A state held for the recorder this long is reported on /diagnostics (wall s); holding it
#: longer than ``command_timeout`` ends the run (the recorder no longer takes anything).
HOLD_REPORT_S = 0.5


def participant(info) -> bytes:
    """The DDS participant of a graph endpoint (``TopicEndpointInfo``): its GID's GUID
    prefix."""
    return bytes(info.endpoint_gid[:12])


def breakdown_msg(rows) -> Float64MultiArray:
    """Rows × joints matrix as a labelled Float64MultiArray."""
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label="component", size=len(rows), stride=2 * len(rows)),
                    MultiArrayDimension(label="joint", size=2, stride=2)]
    return m


class PlantNode(SchemaNode):
    NODE_NAME = "plant"

    def __init__(self):
        super().__init__("plant")
        v = self.values
        try:
            self.model = config.build_plant(v)
            self.stepper = PlantStepper(self.model, v["dt"], v["substeps"] or None,
                                        config.initial_state(v))
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        self.n_steps = steps_for(v["duration"], self.stepper.dt) if v["duration"] > 0 else None
        self.lockstep = v["mode"] == "lockstep"
        self.tau = np.zeros(2)          # torque held over the current step
        # Compile every kernel the loop calls now, not during the first (timed) steps.
        self.stepper.warm_up()
        self.model.torque_breakdown(self.stepper.x[:2], self.stepper.x[2:], self.tau)
        self.last_valid = np.zeros(2)
        self.rejected = 0
        self.dropped = 0                # lockstep commands not asked for (asked_for)
        self.last_cmd_seq: int | None = None
        self.contested_since: float | None = None
        self.fresh = False              # a valid command arrived since the last state
        self.stale_steps = 0
        # Command latencies (s) of the last LATENCY_WINDOW steps: bounded for long runs.
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.t_sent = 0.0
        self.waiting = False
        self.started = False
        self.ready_since = None
        self.intruder_since: float | None = None
        self.foreign_clock_sub = None
        self.foreign_clock_ns = -1      # the latest /clock tick another plant was seen to send
        # When each plant began stepping (wall ns, this host's clock; ~/stats carries ours):
        # the later of two is the newcomer.
        self.stepping_since_ns: int | None = None
        self.foreign_since_ns: int | None = None
        self.foreign_stats_sub = None
        self.t_start_wall = time.monotonic()
        self.next_marker_ns = 0

        self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, DATA_QOS)
        self.state_pub = self.create_publisher(JointState, STATE_TOPIC, DATA_QOS)
        self.breakdown_pub = self.create_publisher(Float64MultiArray, names.TORQUE_BREAKDOWN,
                                                   DATA_QOS)
        # The data QoS (not depth 10): a recorder that lags behind still gets every marker.
        self.marker_pub = self.create_publisher(MarkerArray, names.MARKERS, DATA_QOS)
        # Latched: whoever looks late (a progress monitor, a recorder) still gets the latest.
        self.stats_pub = self.create_publisher(DiagnosticStatus, names.STATS, LATCHED_QOS)
        # The orderly end of a run: latched, so a node that looks late still learns it.
        self.finished_pub = self.create_publisher(Bool, names.FINISHED, LATCHED_QOS)
        # The plant does not subscribe to references; it only looks whether a trajectory is
        # there, on the name a node of its namespace would use.
        self.ref_topic = self.resolve_topic_name(REF_TOPIC)
        # Commands taken serialized: two numbers read from the bytes (uw_manipulator.serialized)
        # instead of a message object, on the lockstep critical path.
        self.cmd_sub = self.create_subscription(Float64MultiArray, CMD_TOPIC, self.on_command,
                                                DATA_QOS, raw=True)
        self.pending_ready = {t for t in v["wait_for"] if t}
        # A recorder we wait for subscribes to every output of ours; its ready flag proves
        # only its readers' side of each match, and the graph view may not show it yet, so
        # each output must have matched it too (a /clock tick the trajectory never saw, or a
        # first breakdown missing from the bag, otherwise).
        recorder_flags = [t for t in self.pending_ready
                          if t.rstrip("/").split("/")[-2:-1] == [names.RECORDER]]
        self.recorders = len(recorder_flags)
        # Back-pressure: the latest tick each recorder has taken (its ~/recorded, -1 before
        # the first); a state more than max_recorder_lag steps ahead of the slowest waits.
        lag = v["max_recorder_lag"]
        self.max_lag_ns = lag * self.stepper.dt_ns if self.lockstep and lag > 0 else None
        self.recorded_ns: dict[str, int] = {}
        self.slowest_ns: int | None = None   # min of recorded_ns over the recorders heard from
        self.held_since: float | None = None
        self.hold_reported = False
        self.holds = 0                  # states held for the recorder, and for how long (s)
        self.held_s = 0.0
        self.recorded_subs = []
        if self.max_lag_ns is not None:
            for flag in recorder_flags:
                topic = names.beside(flag, names.RECORDED)
                self.recorded_ns[topic] = -1
                self.recorded_subs.append(self.create_subscription(
                    Clock, topic, lambda m, t=topic: self.on_recorded(t, m), LATCHED_QOS,
                    raw=True))
        for topic in self.pending_ready:
            self.create_subscription(Bool, topic, lambda m, t=topic: self.on_ready(t, m),
                                     LATCHED_QOS)
        # What the controllers report (a state held without its reference): the reason a
        # command does not come, for the timeout message.
        self.reports: dict[str, DiagnosticStatus] = {}
        self.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self.on_diagnostics, 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.waiting_report: str | None = None      # what the last start-up report said
        self.next_report = 0.0
        self.take_over_sim_clock()      # the plant makes /clock: no need to read it back
        # Sent as bytes, a template's numbers rewritten at every step (_common.encoder).
        self._clock_bytes = encoder(Clock())
        self._state_bytes = encoder(state_message())
        # Commands read fast when laid out as a controller of ours sends them.
        self._read_command = fixed_reader(command_message())
        breakdown = breakdown_msg(BREAKDOWN_ROWS)
        breakdown.data = [0.0] * (2 * len(BREAKDOWN_ROWS))
        self._breakdown_bytes = encoder(breakdown)
        # The kernel writes the six values straight into this array.
        self._breakdown_values = np.zeros(2 * len(BREAKDOWN_ROWS))
        self.next_breakdown_ns = 0
        self.watchdog = self.wall_timer(STARTUP_POLL_S, self.on_watchdog)
        self.stats_timer = self.wall_timer(v["stats_period"], self.publish_stats) \
            if v["stats_period"] > 0 else None
        self.rt_timer = None
        self.get_logger().info(
            f"{v['mode']} plant, dt={self.stepper.dt:g} s, {self.stepper.substeps} RK4 "
            f"substeps, duration={v['duration']:g} s; waiting for a controller on "
            f"{self.cmd_sub.topic_name}")

    # -- start-up -------------------------------------------------------------------------
    def on_ready(self, topic: str, msg: Bool):
        if msg.data:
            self.pending_ready.discard(topic)

    def clock_reaches(self) -> tuple[int, int]:
        """(matched, needed) subscribers of our /clock: every one the graph shows, at least the
        trajectory (which never answers step 0 if it misses tick 0) and the recorder."""
        return self.subscribers_reached(self.clock_pub, at_least=1 + self.recorders)

    def graph_ready(self) -> bool:
        n_cmd = self.cmd_sub.get_publisher_count()
        return (not self.pending_ready
                and (n_cmd == 1 if self.lockstep else n_cmd >= 1)
                and not self.short_of_subscribers()
                and self.reaches_graph(self.clock_pub, at_least=1 + self.recorders)
                and self.count_publishers(self.ref_topic) >= 1
                # Every state and our ~/ topics reach each subscriber (a recorder, a test
                # probe) from the first step on.
                and self.reaches_graph(self.state_pub)
                and self.reaches_graph(self.breakdown_pub, self.recorders)
                and self.reaches_graph(self.marker_pub, self.recorders)
                and (not self.lockstep or not self.deaf_sources())
                # Matched to each recorder's ~/recorded before the first step: a recorder that
                # stalls early (a test froze one) must still be heard from to hold the plant.
                and not self.unheard_recorders())

    def unheard_recorders(self) -> list[str]:
        """The ``~/recorded`` topics of awaited recorders our subscription has no writer on."""
        return [s.topic_name for s in self.recorded_subs if s.get_publisher_count() < 1]

    def short_of_subscribers(self) -> list[str]:
        """The publishers with fewer subscriptions than their parameter asks for before the
        first step (``startup_subscribers`` on the states, ``stats_subscribers`` on
        ``~/stats``), each as "n of m expected subscribers on TOPIC"."""
        out = []
        for pub, param in ((self.state_pub, "startup_subscribers"),
                           (self.stats_pub, "stats_subscribers")):
            n, want = pub.get_subscription_count(), self.values[param]
            if n < want:
                out.append(f"{n} of {want} expected subscribers on {pub.topic_name}")
        return out

    def deaf_sources(self) -> list[str]:
        """Nodes that publish our commands (references) but do not show a subscription to our
        states (ticks) yet: what a lockstep plant waits for, with ready flags too (a flag
        proves only its reader's side of each match; a soak run with an extra state subscriber
        started with the controller's reader unmatched and lost state 0).  A ``ros2 topic pub``
        of commands cannot drive a lockstep plant anyway: it answers no state.

        Discovery announces a node's endpoints one by one, so a controller's command writer can
        be seen before its state reader; counting readers alone then lets another subscriber
        of the states (``ros2 topic echo``, rqt) stand in for it, and the first state is lost
        to the controller.  A writer and a reader of the same DDS participant (the first 12
        bytes of their GIDs, the GUID prefix) belong to the same process, whose node it is;
        that is known as soon as the endpoints are, where node names come later (waiting for
        them cost a run's start-up about 0.3 s).  Failing that, by node name; a node whose name
        discovery has not brought yet counts as deaf."""
        out = []
        for their, ours in ((self.cmd_sub.topic_name, self.state_pub.topic_name),
                            (self.ref_topic, self.clock_pub.topic_name)):
            infos = self.get_subscriptions_info_by_topic(ours)
            readers = {publisher_node(i) for i in infos}
            participants = {participant(i) for i in infos}
            for info in self.get_publishers_info_by_topic(their):
                if participant(info) in participants:
                    continue
                node = publisher_node(info)
                if name_unknown(node) or node not in readers:
                    out.append(f"{node} publishes {their} but does not subscribe {ours}")
        return out

    def on_watchdog(self):
        now = time.monotonic()
        self.check_sole_source()
        if self.lockstep:
            self.check_sole_controller(now)
        if not self.started:
            if self.graph_ready():
                self.ready_since = self.ready_since or now
                settle = 0.0 if any(self.values["wait_for"]) else SETTLE_S
                if now - self.ready_since >= settle:
                    self.start()
            else:
                self.ready_since = None
                if now - self.t_start_wall > self.values["startup_timeout"]:
                    raise NodeFinished(1, "error: " + self.missing_description())
                if now - self.t_start_wall >= STARTUP_REPORT_S and now >= self.next_report:
                    self.next_report = now + STARTUP_REPORT_POLL_S
                    self.report_waiting(self.missing_description())
            return
        if self.lockstep:
            if self.held_since is not None:
                self.check_hold(now)
            if self.waiting and now - self.t_sent > self.values["command_timeout"]:
                raise NodeFinished(
                    1, f"error: no command for the state at t={self.stepper.t:.6f} s (step "
                       f"{self.stepper.k}) within command_timeout={self.values['command_timeout']}"
                       f" s; {self.missing_description()}")

    def check_sole_controller(self, now: float) -> None:
        """End with exit 1 when our command topic has had more than one publisher for
        ``controller_grace`` (wall s): lockstep needs exactly one controller.

        Not at once: a second graph started beside ours (by hand, or ``ros2 launch``) shows
        its controller as soon as discovery does, and its plant refuses itself moments later,
        upon which its launcher ends the rest of it.  Meanwhile a plant that is stepping takes
        only the commands that continue its controller's sequence numbers (:meth:`on_command`);
        one that is not does not start."""
        n_pub = self.cmd_sub.get_publisher_count()
        if n_pub <= 1:
            self.contested_since = None
            return
        self.contested_since = self.contested_since or now
        if now - self.contested_since >= self.values["controller_grace"]:
            infos = self.get_publishers_info_by_topic(self.cmd_sub.topic_name)
            raise NodeFinished(1, f"error: {n_pub} publishers on {self.cmd_sub.topic_name} "
                                  f"({publisher_names(infos)}); lockstep needs exactly one "
                                  "controller (another graph may share ROS_DOMAIN_ID "
                                  f"{self.context.get_domain_id()}: give each graph its own)")

    def check_sole_source(self):
        """End with exit 1 when another node publishes our /clock or state topic: a second
        graph on the same ROS domain would otherwise be mixed into this one's data.

        Before the first step the plant refuses at once.  A plant already stepping (discovery
        may have shown it the other graph's controller before that graph's plant) reads when
        the other began stepping from its latched ``~/stats``: the later of the two is the
        newcomer and refuses at once, the other gives it ``SOLE_SOURCE_GRACE_S`` to do so, so
        that the graph that was there first survives.  Without the other's stats (another
        name, or not come yet) a tick ahead of ours on /clock, after ``NAME_DISCOVERY_S``,
        makes this one the newcomer: ticks alone mislead while a plant is held for its
        recorder."""
        others = []
        for pub in (self.clock_pub, self.state_pub):
            infos = self.get_publishers_info_by_topic(pub.topic_name)
            if len(infos) > 1:          # ours and another (which may have our very name)
                me = self.get_fully_qualified_name()
                nodes = [publisher_node(i) for i in infos]
                if me in nodes:
                    nodes.remove(me)
                others.append((pub.topic_name, nodes[0] if nodes else "another node"))
        if not others:
            self.intruder_since = None
            return
        now = time.monotonic()
        self.intruder_since = self.intruder_since or now
        topic, node = others[0]
        if self.started:
            self.listen_to_the_other_plant(node)
        if self.foreign_since_ns is not None:
            newcomer = self.foreign_since_ns < self.stepping_since_ns
        else:
            # Its ~/stats not seen (yet): ticks ahead of ours come from a plant that has run
            # longer, most likely; a plant held for its recorder (or slower) can be behind one
            # that started later, so only once the stats had time to come.
            newcomer = (self.foreign_clock_ns > self.stepper.t_ns
                        and now - self.intruder_since >= NAME_DISCOVERY_S)
        if self.started and not newcomer and now - self.intruder_since < SOLE_SOURCE_GRACE_S:
            return
        if name_unknown(node):
            # Endpoints are announced before their participant's node names: wait a little
            # for the name, to say whose graph this is.
            if now - self.intruder_since < NAME_DISCOVERY_S:
                return
            node = "an unnamed node"
        raise NodeFinished(
            1, f"error: {node} also publishes {topic}: another graph shares ROS_DOMAIN_ID "
               f"{self.context.get_domain_id()}; give each graph its own domain "
               "(uw-manipulator run --domain-id N, or ROS_DOMAIN_ID)")

    def listen_to_the_other_plant(self, node: str):
        """Once another publisher of our topics shows (not before: our own ticks would cost a
        delivery per step): subscribe to /clock and keep the latest tick ahead of ours, which
        only another plant can have sent; and, once discovery has named the other node, to its
        ``~/stats`` for when it began stepping."""
        def on_clock(data: bytes):
            tick = cdr_stamp_ns(data)
            if tick is not None and tick > self.stepper.t_ns:
                self.foreign_clock_ns = max(self.foreign_clock_ns, tick)

        def on_stats(msg: DiagnosticStatus):
            for kv in msg.values:
                if kv.key == "stepping_since_ns" and kv.value.isdigit():
                    since = int(kv.value)
                    if since != self.stepping_since_ns:     # our own comes back to us
                        self.foreign_since_ns = since
        if self.foreign_clock_sub is None:
            self.foreign_clock_sub = self.create_subscription(
                Clock, self.clock_pub.topic_name, on_clock, 10, raw=True)
        if self.foreign_stats_sub is None and node.startswith("/") and not name_unknown(node):
            self.foreign_stats_sub = self.create_subscription(
                DiagnosticStatus, f"{node.rstrip('/')}/{names.STATS[2:]}", on_stats,
                LATCHED_QOS)

    def on_diagnostics(self, msg: DiagnosticArray):
        own = f"{self.get_name()}:"
        for st in msg.status:
            if not st.name.startswith(own):     # our own start-up reports come back to us
                self.reports[st.name] = st

    def report_waiting(self, what: str | None) -> None:
        """Say on /diagnostics (and in the log) what the start-up waits for (WARN), or, with
        ``None``, that the wait is over (OK) if it was reported; only when that changes."""
        if what == self.waiting_report:
            return
        if what is None:
            self.report_status(self.diag_pub, "start-up", DiagnosticStatus.OK, "stepping")
        else:
            self.report_status(self.diag_pub, "start-up", DiagnosticStatus.WARN,
                               f"waiting: {what}")
        self.waiting_report = what

    def missing_description(self) -> str:
        parts = []
        n_cmd = self.cmd_sub.get_publisher_count()
        if n_cmd == 0:
            parts.append(f"no controller publishes on {self.cmd_sub.topic_name}")
        elif n_cmd > 1 and self.lockstep:
            parts.append(f"{n_cmd} publishers on {self.cmd_sub.topic_name} (lockstep needs "
                         "exactly one controller)")
        if self.count_publishers(self.ref_topic) == 0:
            parts.append(f"no trajectory publishes on {self.ref_topic}")
        if self.pending_ready:
            parts.append(f"not ready: {', '.join(sorted(self.pending_ready))}")
        parts += self.short_of_subscribers()
        parts += [f"no recorder publishes on {t}" for t in self.unheard_recorders()]
        if self.lockstep:
            parts += self.deaf_sources()
        matched, needed = self.clock_reaches()
        if matched < needed:
            parts.append(f"{self.clock_pub.topic_name} reaches {matched} of {needed} subscribers")
        if not self.started:
            for pub, at_least in ((self.state_pub, 0), (self.breakdown_pub, self.recorders),
                                  (self.marker_pub, self.recorders)):
                matched, shown = self.subscribers_reached(pub, at_least)
                if matched < shown:
                    parts.append(f"{pub.topic_name} reaches {matched} of {shown} subscribers")
        for name, st in sorted(self.reports.items()):
            if st.level != DiagnosticStatus.OK:
                parts.append(f"{name.split(':')[0]} reports: {st.message}")
        return "; ".join(parts) or ("the controller stopped replying (it reports nothing "
                                    "missing)")

    def start(self):
        self.started = True
        self.t_start_wall = time.monotonic()
        self.destroy_timer(self.watchdog)
        self.watchdog = self.wall_timer(WATCH_S, self.on_watchdog)
        if self.waiting_report is not None:
            self.report_waiting(None)
        self.get_logger().info("graph complete, stepping")
        self.stepping_since_ns = time.time_ns()
        self.publish_status()
        if self.lockstep:
            self.publish_state()
        else:
            self.publish_state()
            self.rt_timer = self.wall_timer(self.stepper.dt, self.on_realtime_tick)

    # -- stepping ---------------------------------------------------------------------------
    def publish_state(self):
        t_ns = self.stepper.t_ns
        x = self.stepper.x
        self.clock_pub.publish(self._clock_bytes.write(t_ns))
        self.set_sim_time_ns(t_ns)
        state = self._state_bytes.write(t_ns, x[:2], x[2:], self.tau)
        self.fresh = False
        self.t_sent = time.monotonic()
        self.waiting = True
        self.state_pub.publish(state)
        if self.values["publish_breakdown"] and t_ns >= self.next_breakdown_ns:
            self.publish_breakdown(x)
            self.next_breakdown_ns = t_ns + round(self.values["breakdown_period"] * 1e9)
        if self.values["publish_markers"] and t_ns >= self.next_marker_ns:
            stamp = Time()
            set_stamp(stamp, t_ns)
            self.marker_pub.publish(self.markers(x, stamp))
            self.next_marker_ns = t_ns + max(1, round(self.values["marker_period"] * 1e9))

    def breakdown_terms(self, x):
        """Drag, added-mass and net-weight torques at state ``x`` under the held torque, written
        into the message's own array (one kernel call, no per-step allocation)."""
        return self.model.torque_breakdown(x[:2], x[2:], self.tau, self.stepper.t,
                                           self._breakdown_values)

    def publish_breakdown(self, x):
        self.breakdown_terms(x)
        self.breakdown_pub.publish(self._breakdown_bytes.write(self._breakdown_values))

    def advance(self):
        """Integrate one period under ``self.tau``; finish at the end of the run."""
        self.stepper.step(self.tau)
        if not np.all(np.isfinite(self.stepper.x)):
            raise NodeFinished(1, f"error: the state diverged at t={self.stepper.t:.6f} s "
                                  f"({self.stepper.x.tolist()})")
        if self.n_steps is not None and self.stepper.k >= self.n_steps:
            self.finish()
        if self.recorder_behind():
            self.held_since = time.monotonic()      # on_recorded sends it
            self.holds += 1
            return
        self.publish_state()

    def recorder_behind(self) -> bool:
        """Whether the next state is more than ``max_recorder_lag`` steps ahead of the last
        tick the slowest recorder has taken.  A recorder that has said nothing yet is not
        waited for: one that records no /clock (its ``exclude``, ``topics``) never will."""
        return (self.slowest_ns is not None
                and self.stepper.t_ns - self.slowest_ns > self.max_lag_ns)

    def on_recorded(self, topic: str, data: bytes):
        tick = cdr_stamp_ns(data)
        if tick is None:
            return
        self.recorded_ns[topic] = tick
        self.slowest_ns = min((t for t in self.recorded_ns.values() if t >= 0), default=None)
        if self.held_since is not None and not self.recorder_behind():
            self.held_s += time.monotonic() - self.held_since
            self.held_since = None
            if self.hold_reported:
                self.hold_reported = False
                self.report_status(self.diag_pub, "recorder", DiagnosticStatus.OK,
                                   "the recorder caught up; stepping")
            self.publish_state()

    def check_hold(self, now: float) -> None:
        """Report a state held for the recorder, and fail when it has been held too long."""
        held = now - self.held_since
        behind = (self.stepper.t_ns - self.slowest_ns) // self.stepper.dt_ns
        what = (f"the state at t={self.stepper.t:.6f} s waits for the recorder, {behind} steps "
                f"behind (max_recorder_lag={self.values['max_recorder_lag']})")
        if held > self.values["command_timeout"]:
            raise NodeFinished(1, f"error: {what} for more than command_timeout="
                                  f"{self.values['command_timeout']} s")
        if held >= HOLD_REPORT_S and not self.hold_reported:
            self.hold_reported = True
            self.report_status(self.diag_pub, "recorder", DiagnosticStatus.WARN, what)

    def finish(self):
        """The run reached ``duration``: final statistics, then the latched announcement on
        ``~/finished`` that ends the other nodes of the graph (their exit 0, no signal)."""
        self.waiting = False
        self.publish_stats()
        self.finished_pub.publish(Bool(data=True))
        raise NodeFinished(0, self.summary())


    def check_command(self, raw: bytes) -> np.ndarray | None:
        limit = self.values["max_command"]
        reason = None
        try:
            data = self._read_command(raw)
        except MalformedMessage as exc:
            data, reason = (), str(exc)
        if reason is None:
            if len(data) != 2:
                reason = f"{len(data)} values (need 2)"
            elif not all(math.isfinite(v) for v in data):
                reason = f"non-finite values {list(data)}"
            elif max(abs(data[0]), abs(data[1])) > limit:
                reason = f"|tau| above max_command={limit:g} N·m: {list(data)}"
        if reason is None:
            return np.array(data, dtype=float)
        self.rejected += 1
        self.warn_throttled("bad_cmd", f"rejected command on {self.cmd_sub.topic_name}: {reason} "
                                       f"({self.rejected} rejected so far)")
        return None

    def on_command(self, data: bytes, info: dict):
        if self.lockstep and not self.asked_for(
                sequence_number(info.get("publication_sequence_number"))):
            return
        tau = self.check_command(data)
        if tau is not None:
            self.last_valid = tau
        elif self.values["on_bad_command"] == "zero":
            self.last_valid = np.zeros(2)
        now = time.monotonic()
        if self.waiting:
            self.latencies.append(now - self.t_sent)
            self.waiting = False
        if not self.lockstep:
            self.fresh = self.fresh or tau is not None
            return
        self.tau = self.last_valid.copy()       # asked_for: started, and a state waits
        self.advance()

    def asked_for(self, seq: int | None) -> bool:
        """Whether a lockstep command answers the state we sent (one command per state).

        Commands carry no stamp and rclpy's message info names no writer, so a second
        controller shows only as a second publisher (:meth:`check_sole_controller`) and by its
        writer's sequence numbers: ours numbers its commands 1, 2, 3, ..., one per state.
        While another publisher is there, only the command that continues the last one we
        took is ours; the other's are dropped (counted), never stepped on.  A command when no
        state waits for one is dropped too (two controllers used to step the plant twice).
        What this cannot tell apart: two controllers that have answered the same states since
        before our first command (their numbers run alike), or any two where the RMW gives no
        numbers (``seq`` None); the first to answer is taken, until the grace ends the run."""
        if not self.started or not self.waiting:
            if self.started:
                self.drop_command("no state waits for one")
            return False
        if self.last_cmd_seq is not None and seq is not None and seq != self.last_cmd_seq + 1:
            n_pub = self.cmd_sub.get_publisher_count()
            if n_pub > 1:
                self.drop_command(f"it does not continue our controller's commands (number "
                                  f"{seq} after {self.last_cmd_seq}) while {n_pub} publishers "
                                  "share the topic")
                return False
        self.last_cmd_seq = seq
        return True

    def drop_command(self, why: str) -> None:
        self.dropped += 1
        self.warn_throttled("dropped_cmd", f"dropped a command on {self.cmd_sub.topic_name}: "
                                           f"{why} ({self.dropped} dropped so far)")

    def on_realtime_tick(self):
        if not self.fresh:
            self.stale_steps += 1
        self.tau = self.last_valid.copy()
        self.advance()

    # -- reporting --------------------------------------------------------------------------
    def stats(self) -> dict:
        lat = np.array(self.latencies) * 1e3
        wall = time.monotonic() - self.t_start_wall
        return {"mode": self.values["mode"], "steps": self.stepper.k,
                "sim_time_s": round(self.stepper.t, 9), "wall_time_s": round(wall, 3),
                "real_time_factor": round(self.stepper.t / wall, 3) if wall > 0 else 0.0,
                "steps_without_fresh_command": self.stale_steps,
                "rejected_commands": self.rejected,
                "dropped_commands": self.dropped,
                "holds_for_recorder": self.holds,
                "held_for_recorder_s": round(self.held_s, 3),
                "latency_mean_ms": round(float(lat.mean()), 4) if lat.size else float("nan"),
                "latency_max_ms": round(float(lat.max()), 4) if lat.size else float("nan")}

    def summary(self) -> str:
        return "finished: " + ", ".join(f"{k}={v}" for k, v in self.stats().items())

    def publish_status(self):
        """The latched ``~/stats``: :meth:`stats`, and when we began stepping (wall ns), by
        which another plant on the domain tells which of the two came later."""
        st = DiagnosticStatus(name="plant", hardware_id="uw_manipulator")
        st.level = DiagnosticStatus.OK if not (self.rejected or self.stale_steps) \
            else DiagnosticStatus.WARN
        st.message = f"{self.values['mode']} t={self.stepper.t:.3f} s"
        st.values = [KeyValue(key=k, value=str(v)) for k, v in self.stats().items()]
        st.values.append(KeyValue(key="stepping_since_ns", value=str(self.stepping_since_ns)))
        self.stats_pub.publish(st)

    def publish_stats(self):
        if not self.started:
            return
        self.publish_status()
        s = self.stats()
        line = f"progress t={self.stepper.t:.3f} s, real-time factor {s['real_time_factor']}"
        if not self.lockstep:
            line += (f", {s['steps_without_fresh_command']} of {s['steps']} steps without a "
                     f"fresh command, latency mean {s['latency_mean_ms']} ms max "
                     f"{s['latency_max_ms']} ms")
        if self.rejected:
            line += f", {self.rejected} commands rejected"
        self.get_logger().info(line)

    def markers(self, x, stamp) -> MarkerArray:
        """Links as line strips as wide as the links, end masses as spheres (frame 'world')."""
        p = self.model.params
        q1, q12 = x[0], x[0] + x[1]
        p1 = (p.l1 * math.cos(q1), p.l1 * math.sin(q1))
        p2 = (p1[0] + p.l2 * math.cos(q12), p1[1] + p.l2 * math.sin(q12))
        out = MarkerArray()
        for i, (a, b, d) in enumerate((((0.0, 0.0), p1, p.diameter1), (p1, p2, p.diameter2))):
            m = Marker(type=Marker.LINE_STRIP, action=Marker.ADD, id=i, ns="links")
            m.header.frame_id = "world"
            m.header.stamp = stamp
            m.scale.x = d
            m.color.r, m.color.g, m.color.b, m.color.a = 0.9, 0.6, 0.1, 1.0
            m.points = [Point(x=a[0], y=a[1]), Point(x=b[0], y=b[1])]
            m.pose.orientation.w = 1.0
            out.markers.append(m)
        for i, (c, mass) in enumerate(((p1, p.m1), (p2, p.m2))):
            m = Marker(type=Marker.SPHERE, action=Marker.ADD, id=10 + i, ns="masses")
            m.header.frame_id = "world"
            m.header.stamp = stamp
            m.pose.position.x, m.pose.position.y = c
            m.pose.orientation.w = 1.0
            r = 0.06 * (mass / 1.5) ** (1 / 3)
            m.scale.x = m.scale.y = m.scale.z = r
            m.color.r, m.color.g, m.color.b, m.color.a = 0.2, 0.4, 0.9, 1.0
            out.markers.append(m)
        return out


def main(args=None):
    return run_node(PlantNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
