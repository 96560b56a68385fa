"""uw_manipulator.nodes._peers: subscribers whose process has gone, and a stopping node that
does not wait for their acknowledgements (a killed reader stays matched for 20 s)."""

import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from graphutil import next_domain
from uw_manipulator.nodes import _peers

TOPIC = "/peers_probe"
#: A reliable reader of TOPIC in a process of its own, which says when it has a message.
READER = f"""
import sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node("peers_reader")
node.create_subscription(Int32, "{TOPIC}", lambda m: print("got", flush=True),
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
rclpy.spin(node)
"""


def test_endpoint_process_reads_fast_dds_gids_only():
    gid = bytes([0x01, 0x0F, 0x78, 0xFD, 0x4D, 0x10, 0x7A, 0x88]) + bytes(8)
    assert _peers.endpoint_process(gid) == (b"\x78\xfd", 0x104D)
    assert _peers.endpoint_process(b"\x01\x10" + gid[2:]) is None     # another vendor
    assert _peers.endpoint_process(gid[:8]) is None


def test_process_alive_for_this_process_and_not_for_a_zombie():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        stat = f"/proc/{p.pid}/stat"
        end = time.monotonic() + 30
        while open(stat).read().rsplit(")", 1)[1].split()[0] != "Z":   # exited, not reaped
            assert time.monotonic() < end
            time.sleep(0.01)
        others = {int(d) & 0xFFFF for d in os.listdir("/proc")
                  if d.isdigit() and int(d) != p.pid}
        assert _peers.process_alive(os.getpid() & 0xFFFF)
        assert _peers.process_alive(p.pid & 0xFFFF) == (p.pid & 0xFFFF in others)
    finally:
        p.wait()


@pytest.fixture
def node():
    ctx = Context()
    domain = next_domain()
    rclpy.init(context=ctx, domain_id=domain)
    from uw_manipulator.nodes._common import SchemaNode

    # A plant's node, without its parameter services: only its publishers matter here.
    n = SchemaNode("plant", context=ctx, start_parameter_services=False)
    n.test_domain = domain
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _reader(domain: int) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen([sys.executable, "-c", READER], env=env, stdout=subprocess.PIPE,
                            text=True, start_new_session=True)


