"""Reading the lockstep critical path's messages: rclpy's message objects against
:mod:`uw_manipulator.serialized`.

Run: ``python bench/bench_messages.py`` (a few seconds; prints a Markdown table).  Per message
of the paper graph's layout: ``deserialize_message`` (what a typed subscription hands a
callback: the bytes turned into a Python message object) and the serialized reader the nodes
use, best of 5 over 20,000 messages, in one warm process.  In a graph every message comes just
after a wake-up, which makes both several times slower here; the difference stays.
"""

import time

from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uw_manipulator import serialized
from uw_manipulator.names import JOINT_NAMES

N = 20_000


def per_call(fn, arg) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(N):
            fn(arg)
        best = min(best, (time.perf_counter() - t0) / N)
    return best


def main():
    names = list(JOINT_NAMES)
    cases = [
        ("sensor_msgs/JointState (the state)", JointState(
            name=names, position=[0.1, 0.2], velocity=[0.3, 0.4], effort=[1.0, 2.0]),
         serialized.joint_state),
        ("trajectory_msgs/JointTrajectory, one point (the reference)", JointTrajectory(
            joint_names=names, points=[JointTrajectoryPoint(
                positions=[1.0, 2.0], velocities=[3.0, 4.0], accelerations=[5.0, 6.0])]),
         serialized.joint_trajectory),
        ("std_msgs/Float64MultiArray (the command)", Float64MultiArray(data=[1.0, -1.0]),
         serialized.float64_multiarray),
        ("rosgraph_msgs/Clock (the tick)", Clock(), serialized.stamp_ns),
    ]
    print("| message | bytes | rclpy message object | uw_manipulator.serialized |")
    print("|---|---|---|---|")
    total = [0.0, 0.0]
    for label, msg, read in cases:
        data = serialize_message(msg)
        a = per_call(lambda d, t=type(msg): deserialize_message(d, t), data)
        b = per_call(read, data)
        total[0] += a
        total[1] += b
        print(f"| {label} | {len(data)} | {a * 1e6:.1f} µs | {b * 1e6:.1f} µs |")
    print(f"| one lockstep step (each read once) | | {total[0] * 1e6:.1f} µs | "
          f"{total[1] * 1e6:.1f} µs |")


if __name__ == "__main__":
    main()
