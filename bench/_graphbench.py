"""Shared by the graph benchmarks: a ROS domain of their own, a probe on it, whole commands timed.

Every process a benchmark starts runs in its own process group and is ended by its id.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
#: A domain outside the test suite's blocks (1..100).
DOMAIN = 150 + os.getpid() % 50


def env(domain: int = DOMAIN) -> dict:
    from uw_manipulator.launcher import node_env

    return node_env(domain)


def cli(*args: str) -> list[str]:
    """``uw-manipulator ARGS`` with this interpreter and the installed package (``-P``: from a
    checkout, ``-m`` would import the checkout's copy, whose numba cache is another)."""
    return [sys.executable, "-P", "-m", "uw_manipulator.cli", *args]


def kill_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    p.wait()


class StateWatch:
    """Wall times (monotonic) of the first and last ``/joint_states`` of a run, seen by a node
    of our own on the benchmark's domain."""

    def __init__(self, domain: int = DOMAIN, topic: str = "/joint_states"):
        import rclpy
        from rclpy.context import Context
        from sensor_msgs.msg import JointState

        from uw_manipulator.nodes._common import DATA_QOS
        from uw_manipulator.nodes._spin import WaitLoop

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        # Our nodes' discovery timing (50 ms apart at first, then every 0.5 s; Fast DDS: 3 s):
        # a plant that waits for this watch would otherwise wait up to 3 s for it to show.
        from uw_manipulator.nodes._boot import use_fastdds_profile
        use_fastdds_profile()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(f"bench_watch_{os.getpid()}", context=self.context,
                                      start_parameter_services=False)
        self.first = self.last = None
        self.count = 0

        def on_state(_msg):
            now = time.monotonic()
            self.first = self.first or now
            self.last = now
            self.count += 1
        self.node.create_subscription(JointState, topic, on_state, DATA_QOS)
        self.loop = WaitLoop(self.node)

    def reset(self):
        self.first = self.last = None
        self.count = 0

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.loop.spin_once(int(min(0.01, max(0.0, end - time.monotonic())) * 1e9))

    def close(self):
        import rclpy

        self.loop.destroy()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run_and_watch(args: list[str], watch: StateWatch, timeout: float = 300.0,
                  interrupt_after: float | None = None, run_dir: Path | None = None) -> dict:
    """Run a command; first step, last step and exit as seconds after the command started."""
    watch.reset()
    t0 = time.monotonic()
    # SIGINT as from a terminal: a benchmark started in the background would pass it on
    # ignored, and a signal in the command's first milliseconds would be dropped.
    p = subprocess.Popen(args, env=env(), start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    stopped = None
    try:
        while p.poll() is None:
            now = time.monotonic()
            if now - t0 > timeout:
                raise TimeoutError(f"{' '.join(args)} still running after {timeout} s")
            if interrupt_after is not None and stopped is None and now - t0 >= interrupt_after:
                p.send_signal(signal.SIGINT)
                stopped = now
            watch.spin(0.005)
        t_exit = time.monotonic()
        err = p.stderr.read()
    finally:
        kill_group(p)
    from uw_manipulator.launcher import graph_processes

    left = graph_processes(run_dir) if run_dir is not None else []

    def rel(t):
        return None if t is None else t - t0
    return {"rc": p.returncode, "first_step": rel(watch.first), "last_step": rel(watch.last),
            "exit": t_exit - t0, "states": watch.count, "interrupted_at": rel(stopped),
            "left_behind": left, "stderr": err}
