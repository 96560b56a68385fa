"""``player``: republishes a bag with its recorded timing (scaled by ``rate``) and ``/clock``.

Messages go out serialized, exactly as recorded, in their recorded order.  The bag's own
``/clock`` messages are replayed; a bag without ``/clock`` gets one from the log times.  In a
loop the plant's end-of-run flag (``.../finished``, std_msgs/Bool) is held back.
"""

from __future__ import annotations

import importlib
import time

import yaml
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock

from uw_manipulator import names
from uw_manipulator.bag import BagError, bag_file, channel_info, iter_messages
from uw_manipulator.simtime import set_stamp
from uw_manipulator.nodes._common import (CLOCK_TOPIC, NodeFinished, SchemaNode, StartupError,
                                          run_node)


def _qos(offered: str) -> QoSProfile:
    """A publisher QoS like the recorded publishers'."""
    try:
        prof = (yaml.safe_load(offered) or [{}])[0]
    except yaml.YAMLError:
        prof = {}
    reliable = str(prof.get("reliability", "reliable")).lower() in ("reliable", "1")
    latched = str(prof.get("durability", "volatile")).lower() in ("transient_local", "1")
    # A latched topic keeps what its writer kept for late subscribers (the recorder writes
    # depth 1; rosbag2 writes 0, unknown), not 1,000 old samples; others a deep history.
    try:
        kept = int(prof.get("depth") or 0)
    except (TypeError, ValueError):
        kept = 0
    depth = (kept if kept > 0 else 1) if latched else 1000
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


#: A player still waiting for its subscribers this long says what for (wall s).
WAIT_REPORT_S = 2.0


class PlayerNode(SchemaNode):
    NODE_NAME = "player"

    def __init__(self):
        super().__init__("player")
        v = self.values
        if not v["bag"]:
            raise StartupError("parameter 'bag' = '' is not allowed: expected a bag directory")
        try:
            self.file = bag_file(v["bag"])
            chans = channel_info(self.file)
        except (BagError, OSError) as exc:
            raise StartupError(str(exc)) from None
        wanted = {t for t in v["topics"] if t}
        missing = sorted(wanted - {t for t, _, _ in chans})
        if missing:
            raise StartupError(f"not in {self.file.name}: {', '.join(missing)} (its topics: "
                               f"{', '.join(sorted(t for t, _, _ in chans))})")
        self.pubs = {}
        for topic, msgtype, offered in chans:
            # The bag's /clock is the sim time of whatever is played: published with
            # publish_clock whether or not `topics` names it.
            if topic == CLOCK_TOPIC:
                if not v["publish_clock"] and topic not in wanted:
                    continue
            elif wanted and topic not in wanted:
                continue
            pkg, _, name = msgtype.partition("/msg/")
            try:
                cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
            except (ImportError, AttributeError):
                self.get_logger().warning(f"skipping {topic}: type {msgtype} not installed")
                continue
            self.pubs[topic] = self.create_publisher(cls, topic, _qos(offered))
        # What wait_for_subscribers waits on: the topics asked for (/clock only if asked).
        self.awaited = [p for t, p in self.pubs.items() if not wanted or t in wanted]
        self.has_clock = any(t == CLOCK_TOPIC for t, _, _ in chans)
        if v["publish_clock"] and not self.has_clock:
            self.pubs[CLOCK_TOPIC] = self.create_publisher(Clock, CLOCK_TOPIC, 10)
        # A loop never ends: the plant's end-of-run flag, replayed at the end of each pass,
        # would stop every node that follows it (stop_with_plant) after the first one.  Known
        # by its name's end and its type (a plant in a namespace or renamed has one too).
        finished = "/" + names.FINISHED[2:]
        self.held_back = {t for t, msgtype, _ in chans if t in self.pubs
                          and t.endswith(finished) and msgtype == names.BOOL_TYPE} \
            if v["loop"] else set()
        self.published = 0
        self.passes = 0
        self.t_wait = time.monotonic()
        self.wait_reported = False
        self.messages = None
        self.timer = self.wall_timer(0.001, self.tick)
        self.get_logger().info(
            f"playing {self.file} at rate {v['rate']:g}" + (" in a loop" if v["loop"] else "")
            + (f" (without {', '.join(sorted(self.held_back))}: a loop does not end)"
               if self.held_back else ""))

    def ready(self) -> bool:
        v = self.values
        waited = time.monotonic() - self.t_wait
        if waited < v["startup_delay"]:
            return False
        need = v["wait_for_subscribers"]
        short = [p.topic_name for p in self.awaited if p.get_subscription_count() < need]
        if not short:
            return True
        what = f"{need} subscriber(s) on {', '.join(short)}"
        if waited >= v["startup_timeout"]:
            self.get_logger().warning(f"playing without {what} after startup_timeout="
                                      f"{v['startup_timeout']:g} s")
            return True
        if waited >= WAIT_REPORT_S and not self.wait_reported:
            self.wait_reported = True
            self.get_logger().info(f"waiting for {what} (at most startup_timeout="
                                   f"{v['startup_timeout']:g} s; `topics` plays only those "
                                   "named)")
        return False

    def start_pass(self):
        v = self.values
        self.messages = iter_messages(self.file, list(self.pubs))
        self.t0_bag = None
        self.t0_wall = time.monotonic()
        self.pending = None
        self.skip_ns = int(v["start"] * 1e9)

    def tick(self):
        if self.messages is None:
            if not self.ready():
                return
            self.start_pass()
        v = self.values
        now = time.monotonic()
        while True:
            if self.pending is None:
                self.pending = next(self.messages, None)
                if self.pending is None:
                    return self.end_pass()
            topic, _, t, data = self.pending
            if self.t0_bag is None:
                self.t0_bag = t
            if t - self.t0_bag < self.skip_ns or topic in self.held_back:
                self.pending = None
                continue
            due = self.t0_wall + (t - self.t0_bag - self.skip_ns) / 1e9 / v["rate"]
            if due > now:
                return
            if v["publish_clock"] and not self.has_clock:
                clk = Clock()
                set_stamp(clk.clock, t)
                self.pubs[CLOCK_TOPIC].publish(serialize_message(clk))
            self.pubs[topic].publish(data)
            self.published += 1
            self.pending = None

    def end_pass(self):
        self.passes += 1
        if self.values["loop"]:
            self.start_pass()
            return
        # Reliable samples may still be in flight: let subscribers acknowledge them before the
        # publishers go away (at most 5 s each), or the last messages are lost.
        for pub in self.pubs.values():
            pub.wait_for_all_acked(Duration(seconds=5))
        raise NodeFinished(0, f"played {self.published} messages from {self.file}")


def main(args=None):
    return run_node(PlayerNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
