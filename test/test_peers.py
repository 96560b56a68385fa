"""uw_manipulator.nodes._peers: subscribers and nodes whose process has gone, a stopping node
that does not wait for their acknowledgements (a killed reader stays matched for 20 s), and
predecessors that count as gone once their processes have ended."""

import os
import select
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from graphutil import next_domain, wait_until
from uw_manipulator.nodes import _peers

TOPIC = "/peers_probe"
#: A reader of TOPIC in a process of its own, which says when it has a message.
READER = """
import sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node("peers_reader")
node.create_subscription(Int32, "{topic}", lambda m: print("got", flush=True),
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.{reliability}))
rclpy.spin(node)
"""
#: A publisher on a topic, in a process of its own, under a node name given.
WRITER = """
import rclpy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node("{name}")
node.create_publisher(Int32, "{topic}", 10)
print("up", flush=True)
rclpy.spin(node)
"""


def _zombie():
    """A child that has exited and is not reaped yet (wait() it afterwards)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])

    def exited():
        with open(f"/proc/{p.pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    assert wait_until(exited, 30)
    return p


def _others_with_bits(pid: int) -> bool:
    """Whether a live process other than ``pid`` shares its low 16 bits."""
    return any(int(d) & 0xFFFF == pid & 0xFFFF and int(d) != pid
               for d in os.listdir("/proc") if d.isdigit())


def test_endpoint_process_reads_fast_dds_gids_only():
    gid = bytes([0x01, 0x0F, 0x78, 0xFD, 0x4D, 0x10, 0x7A, 0x88]) + bytes(8)
    assert _peers.endpoint_process(gid) == (b"\x78\xfd", 0x104D)
    assert _peers.endpoint_process(b"\x01\x10" + gid[2:]) is None     # another vendor
    assert _peers.endpoint_process(gid[:8]) is None


DDS_PROCESS = """
import rclpy
rclpy.init()
node = rclpy.create_node("peers_alive")
print("up", flush=True)
rclpy.spin(node)
"""


def test_process_alive_for_a_dds_process_not_a_zombie_nor_one_without_dds():
    """A participant's process, while it lives; not once it is a zombie, nor a process that
    runs no Fast DDS (which a dead participant's low pid bits may name: another pid of the
    same low bits, or its own pid taken again)."""
    z = _zombie()
    plain = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dds = subprocess.Popen([sys.executable, "-c", DDS_PROCESS], stdout=subprocess.PIPE,
                           text=True, env=dict(os.environ, ROS_DOMAIN_ID=str(next_domain()),
                                               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    try:
        assert _line(dds, 60).startswith("up")
        assert _peers.process_alive(dds.pid & 0xFFFF)
        for p in (z, plain):
            assert not _peers.process_alive(p.pid & 0xFFFF) or _others_with_bits(p.pid)
        # Killed, not yet reaped: a zombie, though it was seen running Fast DDS.
        dds.kill()
        assert wait_until(lambda: not _peers.process_alive(dds.pid & 0xFFFF)
                          or _others_with_bits(dds.pid), 30), \
            "a killed participant still counts as alive"
    finally:
        _stop(z, plain, dds)


def test_a_process_we_may_not_look_into_is_alive(monkeypatch):
    """Another user's process, or /proc mounted hidepid: EPERM, or maps we may not read, mean
    it exists and may run Fast DDS."""
    import errno

    plain = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        if _others_with_bits(plain.pid):
            pytest.skip("another process shares the plain one's low pid bits")
        assert not _peers.process_alive(plain.pid & 0xFFFF)     # runs no Fast DDS
        monkeypatch.setattr(_peers, "_maps_dds", lambda pid: None if pid != "self" else True)
        assert _peers.process_alive(plain.pid & 0xFFFF)
        monkeypatch.undo()

        def eperm(pid, sig):
            raise PermissionError(errno.EPERM, "Operation not permitted")
        monkeypatch.setattr(_peers.os, "kill", eperm)
        assert _peers.process_alive(plain.pid & 0xFFFF)
    finally:
        monkeypatch.undo()
        _stop(plain)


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


def _start(node, script: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(node.test_domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                            text=True, start_new_session=True)


def _line(p: subprocess.Popen, timeout: float) -> str:
    """The next line ``p`` prints, or "" after ``timeout`` s."""
    ready, _, _ = select.select([p.stdout], [], [], timeout)
    return p.stdout.readline() if ready else ""


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(10)


def _matched(pub, reader, timeout=30.0):
    """Publish until the reader process has one message (it is matched and acknowledges)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pub.get_subscription_count() >= 1:
            pub.publish(Int32(data=1))
            if _line(reader, 0.5).startswith("got"):
                return True
        time.sleep(0.02)
    return False


RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def test_a_killed_reader_is_named_gone_and_not_waited_for(node):
    """While the reader lives its topic has no gone reader and an unacknowledged sample is
    waited for; once it is killed (it stays matched), the wait ends after ACK_GONE_READER_S,
    and says why, where it used to take all of ``timeout``."""
    from uw_manipulator.nodes._common import ACK_GIVEN_UP, ACK_GONE, ACK_GONE_READER_S

    pub = node.create_publisher(Int32, TOPIC, RELIABLE)
    reader = _start(node, READER.format(topic=TOPIC, reliability="RELIABLE"))
    try:
        assert _matched(pub, reader), "the reader process never got a message"
        assert _peers.topics_with_gone_readers(node, [TOPIC]) == set()
        # A frozen reader lives: what it has not acknowledged is waited for, until given up.
        os.kill(reader.pid, signal.SIGSTOP)
        for k in range(20):
            pub.publish(Int32(data=k))
        t0 = time.monotonic()
        missing = node.wait_for_acks(3.0, give_up=lambda: time.monotonic() - t0 > 1.5)
        assert missing == {TOPIC: ACK_GIVEN_UP}, missing
        os.kill(reader.pid, signal.SIGKILL)
        reader.wait(10)
        assert pub.get_subscription_count() == 1        # still matched: its lease runs on
        assert _peers.topics_with_gone_readers(node, [TOPIC]) == {TOPIC}
        t0 = time.monotonic()
        missing = node.wait_for_acks(8.0)
        took = time.monotonic() - t0
        assert missing == {TOPIC: ACK_GONE}, missing
        assert ACK_GONE_READER_S <= took < 3.0, took
    finally:
        _stop(reader)


def test_a_killed_best_effort_reader_is_not_counted(node):
    """A best-effort reader is never waited for: dead, it holds nothing up."""
    pub = node.create_publisher(Int32, TOPIC, RELIABLE)
    reader = _start(node, READER.format(topic=TOPIC, reliability="BEST_EFFORT"))
    try:
        assert _matched(pub, reader), "the reader process never got a message"
        reader.kill()
        reader.wait(10)
        assert pub.get_subscription_count() == 1
        assert _peers.topics_with_gone_readers(node, [TOPIC]) == set()
    finally:
        _stop(reader)


def test_publisher_processes_names_each_writers_processes(node):
    """What a node notes of its predecessors: every process publishing under each name (a
    killed plant and the one started again share theirs)."""
    node.create_publisher(Int32, "/peers_other", 1)      # this host's id comes from ours
    topic = "/peers_written"
    node.create_subscription(Int32, topic, lambda m: None, 10)
    writers = [_start(node, WRITER.format(name="peers_writer", topic=topic)) for _ in range(2)]
    try:
        assert all(_line(w, 30).startswith("up") for w in writers)
        want = {("peers_writer", "/"): {w.pid & 0xFFFF for w in writers}}
        assert wait_until(lambda: _peers.publisher_processes(node, [topic]) == want, 30,
                          0.02), node.get_publishers_info_by_topic(topic)
    finally:
        _stop(*writers)


class _View:
    """A graph view in which every node shows an endpoint, or none (a departure half lost)."""

    def __init__(self, endpoints: bool):
        self.endpoints = [("/t", ["std_msgs/msg/Int32"])] if endpoints else []

    def get_publisher_names_and_types_by_node(self, name, namespace):
        return self.endpoints

    get_subscriber_names_and_types_by_node = get_publisher_names_and_types_by_node
    get_service_names_and_types_by_node = get_publisher_names_and_types_by_node


def _until_gone(leaving, name) -> float:
    """How long ``leaving(name, "/")`` stays true (s), polled as the nodes poll."""
    t0 = time.monotonic()
    while leaving(name, "/"):
        assert time.monotonic() - t0 < 10
        time.sleep(0.005)
    return time.monotonic() - t0


def test_a_node_whose_processes_ended_counts_as_gone_soon_after():
    """Every process of a name ended: gone ENDED_SETTLE_S later, whether its endpoints still
    show (killed) or not (a lost departure); one of them alive (a plant started again), or
    none known: it is leaving while its endpoints show, and after the hollow rule's time."""
    from uw_manipulator.nodes._spin import ENDED_SETTLE_S, unless_hollow

    dead = _zombie()
    dead.wait()
    if _peers.process_alive(dead.pid & 0xFFFF):
        pytest.skip("another process shares the ended one's low pid bits")
    me = os.getpid() & 0xFFFF
    processes = {("plant", "/"): {dead.pid & 0xFFFF},
                 ("trajectory", "/"): {dead.pid & 0xFFFF, me}}
    for endpoints in (True, False):
        said = []
        leaving = unless_hollow(_View(endpoints), lambda n, ns: True, hollow_s=0.3,
                                say=lambda *a: said.append(a), processes=processes)
        assert ENDED_SETTLE_S <= _until_gone(leaving, "plant") < ENDED_SETTLE_S + 1.0
        assert said == [("plant", "/", "its process has ended")]
    lost = "it has had no endpoint for 0.3 s but its name stays in the graph (its departure " \
           "was lost)"
    assert leaving("controller", "/")           # its hollow time starts now
    assert _until_gone(leaving, "trajectory") >= 0.3
    assert not leaving("controller", "/")       # the 0.3 s have passed for it too
    assert said[1:] == [("trajectory", "/", lost), ("controller", "/", lost)]
    # With endpoints, a node with a live process, or none known, is leaving while they show.
    leaving = unless_hollow(_View(True), lambda n, ns: True, hollow_s=0.0, processes=processes)
    time.sleep(ENDED_SETTLE_S)
    assert leaving("trajectory", "/") and leaving("controller", "/")
    time.sleep(ENDED_SETTLE_S)
    assert leaving("trajectory", "/") and leaving("controller", "/")


def test_a_node_notes_its_predecessors_processes_when_it_connects():
    """The trajectory, once connected to a plant's /clock, knows that plant's process (here
    this one): what its ordered departure needs should the plant be killed or discovery lose
    its departure."""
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
        assert traj.peer_processes == {("plant", "/"): {os.getpid() & 0xFFFF}}
        loop.destroy()
        plant.destroy_node()
        traj.destroy_node()
    finally:
        rclpy.try_shutdown()
