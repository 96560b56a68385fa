"""Reading and writing the lockstep critical path's messages: rclpy's message objects against
:mod:`uw_manipulator.serialized`.

Run: ``python bench/bench_messages.py`` (a few seconds; prints a Markdown table).  Per message
of the paper graph's layout, best of 5 over 20,000 messages in one warm process: reading,
``deserialize_message`` (what a typed subscription hands a callback: the bytes turned into a
Python message object) against the serialized reader field by field and
:class:`~uw_manipulator.serialized.FixedLayout`, what the nodes use (the tick's stamp has no
fields to walk: its reader twice); writing, filling a message
object and ``serialize_message`` (what publishing a message object costs before DDS) against
:class:`~uw_manipulator.serialized.Encoder`. In a graph every message comes just after a
wake-up, which makes all of them several times slower here; the difference stays.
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
    print("| message | bytes | read: rclpy message object | read: serialized | "
          "read: serialized.FixedLayout | write: rclpy message object | "
          "write: serialized.Encoder |")
    print("|---|---|---|---|---|---|---|")
    total = [0.0] * 5
    for label, msg, read in cases:
        data = serialize_message(msg)
        enc = serialized.Encoder(data, read)
        values = serialized.numbers(read(data))
        fixed = read if read is serialized.stamp_ns else serialized.FixedLayout(data, read)
        t = (per_call(lambda d, t=type(msg): deserialize_message(d, t), data),
             per_call(read, data),
             per_call(fixed, data),
             per_call(lambda m: serialize_message(refill(m)), msg),
             per_call(lambda v: enc.write(*v), values))
        total = [a + b for a, b in zip(total, t)]
        print(f"| {label} | {len(data)} | " + " | ".join(f"{x * 1e6:.1f} µs" for x in t) + " |")
    print("| one lockstep step (each once) | | "
          + " | ".join(f"{x * 1e6:.1f} µs" for x in total) + " |")


def refill(msg):
    """Set the numbers of ``msg`` again, as a node does before publishing a message object."""
    if isinstance(msg, JointState):
        msg.position, msg.velocity, msg.effort = [0.1, 0.2], [0.3, 0.4], [1.0, 2.0]
    elif isinstance(msg, JointTrajectory):
        msg.points = [JointTrajectoryPoint(positions=[1.0, 2.0], velocities=[3.0, 4.0],
                                           accelerations=[5.0, 6.0])]
    elif isinstance(msg, Float64MultiArray):
        msg.data = [1.0, -1.0]
    else:
        msg.clock.sec, msg.clock.nanosec = 1, 2
    return msg


if __name__ == "__main__":
    main()
