"""The recorder node: log times, loss counting, a full disk (in process and as a process)."""

import json
import signal

import pytest
import rclpy
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from graphutil import next_domain
from uw_manipulator.bag import iter_messages, read_metadata


@pytest.fixture
def recorder(tmp_path):
    """A RecorderNode in this process, subscribed to /clock and /x, spun by hand."""
    from uw_manipulator.nodes.recorder import RecorderNode

    def make(*params):
        rclpy.init(args=["--ros-args", "-p", "use_sim_time:=true",
                         "-p", f"bag:={tmp_path / 'b'}", "-p", "discovery_period:=0.0",
                         "-p", "subscribe_at_start:=['/clock=rosgraph_msgs/msg/Clock',"
                               "'/x=std_msgs/msg/Float64MultiArray']", *params],
                   domain_id=next_domain())
        made.append(RecorderNode())
        return made[-1]
    made = []
    try:
        yield make
    finally:
        for rec in made:
            rec.destroy_node()
        rclpy.try_shutdown()


def tick(sec, nsec=0):
    return serialize_message(Clock(clock=Time(sec=sec, nanosec=nsec)))


def info(src, seq):
    return {"source_timestamp": src, "publication_sequence_number": seq}


def test_recorder_clock_follows_the_clock_it_records(recorder):
    """The recorder's own /clock subscription also drives its ROS clock: no second one."""
    rec = recorder()
    clock_subs = [s for s in rec.subscriptions if s.topic_name == "/clock"]
    assert clock_subs == [rec.topics["/clock"].sub]
    rec.record([(rec.topics["/clock"], tick(2, 9), info(1, 1))])
    assert rec.get_clock().now().nanoseconds == 2_000_000_009


def test_a_clock_message_without_a_valid_tick_is_recorded_not_fatal(recorder, tmp_path):
    """A /clock sample the recorder cannot read a tick from (another encapsulation, cut, a
    negative time) is recorded like any other message and leaves its clock alone (it used to
    raise out of the take loop and end the recorder)."""
    rec = recorder()
    clock = rec.topics["/clock"]
    bad = [b"\x00\x07\x00\x00" + bytes(8), tick(1)[:6],
           serialize_message(Clock(clock=Time(sec=-5, nanosec=0)))]
    rec.record([(clock, tick(2), info(1, 1))] +
               [(clock, b, info(2 + k, 2 + k)) for k, b in enumerate(bad)] +
               [(clock, tick(3), info(9, 5))])
    assert rec.get_clock().now().nanoseconds == 3_000_000_000
    rec.writer.close()
    got = [data for _, _, _, data in iter_messages(tmp_path / "b", ["/clock"])]
    assert len(got) == 5 and all(b in got for b in bad)


def test_a_message_waits_for_the_tick_after_it_and_is_logged_at_the_one_before(recorder, tmp_path):
    rec = recorder()
    clock, x = rec.topics["/clock"], rec.topics["/x"]
    data = serialize_message(Float64MultiArray(data=[1.0]))
    rec.record([(clock, tick(0, 1000), info(10, 1))])
    rec.record([(x, data, info(25, 1))])           # sent after tick 1000, taken before 2000
    assert len(rec.pending) == 1                   # its tick is not final yet
    rec.record([(clock, tick(0, 2000), info(20, 2))])   # sent before it: not final either
    assert len(rec.pending) == 1
    rec.record([(clock, tick(0, 3000), info(30, 3))])
    assert rec.pending == []
    rec.on_shutdown()
    logged = [(topic, t) for topic, _, t, _ in iter_messages(tmp_path / "b")]
    assert ("/x", 2000) in logged


def test_gaps_in_sequence_numbers_are_lost_messages(recorder, tmp_path, capsys):
    rec = recorder()
    x = rec.topics["/x"]
    data = serialize_message(Float64MultiArray(data=[1.0]))
    rec.record([(x, data, info(k, seq)) for k, seq in enumerate([1, 2, 3, 10, 11, 12])])
    rec.on_shutdown()
    meta = read_metadata(tmp_path / "b")
    assert json.loads(meta["custom_data"]["lost_messages"])["/x"] == 6
    assert meta["custom_data"]["lost_messages_total"] == "6"
    assert "6 lost" in capsys.readouterr().out


