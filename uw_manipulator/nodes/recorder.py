"""``recorder``: records topics, as serialized messages, to a rosbag2-layout MCAP bag.

Topics given in ``subscribe_at_start`` are subscribed to at once; others are found by looking at
the graph every ``discovery_period`` and subscribed to with a QoS compatible with their
publishers.  Every wake-up takes all that the subscriptions hold, and the batch is written
together (at most one batch per ``batch_period``), so the per-message cost is a take, a
log-time lookup and an append.

The log time of a message is the simulation time at which it was sent (the latest ``/clock``
sent before it, :class:`~uw_manipulator.bag.logtime.LogClock`), the same on every rerun of a
lockstep study; a message waits in memory until a later tick makes that time final.  Gaps in the
writers' sequence numbers are counted as lost messages (:mod:`uw_manipulator.bag.loss`) and
reported on ``~/stats``, in the last log line and in ``metadata.yaml``.  ``~/recorded`` says
which tick it has taken: a lockstep plant that waits for it holds its next state while it is
``max_recorder_lag`` steps ahead, so a recorder short of CPU falls behind but loses nothing.

The recorder ends by itself once the plant announces the end of its run (``plant/finished``)
and the other publishers of the recorded topics have left (each leaves once it has our
acknowledgement of everything it sent), or on SIGINT/SIGTERM; either way it records what has
reached it and closes the bag.  After ``kill -9`` the flushed chunks stay readable and
``uw-manipulator bag-repair`` restores summary and metadata.
"""

from __future__ import annotations

import importlib
import json
import re
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from uw_manipulator import names
from uw_manipulator.bag import BagError
from uw_manipulator.bag.logtime import LogClock, cdr_stamp_ns
from uw_manipulator.bag.loss import SequenceTracker
from uw_manipulator.bag.schema import qos_yaml
from uw_manipulator.bag.writer import BagWriter
from uw_manipulator.nodes._common import (LATCHED_QOS, NodeFinished, SchemaNode, StartupError,
                                          encoder, name_unknown, publisher_node, run_node)
from uw_manipulator.nodes._spin import take_all
from uw_manipulator.simtime import set_stamp

#: Topics whose every message comes from one node in a sound graph: a second publisher means
#: another graph shares the ROS domain, and the bag is marked.
SOLE_SOURCE = (names.CLOCK, names.JOINT_STATES)


def offered_by(infos) -> tuple[bool, bool]:
    """(reliable, latched) that a reader compatible with every one of these writers (and, for
    latched, given their history) may ask for."""
    return (all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos),
            all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos))


class _Topic:
    """What the recorder keeps per recorded topic."""

    __slots__ = ("name", "info", "stamped", "is_clock", "tracker", "sub", "sources",
                 "learn_offered")

    def __init__(self, name, info, stamped, is_clock, learn_offered=False):
        self.name, self.info, self.stamped, self.is_clock = name, info, stamped, is_clock
        self.tracker = SequenceTracker()
        self.sub = None
        self.sources: list[str] = []
        #: Its bag channel waits for the first message, to carry the writers' QoS.
        self.learn_offered = learn_offered


