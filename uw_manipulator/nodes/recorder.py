"""``recorder``: records topics, as serialized messages, to a rosbag2-layout MCAP bag.

Topics given in ``subscribe_at_start`` are subscribed to at once; others are found by looking at
the graph every ``discovery_period`` and subscribed to with a QoS compatible with their
publishers.  The log time of a message is the simulation time at which it was sent (the latest
``/clock`` sent before it, :class:`~uw_manipulator.bag.LogClock`), the same on every rerun of a
lockstep study.  SIGINT/SIGTERM finalise the bag; after ``kill -9`` the flushed chunks stay readable
and ``uw-manipulator bag-repair`` restores summary and metadata.
"""

from __future__ import annotations

import importlib
import re
import sys
import time

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock

from uw_manipulator.bag import BagError, BagWriter, LogClock, cdr_stamp_ns, qos_yaml
from uw_manipulator.nodes._common import (CLOCK_TOPIC, NodeFinished, SchemaNode, StartupError,
                                          run_node)
from uw_manipulator.nodes._spin import take_one
from uw_manipulator.simtime import stamp_ns


#: Longest a stopping recorder spends recording what it had not taken yet (s).
DRAIN_TIMEOUT_S = 10.0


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
        try:
            self.include = re.compile(v["regex"]) if v["regex"] else None
            self.exclude = re.compile(v["exclude"]) if v["exclude"] else None
        except re.error as exc:
            raise StartupError(f"bad regular expression: {exc}") from None
        self.explicit = {t for t in v["topics"] if t}
        self.subs = {}
        self.log_clock = LogClock(round(v["max_stamp_lead"] * 1e9))
        for entry in (e for e in v["subscribe_at_start"] if e):
            topic, sep, msgtype = entry.partition("=")
            if not sep:
                raise StartupError(f"subscribe_at_start entry {entry!r} is not topic=type")
            self.subscribe(topic, msgtype, qos_yaml(), QoSProfile(depth=1000))
        if self.subs:
            self.signal_ready_when_connected(self.subs.values(),
                                             f"{len(self.subs)} topics have publishers")
        self.discover()
        if v["discovery_period"] > 0:
            self.wall_timer(v["discovery_period"], self.discover)
        if v["flush_period"] > 0:
            self.wall_timer(v["flush_period"], self.flush)
        self.get_logger().info(f"recording to {self.writer.path} ({v['compression']})")

    def wanted(self, topic: str) -> bool:
        if self.exclude and self.exclude.search(topic):
            return False
        if self.explicit or self.include:
            return topic in self.explicit or bool(self.include and self.include.search(topic))
        return True

    def discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or not self.wanted(topic) or len(types) != 1:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                           for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for i in infos)
            qos = QoSProfile(depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                             else DurabilityPolicy.VOLATILE)
            self.subscribe(topic, types[0], qos_yaml(reliable, latched), qos)

    def subscribe(self, topic: str, msgtype: str, offered: str, qos: QoSProfile):
        pkg, _, name = msgtype.partition("/msg/")
        try:
            cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
            self.writer.add_topic(topic, msgtype, offered)
        except (ImportError, AttributeError, BagError) as exc:
            self.warn_throttled(f"type:{topic}", f"cannot record {topic} ({msgtype}): {exc}", 60)
            return
        is_clock = topic == CLOCK_TOPIC
        if is_clock:
            self.take_over_sim_clock()   # this subscription feeds the node's clock too
        fields = iter(cls.get_fields_and_field_types().items())
        stamped = next(fields, None) == ("header", "std_msgs/Header")

        def callback(data: bytes, info: dict, topic=topic):
            if is_clock:
                tick = deserialize_message(data, Clock).clock
                self.set_sim_time(tick)
                now = stamp_ns(tick)
                self.log_clock.tick(info["source_timestamp"], now)
            else:
                # Ticks sent before this message are in our /clock queue by now (one host,
                # in order): take them first, so the log time does not depend on who was first.
                self.take_pending_ticks()
                sent = self.log_clock.sent_time(info["source_timestamp"])
                if sent is None:            # before the first tick: the node's clock
                    sent = self.get_clock().now().nanoseconds
                now = self.log_clock.log_time(sent, cdr_stamp_ns(data) if stamped else None)
            try:
                self.writer.write(topic, data, now)
            except BagError as exc:
                raise NodeFinished(1, f"error: {exc}") from None
        self.subs[topic] = self.create_subscription(cls, topic, callback, qos, raw=True)
        self.get_logger().info(f"subscribed to {topic} ({msgtype})")

    def take_pending_ticks(self):
        """Record every /clock message already delivered to us."""
        sub = self.subs.get(CLOCK_TOPIC)
        while sub is not None and take_one(sub):
            pass

    def flush(self):
        try:
            self.writer.flush()
        except BagError as exc:
            raise NodeFinished(1, f"error: {exc}") from None

    def drain(self, timeout: float = DRAIN_TIMEOUT_S) -> int:
        """Record what has reached our subscriptions but was not taken yet (a stop while the
        recorder lags behind the graph); the number of messages taken."""
        end = time.monotonic() + timeout
        n, again = 0, True
        while again and time.monotonic() < end:
            again = False
            for sub in list(self.subs.values()):
                if take_one(sub):
                    n += 1
                    again = True
        return n

    def on_shutdown(self):
        try:
            self.drain()
        except NodeFinished as fin:     # the disk filled while draining
            print(f"[recorder] {fin}", file=sys.stderr, flush=True)
        self.writer.close()
        counts = ", ".join(f"{t.name}: {t.count}" for t in self.writer.topics.values())
        print(f"[recorder] bag {self.writer.path} closed; {counts}", flush=True)


def main(args=None):
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    sys.exit(main())