def test_recorder_on_a_full_disk_ends_with_one_error_line(recorder, tmp_path):
    """A full disk ends the recorder with exit 1 and a line naming the bag, not a traceback."""
    from test_bag import fill_disk
    from uw_manipulator.bag import BagError
    from uw_manipulator.nodes._common import NodeFinished

    rec = recorder("-p", "chunk_size:=4096", "-p", "compression:=none")
    fill_disk(rec.writer)
    clock = rec.topics["/clock"]
    with pytest.raises(NodeFinished) as fin:
        for k in range(10_000):
            rec.record([(clock, tick(0, k), info(k, k + 1))])
    assert fin.value.code == 1
    assert str(fin.value).startswith(f"error: cannot write bag {tmp_path / 'b'}: No space")
    with pytest.raises(BagError, match="bag-repair"):   # run_node prints it as one line
        rec.on_shutdown()


BURST = """
import sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from rclpy.serialization import serialize_message
from rclpy.duration import Duration
from std_msgs.msg import Float64MultiArray
n = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node('burst')
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                 reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Float64MultiArray, '/burst', qos)
data = serialize_message(Float64MultiArray(data=[0.5] * 16))
while pub.get_subscription_count() < 1:
    rclpy.spin_once(node, timeout_sec=0.01)
# One sample acknowledged before the freeze: the recorder's reference for the gaps that follow
# (without it every overwritten sample would be 'missed before the first', not lost).
pub.publish(data)
if not pub.wait_for_all_acked(Duration(seconds=30)):
    sys.exit(3)
sys.stdout.write('matched\\n'); sys.stdout.flush()
sys.stdin.readline()                      # the test has frozen the recorder
for _ in range(n - 1):
    pub.publish(data)
sys.stdout.write('sent\\n'); sys.stdout.flush()
sys.stdin.readline()                      # the recorder runs again
pub.wait_for_all_acked(Duration(seconds=30))
node.destroy_node(); rclpy.shutdown()
"""


def test_a_forced_loss_is_counted_and_reported(graph, tmp_path):
    """A KEEP_LAST(10) writer bursting at a recorder frozen by SIGSTOP overwrites what the
    recorder has not acknowledged: the samples never arrive, and the recorder counts every one
    of them from the gaps in the writer's sequence numbers."""
    import subprocess
    import sys

    n = 2000
    bag = tmp_path / "burst"
    rec = graph.node("recorder", "-p", f"bag:={bag}", "-p", "discovery_period:=0.0",
                     "-p", "subscribe_at_start:=['/burst=std_msgs/msg/Float64MultiArray']")
    burst = subprocess.Popen([sys.executable, "-P", "-c", BURST, str(n)], env=graph.env, text=True,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             start_new_session=True)
    try:
        assert burst.stdout.readline() == "matched\n"
        rec.signal(signal.SIGSTOP)
        burst.stdin.write("go\n")
        burst.stdin.flush()
        assert burst.stdout.readline() == "sent\n"
        rec.signal(signal.SIGCONT)
        burst.stdin.write("go\n")
        burst.stdin.flush()
        assert burst.wait(60) == 0
    finally:
        if burst.poll() is None:
            burst.kill()
        rec.signal(signal.SIGCONT)
    rec.signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.text()
    recorded = sum(1 for _ in iter_messages(bag, ["/burst"]))
    custom = read_metadata(bag)["custom_data"]
    lost = json.loads(custom["lost_messages"])["/burst"]
    # The first sample was acknowledged before the freeze, so every gap is after a reference.
    early = json.loads(custom.get("missed_before_first", "{}")).get("/burst", 0)
    assert early == 0 and lost > 0 and recorded + lost == n, (recorded, lost, early)
    assert f"{lost} lost" in rec.text()


def test_a_recorder_that_fails_after_making_its_bag_leaves_a_complete_one(graph, tmp_path):
    """A recorder that stops in its start-up once the bag exists (a bad parameter here; a
    SIGINT in its first second through a warm server, in the soak) closes it: summary,
    metadata with its loss count, readable by rosbags."""
    from rosbags.rosbag2 import Reader

    from uw_manipulator.bag import has_summary

    bag = tmp_path / "bag"
    rec = graph.node("recorder", "-p", f"bag:={bag}", "-p", "regex:=(")
    assert rec.wait(60) == 1
    assert "bad regular expression" in rec.text()
    assert read_metadata(bag)["custom_data"]["lost_messages_total"] == "0"
    assert has_summary(bag)
    with Reader(bag) as reader:
        assert list(reader.messages()) == []
