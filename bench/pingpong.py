"""Round trip between two rclpy processes: ``python bench/pingpong.py a|b N``.

``b`` echoes every Float64MultiArray it gets; ``a`` sends one, waits for the echo, N times, and
prints the mean round trip in µs.  Uses the same QoS as the lockstep graph.
"""

import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import Float64MultiArray

from uw_manipulator.nodes._common import DATA_QOS


def main():
    role, n = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 3000
    rclpy.init()
    node = rclpy.create_node(f"pingpong_{role}")
    pub = node.create_publisher(Float64MultiArray, f"/pp_{role}", DATA_QOS)
    other = "b" if role == "a" else "a"
    state = {"k": 0, "t0": 0.0}
    msg = Float64MultiArray(data=[0.0, 0.0])

    def cb(m):
        if role == "b":
            pub.publish(m)
            return
        state["k"] += 1
        if state["k"] == 100:
            state["t0"] = time.perf_counter()
        if state["k"] == n + 100:
            print(f"{(time.perf_counter() - state['t0']) / n * 1e6:.1f}", flush=True)
            raise SystemExit
        pub.publish(msg)
    sub = node.create_subscription(Float64MultiArray, f"/pp_{other}", cb, DATA_QOS)
    try:
        if role == "a":
            end = time.monotonic() + 30
            while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1) \
                    and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            # b may not have matched us yet: resend until the first echo arrives
            while state["k"] == 0 and time.monotonic() < end:
                pub.publish(msg)
                rclpy.spin_once(node, timeout_sec=0.2)
        rclpy.spin(node)
    except (SystemExit, KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