def _matched(node, pub, reader, timeout=30.0):
    """Publish until the reader process has one message (it is matched and acknowledges)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pub.get_subscription_count() >= 1:
            pub.publish(Int32(data=1))
            if reader.stdout.readline().startswith("got"):
                return True
        time.sleep(0.02)
    return False


def test_a_killed_reader_is_named_gone_and_not_waited_for(node):
    """While the reader lives its topic has no gone reader and an unacknowledged sample is
    waited for; once it is killed (it stays matched), the wait ends within a second, and says
    why, where it used to take all of ``timeout``."""
    from uw_manipulator.nodes._common import ACK_GIVEN_UP, ACK_GONE

    pub = node.create_publisher(Int32, TOPIC,
                                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    reader = _reader(node.test_domain)
    try:
        assert _matched(node, pub, reader), "the reader process never got a message"
        assert _peers.topics_with_gone_readers(node, [TOPIC]) == set()
        # A frozen reader lives: what it has not acknowledged is waited for, until given up.
        os.kill(reader.pid, signal.SIGSTOP)
        for k in range(20):
            pub.publish(Int32(data=k))
        t0 = time.monotonic()
        missing = node.wait_for_acks(1.0, give_up=lambda: time.monotonic() - t0 > 0.7)
        assert missing == {TOPIC: ACK_GIVEN_UP}, missing
        assert time.monotonic() - t0 >= 0.7
        os.kill(reader.pid, signal.SIGKILL)
        reader.wait(10)
        assert pub.get_subscription_count() == 1        # still matched: its lease runs on
        assert _peers.topics_with_gone_readers(node, [TOPIC]) == {TOPIC}
        t0 = time.monotonic()
        missing = node.wait_for_acks(8.0)
        took = time.monotonic() - t0
        assert missing == {TOPIC: ACK_GONE}, missing
        assert took < 2.0, took
    finally:
        if reader.poll() is None:
            reader.kill()
            reader.wait(10)


WRITER = """
import rclpy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node("peers_writer")
node.create_publisher(Int32, "{topic}", 10)
print("up", flush=True)
rclpy.spin(node)
"""


def test_publisher_processes_names_each_writers_process(node):
    """What a node notes of its predecessors: the process of each publisher it sees."""
    node.create_publisher(Int32, "/peers_other", 1)      # this host's id comes from ours
    topic = "/peers_written"
    node.create_subscription(Int32, topic, lambda m: None, 10)
    env = dict(os.environ, ROS_DOMAIN_ID=str(node.test_domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    writer = subprocess.Popen([sys.executable, "-c", WRITER.format(topic=topic)], env=env,
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert writer.stdout.readline().startswith("up")
        end = time.monotonic() + 30
        while ("peers_writer", "/") not in _peers.publisher_processes(node, [topic]):
            assert time.monotonic() < end, node.get_publishers_info_by_topic(topic)
            time.sleep(0.02)
        assert _peers.publisher_processes(node, [topic]) == {
            ("peers_writer", "/"): writer.pid & 0xFFFF}
    finally:
        writer.kill()
        writer.wait(10)


class _View:
    """A graph view in which every node shows an endpoint, or none (a departure half lost)."""

    def __init__(self, endpoints: bool):
        self.endpoints = [("/t", ["std_msgs/msg/Int32"])] if endpoints else []

    def get_publisher_names_and_types_by_node(self, name, namespace):
        return self.endpoints

    get_subscriber_names_and_types_by_node = get_publisher_names_and_types_by_node
    get_service_names_and_types_by_node = get_publisher_names_and_types_by_node


def test_a_node_whose_process_ended_counts_as_gone_at_once():
    """Ended: gone, whether its endpoints still show (killed) or not (a lost departure); a live
    process, or an unknown one, with no endpoint: after the hollow rule's time."""
    from uw_manipulator.nodes._spin import unless_hollow

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    if _peers.process_alive(dead.pid & 0xFFFF):
        pytest.skip("another process shares the ended one's low pid bits")
    processes = {("plant", "/"): dead.pid & 0xFFFF, ("trajectory", "/"): os.getpid() & 0xFFFF}
    for endpoints in (True, False):
        said = []
        leaving = unless_hollow(_View(endpoints), lambda n, ns: True, hollow_s=0.3,
                                say=lambda *a: said.append(a), processes=processes)
        assert not leaving("plant", "/")
        assert said == [("plant", "/", "its process has ended")]
    lost = "it has had no endpoint for 0.3 s but its name stays in the graph (its departure " \
           "was lost)"
    t0 = time.monotonic()
    assert leaving("trajectory", "/") and leaving("controller", "/")
    while leaving("trajectory", "/"):
        time.sleep(0.01)
    assert time.monotonic() - t0 >= 0.3
    assert not leaving("controller", "/")
    assert said[1:] == [("trajectory", "/", lost), ("controller", "/", lost)]
    # With endpoints, a live process is leaving for as long as they show.
    leaving = unless_hollow(_View(True), lambda n, ns: True, hollow_s=0.0, processes=processes)
    assert leaving("trajectory", "/") and leaving("controller", "/")


def test_a_node_notes_its_predecessors_processes_when_it_connects():
    """The trajectory, once connected to a plant's /clock, knows that plant's process (here
    this one): what its ordered departure needs should discovery lose the plant's."""
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from uw_manipulator.nodes._common import DATA_QOS
    from uw_manipulator.nodes._spin import WaitLoop
    from uw_manipulator.nodes.trajectory import TrajectoryNode

    rclpy.init(domain_id=next_domain())
    try:
        traj = TrajectoryNode()
        plant = rclpy.create_node("plant")
        plant.create_publisher(Clock, "/clock", DATA_QOS)
        # The trajectory is connected once its references have a reader too.
        plant.create_subscription(JointTrajectory, "/reference_trajectory", lambda m: None,
                                  DATA_QOS)
        loop = WaitLoop(traj)
        end = time.monotonic() + 30
        while not traj.peer_processes:
            assert time.monotonic() < end, "the trajectory never connected"
            loop.spin_once(20_000_000)
        assert traj.peer_processes == {("plant", "/"): os.getpid() & 0xFFFF}
        loop.destroy()
        plant.destroy_node()
        traj.destroy_node()
    finally:
        rclpy.try_shutdown()
