"""The lockstep graph's message pattern with no computation: the floor our nodes are held to.

Run as three processes (``bench/bench_graph.py`` does this)::

    python bench/lockstep_floor.py controller [OPTIONS] &
    python bench/lockstep_floor.py trajectory [OPTIONS] &
    python bench/lockstep_floor.py plant [OPTIONS]      # prints "rtf R cycle C"

Same topics, message types, QoS and executor (:class:`~uw_manipulator.nodes._spin.WaitLoop`) as
the real graph, and the same pattern per step: the plant sends ``/clock`` and ``/joint_states``
for t_k, the trajectory answers each tick with the reference one step ahead, the controller
replies to each state once its reference is there, and the plant takes the command as the start
of the next step.  Nothing is integrated, no control law is run, no parameter is declared and no
sim clock is kept: whatever real-time factor this reaches is the most the real nodes could reach
on the machine, whatever their Python costs.

Options: ``--steps N`` (plant, default 10000), ``--order clock-first|state-first`` (plant; the
real plant sends ``/clock`` first, so that a recorder logs each state at its own tick),
``--topic-prefix P`` (default ``/floor``: never mixes with a real graph in the same domain).
"""

from __future__ import annotations

import argparse
import time

import rclpy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uw_manipulator.nodes._common import DATA_QOS, JOINT_NAMES
from uw_manipulator.nodes._spin import WaitLoop
from uw_manipulator.simtime import set_stamp, stamp_ns

DT_NS = 1_000_000
WARM_UP = 200        # steps run before the clock starts


class Finished(Exception):
    pass


def plant(node, topics, steps: int, order: str) -> None:
    clock_pub = node.create_publisher(Clock, topics["clock"], DATA_QOS)
    state_pub = node.create_publisher(JointState, topics["state"], DATA_QOS)
    tick, state = Clock(), JointState(name=list(JOINT_NAMES))
    run = {"k": 0, "t0": 0.0}

    def send():
        set_stamp(tick.clock, run["k"] * DT_NS)
        state.header.stamp = tick.clock
        state.position, state.velocity, state.effort = [0.1, 0.2], [0.3, 0.4], [1.0, 2.0]
        if order == "state-first":
            state_pub.publish(state)
            clock_pub.publish(tick)
        else:
            clock_pub.publish(tick)
            state_pub.publish(state)

    def on_command(msg):
        run["k"] += 1
        if run["k"] == WARM_UP:
            run["t0"] = time.perf_counter()
        elif run["k"] == WARM_UP + steps:
            wall = time.perf_counter() - run["t0"]
            print(f"rtf {steps * DT_NS * 1e-9 / wall:.3f} cycle {wall / steps * 1e6:.1f}",
                  flush=True)
            raise Finished
        send()

    cmd_sub = node.create_subscription(Float64MultiArray, topics["command"], on_command,
                                       DATA_QOS)
    loop = WaitLoop(node)
    try:
        while not (clock_pub.get_subscription_count() >= 1
                   and state_pub.get_subscription_count() >= 1
                   and cmd_sub.get_publisher_count() >= 1):
            loop.spin_once(50_000_000)
        time.sleep(1.0)       # let the other sides match us too (a volatile tick 0 is lost)
        send()
        while rclpy.ok():
            loop.spin_once()
    finally:
        loop.destroy()


def trajectory(node, topics) -> None:
    pub = node.create_publisher(JointTrajectory, topics["reference"], DATA_QOS)
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    sent = set()

    def on_clock(m):
        t_ns = stamp_ns(m.clock)
        # Lookahead 1 (the trajectory's default until 2026-12-21): one reference a tick.
        for t in (t_ns, t_ns + DT_NS):
            if t not in sent:
                sent.add(t)
                set_stamp(msg.header.stamp, t)
                msg.points = [JointTrajectoryPoint(positions=[0.1, 0.2], velocities=[0.0, 0.0],
                                                   accelerations=[0.0, 0.0])]
                pub.publish(msg)

    node.create_subscription(Clock, topics["clock"], on_clock, DATA_QOS)
    spin(node)


def controller(node, topics) -> None:
    pub = node.create_publisher(Float64MultiArray, topics["command"], DATA_QOS)
    cmd = Float64MultiArray(data=[0.0, 0.0])
    states, refs = set(), set()

    def offer(store, t_ns):
        store.add(t_ns)
        if t_ns in states and t_ns in refs:
            states.discard(t_ns)
            refs.discard(t_ns)
            pub.publish(cmd)

    node.create_subscription(JointState, topics["state"],
                             lambda m: offer(states, stamp_ns(m.header.stamp)), DATA_QOS)
    node.create_subscription(JointTrajectory, topics["reference"],
                             lambda m: offer(refs, stamp_ns(m.header.stamp)), DATA_QOS)
    spin(node)


def spin(node) -> None:
    loop = WaitLoop(node)
    try:
        while rclpy.ok():
            loop.spin_once()
    finally:
        loop.destroy()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("role", choices=("plant", "trajectory", "controller"))
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--order", choices=("clock-first", "state-first"), default="clock-first")
    ap.add_argument("--topic-prefix", default="/floor")
    a = ap.parse_args(argv)
    p = a.topic_prefix.rstrip("/")
    topics = {"clock": f"{p}/clock", "state": f"{p}/joint_states",
              "reference": f"{p}/reference_trajectory", "command": f"{p}/commands"}
    rclpy.init()
    node = rclpy.create_node(f"floor_{a.role}")
    try:
        if a.role == "plant":
            plant(node, topics, a.steps, a.order)
        elif a.role == "trajectory":
            trajectory(node, topics)
        else:
            controller(node, topics)
    except (Finished, KeyboardInterrupt):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