class RecorderNode(SchemaNode):
    NODE_NAME = "recorder"

    def __init__(self):
        super().__init__("recorder")
        v = self.values
        path = v["bag"] or time.strftime("uw_bag_%Y%m%d_%H%M%S")
        try:
            self.writer = BagWriter(path, compression=v["compression"],
                                    chunk_size=v["chunk_size"],
                                    min_free_bytes=v["min_free_mb"] * 2**20)
        except (BagError, OSError) as exc:
            raise StartupError(str(exc)) from None
        self.topics: dict[str, _Topic] = {}
        try:
            self._start(v)
        except BaseException:
            # Stopped (a signal in the start-up) or failed after the bag was made: it is
            # still a complete bag, with nothing recorded and nothing lost.
            self.writer.custom_data.update(self.loss_report())
            self.writer.close()
            raise

    def _start(self, v) -> None:
        """Everything after the bag exists: topics, flags, timers."""
        try:
            self.include = re.compile(v["regex"]) if v["regex"] else None
            self.exclude = re.compile(v["exclude"]) if v["exclude"] else None
        except re.error as exc:
            raise StartupError(f"bad regular expression: {exc}") from None
        self.explicit = {t for t in v["topics"] if t}
        self.log_clock = LogClock(round(v["max_stamp_lead"] * 1e9))
        self.max_hold_ns = round(v["max_hold"] * 1e9)
        self.batch_period = v["batch_period"]
        self.inbox: list = []           # (topic, data, info) taken since the last round
        self.pending: list = []         # (topic, data, source ns, stamp, wall ns) unsettled
        self.sim_ns = 0                 # the latest tick
        self.round_start = 0.0
        self.finishing_since: float | None = None
        # Topics one node writes in a graph of ours: a second writer is another graph (the
        # commands too: a plant drops another graph's, but the bag would hold them).
        self._sole_topics = {names.CLOCK, self.resolve_topic_name(names.JOINT_STATES),
                             self.resolve_topic_name(names.COMMANDS)}
        for entry in (e for e in v["subscribe_at_start"] if e):
            topic, sep, msgtype = entry.partition("=")
            if not sep:
                raise StartupError(f"subscribe_at_start entry {entry!r} is not topic=type")
            # Subscribed before its writers exist (their QoS unknown): a reliable volatile
            # reader matches any reliable writer; the bag says what the writers offer.
            self.subscribe(topic, msgtype, reliable=True, latched=False, learn_offered=True)
        self.ready_subs = [t.sub for t in self.topics.values() if t.sub is not None]
        if self.ready_subs:
            self.signal_ready_when_connected(self.ready_subs,
                                             f"{len(self.ready_subs)} topics have publishers")
        self.stats_pub = self.create_publisher(DiagnosticStatus, names.STATS, LATCHED_QOS)
        # The latest tick taken, for a lockstep plant's back-pressure (max_recorder_lag).
        self.recorded_pub = self.create_publisher(Clock, names.RECORDED, LATCHED_QOS)
        self._recorded_bytes = encoder(Clock())
        self.recorded_sent = -1
        self.next_recorded = 0.0
        self.follow_plant(self.on_plant_finished)
        self.discover()
        if v["discovery_period"] > 0:
            self.wall_timer(v["discovery_period"], self.discover)
        if v["flush_period"] > 0:
            self.wall_timer(v["flush_period"], self.flush)
        if v["stats_period"] > 0:
            self.wall_timer(v["stats_period"], self.publish_stats)
        self.get_logger().info(f"recording to {self.writer.path} ({v['compression']})")

    # -- topics -----------------------------------------------------------------------------
    def wanted(self, topic: str) -> bool:
        if self.exclude and self.exclude.search(topic):
            return False
        if self.explicit or self.include:
            return topic in self.explicit or bool(self.include and self.include.search(topic))
        return True

    def discover(self, subscribe: bool = True):
        """Subscribe to new topics (unless ``subscribe`` is false: the bag is closing); note
        how many writers each recorded topic has, and their names."""
        for topic, types in self.get_topic_names_and_types():
            known = self.topics.get(topic)
            if known is None and (not subscribe or not self.wanted(topic) or len(types) != 1):
                continue
            infos = self.writers_of(topic)
            if known is not None:
                known.tracker.writers = max(known.tracker.writers, len(infos))
                if topic in self._sole_topics:
                    # Names, one per writer (two plants may both be called /plant); the most
                    # writers seen, and their names once discovery has told them.
                    now = sorted(publisher_node(i) for i in infos)
                    if len(now) > len(known.sources) or (
                            len(now) == len(known.sources)
                            and any(map(name_unknown, known.sources))):
                        known.sources = now
                continue
            if not infos:
                continue
            self.subscribe(topic, types[0], *offered_by(infos))

    def offered(self, reliable: bool, latched: bool) -> str:
        """``offered_qos_profiles`` for writers of this reliability and durability: depth 1
        for a latched topic (what a player should keep for a late subscriber), else ours."""
        return qos_yaml(reliable, latched, 1 if latched else self.values["depth"])

    def writers_of(self, topic: str) -> list:
        """The publishers of ``topic`` that discovery shows, other than this node."""
        me = (self.get_name(), self.get_namespace())
        return [i for i in self.get_publishers_info_by_topic(topic)
                if (i.node_name, i.node_namespace) != me]

    def offered_now(self, topic: str, guess: str, writers=None) -> str:
        """What the writers of ``topic`` other than us offer (``writers``, else those
        discovery shows now; ``guess`` when there are none)."""
        infos = self.writers_of(topic) if writers is None else writers
        return self.offered(*offered_by(infos)) if infos else guess

    def subscribe(self, topic: str, msgtype: str, reliable: bool, latched: bool,
                  learn_offered: bool = False):
        """Record ``topic``; with ``learn_offered`` the bag's QoS for it is what its writers
        offer when its first message is taken (:meth:`offered_now`)."""
        pkg, _, name = msgtype.partition("/msg/")
        depth = self.values["depth"]
        try:
            cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
            info = self.writer.add_topic(topic, msgtype, self.offered(reliable, latched),
                                         register_later=learn_offered)
        except (ImportError, AttributeError, BagError) as exc:
            self.warn_throttled(f"type:{topic}", f"cannot record {topic} ({msgtype}): {exc}", 60)
            return
        if topic == names.CLOCK:
            self.take_over_sim_clock()   # this subscription feeds the node's clock too
        fields = iter(cls.get_fields_and_field_types().items())
        stamped = next(fields, None) == ("header", "std_msgs/Header")
        entry = _Topic(topic, info, stamped, topic == names.CLOCK, learn_offered)
        qos = QoSProfile(depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        inbox = self.inbox

        def take(data: bytes, msg_info: dict):
            inbox.append((entry, data, msg_info))
        entry.sub = self.create_subscription(cls, topic, take, qos, raw=True)
        self.topics[topic] = entry
        self.get_logger().info(f"subscribed to {topic} ({msgtype})")

    # -- recording --------------------------------------------------------------------------
    def after_round(self):
        """Log and write what this wake-up took; finish when the run is over."""
        if self.inbox:
            self.record(self.inbox)
            self.inbox.clear()
        if self.sim_ns != self.recorded_sent and self.log_clock.last_source_ns is not None:
            self.publish_recorded()
        if self.finishing_since is not None:
            self.maybe_finish()
        if self.batch_period > 0:
            # Let messages gather: the next take serves them all with one wake-up.
            rest = self.round_start + self.batch_period - time.monotonic()
            if rest > 0:
                time.sleep(rest)
            self.round_start = time.monotonic()

    def record(self, batch) -> None:
        """Turn a batch of taken messages into bag entries.

        Ticks first: a message is logged at the tick sent before it, and a tick of this batch
        may settle messages of this batch or earlier ones.
        """
        log_clock = self.log_clock
        pending = self.pending
        out = []
        now_wall = time.monotonic_ns()
        for entry, data, info in batch:
            if entry.learn_offered:     # its first message: the writers are known now
                self.write_channel(entry)
            entry.tracker.observe(info["publication_sequence_number"])
            tick = cdr_stamp_ns(data) if entry.is_clock else None
            if tick is not None and tick >= 0:   # a /clock without a valid tick: as others
                log_clock.tick(info["source_timestamp"], tick)
                self.sim_ns = tick
                out.append((entry.info, data, tick, info["source_timestamp"]))
            else:
                pending.append((entry, data, info["source_timestamp"],
                                cdr_stamp_ns(data) if entry.stamped else None, now_wall))
        if pending:
            self.pending = self.settle(pending, out, now_wall)
        if out:
            self.write(out)
            self.advance_sim_clock()

    def settle(self, pending, out, now_wall, force: bool = False) -> list:
        """Move the messages whose log time is final (or that waited ``max_hold``, or all when
        ``force``) from ``pending`` to ``out``; the rest."""
        log_clock = self.log_clock
        keep = []
        have_clock = names.CLOCK in self.topics
        node_now = None              # read once per batch: it costs more than the rest
        for item in pending:
            entry, data, src, stamp, since = item
            if (have_clock and not force and not log_clock.settled(src)
                    and now_wall - since < self.max_hold_ns):
                keep.append(item)
                continue
            sent = log_clock.sent_time(src) if have_clock else None
            if sent is None:                 # no tick (yet, or at all): the node's clock
                if node_now is None:
                    node_now = self.get_clock().now().nanoseconds
                sent = node_now
            out.append((entry.info, data, log_clock.log_time(sent, stamp), src))
        return keep

    def publish_recorded(self) -> None:
        """Say which tick we have taken (on ``~/recorded``), at most every ``progress_period``."""
        now = time.monotonic()
        if now < self.next_recorded:
            return
        self.next_recorded = now + self.values["progress_period"]
        self.recorded_sent = self.sim_ns
        self.recorded_pub.publish(self._recorded_bytes.write(self.sim_ns))

    def write(self, out) -> None:
        try:
            self.writer.write_many(out)
        except BagError as exc:
            raise NodeFinished(1, f"error: {exc}") from None

    def advance_sim_clock(self):
        tick = self._sim_tick.clock
        set_stamp(tick, self.sim_ns)
        self.set_sim_time(tick)

    def drain(self) -> int:
        """Take and record everything the subscriptions hold; the number of messages."""
        n = sum(take_all(t.sub) for t in list(self.topics.values()) if t.sub is not None)
        if self.inbox:
            self.record(self.inbox)
            self.inbox.clear()
        return n

    def write_channel(self, entry: _Topic, writers=None) -> None:
        """Give ``entry``'s channel what its writers offer (``writers``, or those discovery
        shows now) and write it, unless it is written already."""
        entry.learn_offered = False
        if entry.info.channel_id is None:
            entry.info.qos = self.offered_now(entry.name, entry.info.qos, writers)
            self.writer.register(entry.info)

    def flush(self):
        # A channel still waiting for its first message is written once its writers show,
        # so that a bag whose recorder is killed later keeps the topic (bag-repair).
        for entry in self.topics.values():
            if entry.learn_offered:
                writers = self.writers_of(entry.name)
                if writers:
                    self.write_channel(entry, writers)
        try:
            self.writer.custom_data.update(self.loss_report())
            self.writer.flush()
        except BagError as exc:
            raise NodeFinished(1, f"error: {exc}") from None

    # -- the end of a run -------------------------------------------------------------------
    def on_plant_finished(self):
        if self.finishing_since is None:
            self.finishing_since = time.monotonic()
            self.get_logger().info("the plant finished its run; recording what is left")

    def others_left(self) -> bool:
        """Whether every publisher of a recorded topic, other than us, has left."""
        return not any(self.writers_of(t) for t in self.topics)

    def maybe_finish(self):
        timed_out = time.monotonic() - self.finishing_since > self.values["finish_timeout"]
        if not (self.others_left() or timed_out):
            return
        self.drain()
        if timed_out:
            self.get_logger().warning(
                f"publishers still present {self.values['finish_timeout']:g} s after the plant "
                "finished; closing the bag with what has arrived")
        raise NodeFinished(0)

    # -- reporting --------------------------------------------------------------------------
    def mixed_topics(self) -> list:
        """The recorded topics written by more than one node (another graph on the domain)."""
        return [t for t in self.topics.values() if len(t.sources) > 1]

    def loss_report(self) -> dict:
        """metadata.yaml custom data: lost messages per topic, and topics with several sources."""
        lost = {t.name: t.tracker.lost for t in self.topics.values()}
        out = {"lost_messages": json.dumps(lost, sort_keys=True),
               "lost_messages_total": sum(lost.values())}
        early = {t.name: t.tracker.before_first for t in self.topics.values()
                 if t.tracker.before_first}
        if early:
            # Sent before the first one that reached us: before we matched the writer, or
            # lost at once; rosbag2 would not have them either.
            out["missed_before_first"] = json.dumps(early, sort_keys=True)
        mixed = {t.name: t.sources for t in self.mixed_topics()}
        if mixed:
            out["mixed_sources"] = json.dumps(mixed, sort_keys=True)
        return out

    def publish_stats(self):
        st = DiagnosticStatus(name="recorder", hardware_id="uw_manipulator")
        total_lost = sum(t.tracker.lost for t in self.topics.values())
        mixed = self.mixed_topics()
        st.level = DiagnosticStatus.WARN if (total_lost or mixed) else DiagnosticStatus.OK
        st.message = f"{sum(t.info.count for t in self.topics.values())} messages, " \
                     f"{total_lost} lost"
        st.values = [KeyValue(key=f"{t.name} recorded", value=str(t.info.count))
                     for t in self.topics.values()]
        st.values += [KeyValue(key=f"{t.name} lost", value=str(t.tracker.lost))
                      for t in self.topics.values()]
        st.values += [KeyValue(key=f"{t.name} sources", value=", ".join(t.sources))
                      for t in mixed]
        st.values.append(KeyValue(key="waiting for a tick", value=str(len(self.pending))))
        self.stats_pub.publish(st)

    def on_shutdown(self):
        try:
            self.drain()
            out = []
            self.settle(self.pending, out, time.monotonic_ns(), force=True)
            self.pending = []
            self.write(out)
        except NodeFinished as fin:     # the disk filled while draining
            print(f"[recorder] {fin}", file=sys.stderr, flush=True)
        try:
            # The writers' names as discovery knows them now: a name announced after the
            # last look would otherwise stay unknown in metadata.yaml.
            self.discover(subscribe=False)
        except Exception as exc:    # the graph is going away; the bag is closed regardless
            print(f"[recorder] last look at the graph failed: {exc}", file=sys.stderr,
                  flush=True)
        self.publish_stats()
        self.writer.custom_data.update(self.loss_report())
        self.writer.close()
        topics = self.topics.values()
        total = sum(t.info.count for t in topics)
        lost = sum(t.tracker.lost for t in topics)
        counts = ", ".join(f"{t.name}: {t.info.count}" + (f" ({t.tracker.lost} lost)"
                                                           if t.tracker.lost else "")
                           for t in topics)
        mixed = [t.name for t in self.mixed_topics()]
        warn = (f"; WARNING: several publishers on {', '.join(mixed)} (another graph on this "
                "ROS domain?)") if mixed else ""
        print(f"[recorder] bag {self.writer.path} closed: {total} messages, {lost} lost; "
              f"{counts}{warn}", flush=True)


def main(args=None):
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    sys.exit(main())
