"""WaitLoop, the lean executor every node spins with: same callbacks as rclpy's executor."""

import signal
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import Int32

from graphutil import next_domain
from uw_manipulator.nodes._spin import WaitLoop, follow_out, take_all


@pytest.fixture
def ctx():
    c = Context()
    rclpy.init(context=c, domain_id=next_domain())
    try:
        yield c
    finally:
        rclpy.try_shutdown(context=c)


def spin_until(loop: WaitLoop, cond, timeout=10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        loop.spin_once(20_000_000)
    return cond()


def test_subscription_gets_every_message_in_order(ctx):
    node = rclpy.create_node("spin_sub", context=ctx)
    got, raw = [], []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Int32, "/n", lambda m: got.append(m.data), qos)
    node.create_subscription(Int32, "/n", raw.append, qos, raw=True)
    pub = node.create_publisher(Int32, "/n", qos)
    loop = WaitLoop(node)
    for k in range(50):
        pub.publish(Int32(data=k))
    assert spin_until(loop, lambda: len(got) == 50 and len(raw) == 50)
    assert got == list(range(50))
    assert all(isinstance(b, bytes) for b in raw)
    loop.destroy()
    node.destroy_node()


def test_take_all_serves_a_burst_and_stops_at_a_subscription_destroyed_in_it(ctx):
    """take_all hands every held message to the callback (with message info when the callback
    takes it), and a callback that destroys its subscription ends the burst cleanly."""
    node = rclpy.create_node("spin_take", context=ctx)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    seen, infos = [], []
    sub_info = node.create_subscription(
        Int32, "/t", lambda m, info: (seen.append(m.data), infos.append(info)), qos)
    kept = []

    def destroy_at_5(m):
        kept.append(m.data)
        if m.data == 5:
            node.destroy_subscription(sub_gone)
    sub_gone = node.create_subscription(Int32, "/t", destroy_at_5, qos)
    pub = node.create_publisher(Int32, "/t", qos)
    assert spin_until(WaitLoop(node), lambda: pub.get_subscription_count() == 2)
    for k in range(20):
        pub.publish(Int32(data=k))
    end = time.monotonic() + 10
    while len(seen) < 20 and time.monotonic() < end:
        take_all(sub_info)
    assert seen == list(range(20))
    assert [i["publication_sequence_number"] for i in infos] == list(range(1, 21))
    while not kept and time.monotonic() < end:
        take_all(sub_gone)
    while kept[-1] < 5 and time.monotonic() < end:
        take_all(sub_gone)
    assert kept == list(range(6))
    assert take_all(sub_gone) == 0
    node.destroy_node()


def test_timers_fire_and_a_timer_destroyed_in_a_callback_stops(ctx):
    node = rclpy.create_node("spin_timer", context=ctx)
    ticks = {"a": 0, "b": 0}

    def on_a():
        ticks["a"] += 1
        if ticks["a"] == 3:
            node.destroy_timer(ta)

    def on_b():
        ticks["b"] += 1
    ta = node.create_timer(0.01, on_a)
    node.create_timer(0.01, on_b)
    loop = WaitLoop(node)
    assert spin_until(loop, lambda: ticks["b"] >= 10)
    assert ticks["a"] == 3
    loop.destroy()
    node.destroy_node()


def test_a_callback_that_feeds_itself_does_not_starve_the_timers(ctx):
    """Each message brings two more (as a lockstep plant fed by two controllers does): a wait
    takes at most the history's depth, so the timer still runs and can stop it."""
    node = rclpy.create_node("spin_feed", context=ctx)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Int32, "/feed", qos)
    taken = []

    def on_msg(m):
        taken.append(m.data)
        pub.publish(Int32(data=m.data + 1))
        pub.publish(Int32(data=m.data + 1))
    node.create_subscription(Int32, "/feed", on_msg, qos)
    fired = []
    node.create_timer(0.001, lambda: fired.append(len(taken)))
    loop = WaitLoop(node)
    assert spin_until(loop, lambda: pub.get_subscription_count() == 1)
    fired.clear()
    pub.publish(Int32(data=0))
    # Three timer calls after the first message was taken (one may come before it).
    assert spin_until(loop, lambda: sum(1 for n in fired if n > 0) >= 3)
    # Between two timer calls at most a few waits' worth (10 each), never a runaway burst.
    assert max(b - a for a, b in zip(fired, fired[1:])) <= 200, fired
    loop.destroy()
    node.destroy_node()


def test_parameter_service_answers_a_client(ctx):
    """Services are served (on the loop's slower 'cold' cadence) like under rclpy.spin."""
    node = rclpy.create_node("spin_srv", context=ctx)
    node.declare_parameter("gain", 1.0)
    client_node = rclpy.create_node("spin_client", context=ctx)
    cli = client_node.create_client(SetParameters, "/spin_srv/set_parameters")
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(client_node)
    loop = WaitLoop(node)
    assert spin_until(loop, lambda: (ex.spin_once(0.01), cli.service_is_ready())[1])
    fut = cli.call_async(SetParameters.Request(
        parameters=[Parameter("gain", value=2.5).to_parameter_msg()]))
    assert spin_until(loop, lambda: (ex.spin_once(0.01), fut.done())[1])
    assert fut.result().results[0].successful
    assert node.get_parameter("gain").value == 2.5
    ex.shutdown()
    loop.destroy()
    client_node.destroy_node()
    node.destroy_node()


