"""What a reader costs its publisher: CPU per ``publish`` with 0, 1 and 2 reader processes.

Run: ``python bench/publish_cost.py [--messages 20000] [--repeat 2]`` (under a minute; prints a
Markdown table).  The publisher sends a pre-serialized Float64MultiArray of 12 values (the
size of ~/internals) with our writer QoS and Fast DDS profile, in bursts of 20 with a 0.5 ms
rest; the figures are the publishing thread's own CPU time per message (Fast DDS's threads and
the readers' processes are not in it), for the first message after a rest (a lockstep node's
publish after its wait) and for the rest of the burst.  The readers run in their own process
group on the benchmark's own ROS domain and are ended by their ids.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

from _graphbench import DOMAIN, kill_group
from _graphbench import env as node_env

TOPIC = "/publish_cost"
BURST = 20


def env() -> dict:
    """The benchmark domain's environment, with our Fast DDS writer profile (as every node)."""
    from uw_manipulator.nodes._boot import fastdds_profile

    return dict(node_env(DOMAIN), FASTRTPS_DEFAULT_PROFILES_FILE=str(fastdds_profile()))


def reader() -> None:
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from uw_manipulator.nodes._common import DATA_QOS

    rclpy.init()
    node = rclpy.create_node(f"reader_{os.getpid()}")
    node.create_subscription(Float64MultiArray, TOPIC, lambda m: None, DATA_QOS, raw=True)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass


def publish_cost(n_readers: int, n: int) -> tuple[float, float]:
    """Publishing thread's CPU per message (µs) with ``n_readers`` reader processes: the first
    of a burst (after a 0.5 ms rest) and the others."""
    import rclpy
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray

    from uw_manipulator.nodes._common import DATA_QOS

    readers = [subprocess.Popen([sys.executable, __file__, "--reader"], env=env(),
                                start_new_session=True) for _ in range(n_readers)]
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    try:
        node = rclpy.create_node(f"publisher_{os.getpid()}", context=ctx)
        pub = node.create_publisher(Float64MultiArray, TOPIC, DATA_QOS)
        end = time.monotonic() + 60
        while pub.get_subscription_count() < n_readers and time.monotonic() < end:
            time.sleep(0.05)
        if pub.get_subscription_count() != n_readers:
            raise RuntimeError(f"{pub.get_subscription_count()} of {n_readers} readers matched")
        time.sleep(1.0)         # the readers' side of the match settles
        data = serialize_message(Float64MultiArray(data=[0.5] * 12))
        first = rest = 0.0
        bursts = max(1, n // BURST)
        for _ in range(bursts):
            time.sleep(0.0005)
            c0 = time.thread_time()
            pub.publish(data)
            c1 = time.thread_time()
            for _ in range(BURST - 1):
                pub.publish(data)
            c2 = time.thread_time()
            first += c1 - c0
            rest += c2 - c1
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        for r in readers:
            os.killpg(r.pid, signal.SIGINT)
        for r in readers:
            try:
                r.wait(20)
            except subprocess.TimeoutExpired:
                kill_group(r)
    return first / bursts * 1e6, rest / (bursts * (BURST - 1)) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--reader", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.reader:
        return reader()
    os.environ.update(env())
    print("| readers | CPU of the first publish after a rest | of the next ones |\n|---|---|---|",
          flush=True)
    for _ in range(args.repeat):
        for k in (0, 1, 2):
            first, rest = publish_cost(k, args.messages)
            print(f"| {k} | {first:.1f} µs | {rest:.1f} µs |", flush=True)


if __name__ == "__main__":
    main()
