"""Round trip between two rclpy processes: ``python bench/pingpong.py a|b N [rclpy|waitloop]``.

``b`` echoes every Float64MultiArray it gets; ``a`` sends one, waits for the echo, N times, and
prints the mean round trip and the CPU time ``a`` spent per round trip, both in µs.  Uses the same
QoS as the lockstep graph.  ``rclpy`` spins with ``rclpy.spin`` (the SingleThreadedExecutor),
``waitloop`` with the nodes' own :class:`uw_manipulator.nodes._spin.WaitLoop`.
"""

import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import Float64MultiArray

from uw_manipulator.nodes._common import DATA_QOS
from uw_manipulator.nodes._spin import WaitLoop


class Done(Exception):
    pass


def main():
    role, n = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 3000
    spinner = sys.argv[3] if len(sys.argv) > 3 else "rclpy"
    rclpy.init()
    node = rclpy.create_node(f"pingpong_{role}")
    pub = node.create_publisher(Float64MultiArray, f"/pp_{role}", DATA_QOS)
    other = "b" if role == "a" else "a"
    state = {"k": 0, "t0": 0.0, "c0": 0.0}
    msg = Float64MultiArray(data=[0.0, 0.0])

    def cb(m):
        if role == "b":
            pub.publish(m)
            return
        state["k"] += 1
        if state["k"] == 100:
            state["t0"], state["c0"] = time.perf_counter(), time.process_time()
        if state["k"] == n + 100:
            wall = (time.perf_counter() - state["t0"]) / n * 1e6
            cpu = (time.process_time() - state["c0"]) / n * 1e6
            print(f"{wall:.1f} {cpu:.1f}", flush=True)
            raise Done
        pub.publish(msg)
    sub = node.create_subscription(Float64MultiArray, f"/pp_{other}", cb, DATA_QOS)
    loop = WaitLoop(node)
    once = (lambda t: rclpy.spin_once(node, timeout_sec=t)) if spinner == "rclpy" \
        else (lambda t: loop.spin_once(int(t * 1e9)))
    try:
        if role == "a":
            end = time.monotonic() + 30
            while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1) \
                    and time.monotonic() < end:
                once(0.05)
            # b may not have matched us yet: resend until the first echo arrives
            while state["k"] == 0 and time.monotonic() < end:
                pub.publish(msg)
                once(0.2)
        while rclpy.ok():
            once(0.2)
    except (Done, KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        loop.destroy()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