def test_qos_event_handlers_run(ctx):
    """An incompatible-QoS event reaches the subscription's event callback."""
    node = rclpy.create_node("spin_events", context=ctx)
    events = []
    cbs = SubscriptionEventCallbacks(incompatible_qos=events.append)
    node.create_subscription(Int32, "/q", lambda m: None,
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                             event_callbacks=cbs)
    node.create_publisher(Int32, "/q", QoSProfile(depth=1,
                                                  reliability=ReliabilityPolicy.BEST_EFFORT))
    loop = WaitLoop(node)
    assert spin_until(loop, lambda: bool(events))
    assert events[0].total_count >= 1
    loop.destroy()
    node.destroy_node()


def test_shutdown_ends_spin(ctx):
    node = rclpy.create_node("spin_stop", context=ctx)
    node.create_timer(0.01, lambda: rclpy.shutdown(context=ctx))
    loop = WaitLoop(node)
    t0 = time.monotonic()
    loop.spin()
    assert time.monotonic() - t0 < 5.0
    assert not ctx.ok()
    loop.destroy()
    node.destroy_node()


SIGNAL_SCRIPT = """
import os, signal, sys, time
import rclpy
from rclpy.signals import SignalHandlerOptions
from uw_manipulator.nodes._spin import SignalStop, WaitLoop
stop = SignalStop()
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
try:
    os.kill(os.getpid(), signal.SIGINT)      # while 'building': KeyboardInterrupt here
    time.sleep(1.0)
    print("not interrupted")
except KeyboardInterrupt:
    print("building: KeyboardInterrupt")
stop = SignalStop()                           # a fresh one for the spinning phase
node = rclpy.create_node("sigstop")
node.create_timer(0.2, lambda: os.kill(os.getpid(), signal.SIGTERM))
loop = WaitLoop(node, stop)
t0 = time.monotonic()
loop.spin()
print(f"spinning: stopped by {stop.signum} after {time.monotonic() - t0:.2f} s", flush=True)
loop.destroy()
node.destroy_node()
rclpy.shutdown()
"""


def test_signal_stop_interrupts_building_and_ends_spin():
    import subprocess
    import sys

    from graphutil import graph_env

    r = subprocess.run([sys.executable, "-P", "-c", SIGNAL_SCRIPT], env=graph_env(next_domain()),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "building: KeyboardInterrupt"
    # Stopped by the signal (a spin it did not end would run into the 60 s timeout); how soon
    # is a benchmark's business, not a test's.
    assert lines[1].startswith(f"spinning: stopped by {int(signal.SIGTERM)} after ")


class _GraphView:
    """A node's view of the graph for ``follow_out``: the names in it, look by look (the last
    look repeats)."""

    def __init__(self, *looks):
        self.looks = list(looks)
        self.k = 0

    def get_node_names_and_namespaces(self):
        names = self.looks[min(self.k, len(self.looks) - 1)]
        self.k += 1
        return [(n, "/") for n in names]


def _before_recorder(name, ns):
    return name in ("plant", "trajectory", "fsmc_controller")


def test_follow_out_leaves_after_predecessors_that_leave_too():
    """A graph signalled at once: the plant leaves first, the trajectory next; the recorder
    goes once both have, not at the end of its grace."""
    view = _GraphView(["plant", "trajectory", "recorder"], ["plant", "trajectory", "recorder"],
                      ["trajectory", "recorder"], ["trajectory", "recorder"], ["recorder"])
    assert follow_out(view, _before_recorder, grace=60.0, timeout=60.0, settle=0.0) \
        == "followed"
    assert view.k >= 5                      # it looked until both had gone


def test_follow_out_does_not_wait_for_peers_that_stay():
    view = _GraphView(["plant", "trajectory", "fsmc_controller", "recorder"])
    assert follow_out(view, _before_recorder, grace=0.05, timeout=60.0, settle=0.0) \
        == "stayed"


def test_follow_out_needs_no_wait_when_the_predecessors_are_gone():
    """``uw-manipulator run`` stops the nodes one after the other: each finds the ones before
    it gone at its first look."""
    view = _GraphView(["recorder"])
    assert follow_out(view, _before_recorder, grace=60.0, timeout=60.0, settle=0.0) == "absent"
    assert view.k == 1


def test_follow_out_gives_up_when_asked_and_times_out_on_a_peer_that_hangs():
    stuck = _GraphView(["plant", "trajectory"], ["trajectory"])     # the trajectory never goes
    assert follow_out(stuck, _before_recorder, grace=60.0, timeout=0.05, settle=0.0) \
        == "timeout"
    asked = iter([False, False, True])
    view = _GraphView(["plant"])
    assert follow_out(view, _before_recorder, grace=60.0, timeout=60.0, settle=0.0,
                      give_up=lambda: next(asked, True)) == "given up"
