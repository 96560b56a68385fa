"""Bags: real rosbag2/MCAP (checked with the independent rosbags reader), crash safety,
record → replay → record, and the report."""

import json
import signal

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from uw_manipulator import config, graphspec
from uw_manipulator.bag import (BagWriter, LogClock, cdr_stamp_ns, decode_messages, has_summary,
                                iter_messages, message_definition, read_metadata, read_run,
                                repair)
from uw_manipulator.names import topic_type_list
from uw_manipulator.metrics import summarize
from conftest import REPO

PAPER = str(REPO / "config" / "paper.yaml")
# On one xdist worker (``--dist loadgroup``): the recorded run of the module fixture is made once.
pytestmark = pytest.mark.xdist_group("bag")
LOCKSTEP_TOPICS = ["/clock", "/joint_states", "/reference_trajectory",
                   "/effort_controller/commands", "/fsmc_controller/internals",
                   "/plant/torque_breakdown"]
#: The trajectory publishes this many references ahead, so a run of N steps has N + L of them.
LOOKAHEAD = config.schema("trajectory")["lookahead"].default


def expected_count(topic: str, steps: int) -> int:
    return steps + LOOKAHEAD if topic == "/reference_trajectory" else steps


def rosbags_read(bag):
    """Every message rosbags yields, decoded: {topic: [(log time, message)]}."""
    store = get_typestore(Stores.ROS2_JAZZY)
    out = {}
    with Reader(bag) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, store.deserialize_cdr(raw, conn.msgtype)))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One recorded lockstep FSMC run of 0.5 s (500 steps)."""
    from graphutil import GraphHarness
    tmp = tmp_path_factory.mktemp("rec")
    h = GraphHarness(tmp)
    try:
        r = h.cli("run", "--controller", "fsmc", "--params", PAPER, "--duration", "0.5",
                  "--bag", str(tmp / "bag"))
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        h.cleanup()
    return tmp / "bag"


def test_writer_bag_opens_with_rosbags(tmp_path):
    w = BagWriter(tmp_path / "b", compression="lz4")
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for k in range(50):
        msg = JointState(name=["joint1", "joint2"], position=[0.1 * k, -0.1 * k],
                         velocity=[0.0, 1.0], effort=[2.0, 3.0])
        msg.header.stamp.sec = k
        w.write("/joint_states", serialize_message(msg), k * 1_000_000_000)
    w.close()
    got = rosbags_read(tmp_path / "b")["/joint_states"]
    assert len(got) == 50
    assert [t for t, _ in got] == [k * 1_000_000_000 for k in range(50)]
    np.testing.assert_array_equal(got[7][1].position, [0.1 * 7, -0.1 * 7])
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["b_0.mcap"] and info["message_count"] == 50


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_batched_writes_give_the_file_mcap_add_message_writes(tmp_path, compression):
    """write_many packs records itself: the file must be byte for byte the one mcap's own
    add_message writes, over several chunks (small ones, messages larger than a chunk, log
    times out of order, a flush in between), and read back whole by rosbags."""
    rng = np.random.default_rng(7)
    topics = [("/a", "std_msgs/msg/Float64MultiArray"), ("/b", "std_msgs/msg/Float64MultiArray"),
              ("/clock", "rosgraph_msgs/msg/Clock")]
    batches = []
    t = 0
    for _ in range(60):
        batch = []
        for _ in range(int(rng.integers(0, 80))):
            t += int(rng.integers(-3, 10)) * 1000
            topic = int(rng.integers(0, 3))
            # Every size up to 200 B, so that chunk ends fall on every byte offset; a few
            # larger than a chunk.
            size = int(rng.integers(0, 200)) if rng.random() < 0.98 else 3000
            batch.append((topic, bytes(rng.integers(0, 256, size, dtype=np.uint8)),
                          max(t, 0), max(t, 0) + 5))
        batches.append(batch)
    files = []
    for fast in (True, False):
        w = BagWriter(tmp_path / f"b{fast}", compression=compression, chunk_size=1024)
        assert (w._chunks is not None) is True      # this mcap's writer has the fast path
        if not fast:
            w._chunks = None                         # mcap's add_message, message by message
        infos = [w.add_topic(name, ty) for name, ty in topics]
        for i, batch in enumerate(batches):
            w.write_many([(infos[k], d, lt, pt) for k, d, lt, pt in batch])
            if i == 30:
                w.flush()
        w.close()
        files.append((tmp_path / f"b{fast}" / f"b{fast}_0.mcap").read_bytes())
        assert [i.count for i in infos] == [sum(1 for b in batches for e in b if e[0] == k)
                                            for k in range(3)]
    assert files[0] == files[1]
    n = sum(len(b) for b in batches)
    with Reader(tmp_path / "bTrue") as reader:
        got = [(c.topic, raw) for c, _, raw in reader.messages()]
    assert len(got) == n
    want = sorted(((topics[k][0], d, lt) for b in batches for k, d, lt, _ in b),
                  key=lambda e: e[2])
    assert sorted(d for _, d in got) == sorted(d for _, d, _ in want)


def fill_disk(writer: BagWriter) -> None:
    """From now on the writer's file lives on a full disk (its descriptor points at /dev/full)."""
    import os
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        os.dup2(full, writer._fh.fileno())
    finally:
        os.close(full)


def test_full_disk_is_a_bag_error_and_close_still_ends(tmp_path):
    from uw_manipulator.bag import BagError
    w = BagWriter(tmp_path / "b", compression="none", chunk_size=4096)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    data = serialize_message(JointState(name=["joint1", "joint2"], position=[0.1, 0.2]))
    w.write("/joint_states", data, 0)
    w.flush()                                   # one chunk reaches the disk
    fill_disk(w)
    with pytest.raises(BagError, match="No space left on device"):
        for k in range(1, 10_000):              # the next full chunk fails
            w.write("/joint_states", data, k)
    with pytest.raises(BagError, match="bag-repair"):
        w.close()
    assert w.closed
    w.close()                                   # a second close does nothing
    assert [t for _, t, _ in decode_messages(tmp_path / "b")][:1] == [0]   # the flushed chunk


def test_log_clock_logs_at_the_tick_sent_before_not_the_one_taken_last():
    lc = LogClock(max_stamp_lead_ns=2_000)
    assert lc.sent_time(5) is None                        # no tick yet: the caller decides
    for src, tick in [(10, 0), (20, 1_000), (30, 2_000)]:
        lc.tick(src, tick)
    # A command sent at 25 (reply to the state of tick 1_000) is taken after tick 2_000.
    assert lc.sent_time(25) == 1_000
    assert lc.sent_time(20) == 1_000 and lc.sent_time(35) == 2_000
    assert lc.sent_time(5) == 0                           # before the first tick: the first
    assert lc.log_time(1_000) == 1_000
    # A reference sent at 1_000 for 2_000 (one step ahead) is logged at its stamp, also when it
    # overtook the tick it answers (looked up one tick early) ...
    assert lc.log_time(1_000, stamp_ns=2_000) == 2_000
    assert lc.log_time(0, stamp_ns=2_000) == 2_000
    # ... but not a stamp from another clock, nor one behind the time of sending.
    assert lc.log_time(1_000, stamp_ns=10**18) == 1_000
    assert lc.log_time(1_000, stamp_ns=0) == 1_000
    assert LogClock(max_stamp_lead_ns=0).log_time(1_000, stamp_ns=2_000) == 1_000


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 60), min_size=1, max_size=40), st.integers(1, 8),
       st.lists(st.integers(-5, 70), min_size=1, max_size=20))
def test_log_clock_finds_the_latest_tick_sent_before_among_many(sources, history, queries):
    """The lookup against the plain definition: the tick of the latest /clock (by source time;
    of equal ones the last noted) not after the message, and an older one for a message before
    the newest ``history`` ticks, which are always remembered; a /clock out of order (a second
    writer) takes its place."""
    lc = LogClock(history=history)
    noted = []                                      # (source, order noted, tick)
    for k, src in enumerate(sources):
        lc.tick(src, 1_000 * k)
        noted.append((src, k, 1_000 * k))
    noted.sort()
    newest = noted[-history:]
    for q in queries:
        before = [tick for src, _, tick in noted if src <= q]
        if q >= newest[0][0]:                       # within what must be remembered
            assert lc.sent_time(q) == before[-1]
        else:                                       # before those: an older one
            assert lc.sent_time(q) in {tick for src, _, tick in noted if src <= newest[0][0]}
    assert lc.last_source_ns == noted[-1][0]
    assert lc.settled(noted[-1][0] - 1) and not lc.settled(noted[-1][0])


def test_cdr_stamp_is_read_without_decoding():
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    js = JointState(name=["joint1"], position=[1.0])
    js.header.stamp = Time(sec=3, nanosec=250)
    assert cdr_stamp_ns(serialize_message(js)) == 3_000_000_250
    ref = JointTrajectory(joint_names=["joint1"])
    ref.header.stamp = Time(sec=0, nanosec=999_999_999)
    assert cdr_stamp_ns(serialize_message(ref)) == 999_999_999
    assert cdr_stamp_ns(serialize_message(Clock(clock=Time(sec=7, nanosec=1)))) == 7_000_000_001
    assert cdr_stamp_ns(b"\x00\x01\x00") is None


def test_rerun_logs_every_message_at_the_same_time(graph, recorded, tmp_path):
    """INTERFACES: a rerun of a lockstep study gives the same messages with the same times
    (per topic; ~/stats runs on a wall timer and is left out)."""
    r = graph.cli("run", "--controller", "fsmc", "--params", PAPER, "--duration", "0.5",
                  "--bag", str(tmp_path / "again"))
    assert r.returncode == 0, r.stdout + r.stderr
    topics = LOCKSTEP_TOPICS + ["/plant/markers"]
    runs = []
    for bag in (recorded, tmp_path / "again"):
        per_topic = {t: [] for t in topics}
        for topic, _, t, data in iter_messages(bag, topics):
            per_topic[topic].append((t, bytes(data)))
        runs.append(per_topic)
    for topic in topics:
        assert len(runs[1][topic]) == len(runs[0][topic]) > 0, topic
        differ = [(k, a[0], b[0]) for k, (a, b) in enumerate(zip(runs[0][topic], runs[1][topic]))
                  if a[0] != b[0]]
        assert not differ, f"{topic}: {len(differ)} log times differ, first (index, t1, t2) " \
                           f"{differ[:3]}"
    # The plant's messages are logged at the tick they belong to.
    for (t, data) in runs[0]["/joint_states"] + runs[0]["/reference_trajectory"]:
        assert cdr_stamp_ns(data) == t


def test_a_recorder_that_lags_behind_still_records_every_step(graph, tmp_path):
    """The recorder is frozen (SIGSTOP) from the first steps of a run longer than the DDS
    histories (1,500 steps, depth 1,000): the plant holds its state once it is
    ``max_recorder_lag`` (200) steps ahead of what the recorder has taken, says so on
    /diagnostics, and steps on once the recorder, thawed, has caught up; every message of the
    run is recorded and every node exits 0 by itself."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from test_graph import hand_made_graph

    bag = tmp_path / "lag"
    probe = graph.probe()
    probe.subscribe("/joint_states", JointState)
    probe.subscribe("/diagnostics", DiagnosticArray)    # before the plant can say anything
    # Matched before the recorder's first report, so that the freeze follows it closely (made
    # late, under load, the latched report came ~1,000 steps on and the hold came too late to
    # prove anything about the histories).
    probe.subscribe("/recorder/recorded", Clock, latched=True)
    # The plant waits for the probe too (controller, recorder, probe).
    procs = hand_made_graph(graph, tmp_path, duration=1.5, bag=bag,
                            plant_params={"startup_subscribers": 3})
    probe.wait_for_messages("/joint_states", JointState)
    # The plant waits only for a recorder that has said which tick it has taken.
    probe.wait_for_messages("/recorder/recorded", Clock, latched=True)
    procs["recorder"].signal(signal.SIGSTOP)

    def held(arr):
        return any(st.name == "plant: recorder" and "waits for the recorder" in st.message
                   for st in arr.status)
    try:
        assert probe.spin_until(lambda: any(map(held, probe.received["/diagnostics"])), 60), \
            procs["plant"].text()
        probe.drain()
        # Held max_recorder_lag (200) steps past the last tick the frozen recorder reported
        # (how soon after its first report the freeze hits depends on the machine's load: a
        # CI's came after 861 ticks): at most 201 states outstanding for the recorder, far
        # fewer than the histories (1,000) hold.
        states = len(probe.received["/joint_states"])
        last = probe.received["/recorder/recorded"][-1].clock
        taken = round((last.sec * 10**9 + last.nanosec) / 1e6)     # steps of 1 ms
        assert states - taken <= 200 + 1, (states, taken)
    finally:
        procs["recorder"].signal(signal.SIGCONT)
    for name, p in procs.items():
        assert p.wait(120) == 0, f"{name}: {p.text()}"
    assert "waits for the recorder" in procs["plant"].text()
    assert "holds_for_recorder=0," not in procs["plant"].text()
    counts = {}
    for topic, _, _, _ in iter_messages(bag, LOCKSTEP_TOPICS):
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == {t: expected_count(t, 1500) for t in LOCKSTEP_TOPICS}
    # Nothing of the steps is lost.  A latched status topic (KEEP_LAST(1): ~/stats) may lose
    # a superseded sample while the recorder is frozen, and is counted so (seen once under load).
    lost = json.loads(read_metadata(bag)["custom_data"]["lost_messages"])
    assert all(t in lost for t in LOCKSTEP_TOPICS), lost
    assert {t: n for t, n in lost.items() if n and not t.endswith("/stats")} == {}, lost


def test_a_recorder_that_records_no_clock_does_not_hold_the_plant(graph, tmp_path):
    """Such a recorder never says which tick it has taken: the plant does not wait for it
    (600 steps, past ``max_recorder_lag``) and the run ends by itself, every node exit 0."""
    ov = graphspec.overlay("smc", duration=0.6, bag=tmp_path / "bag")
    rec = ov["recorder"]
    rec["subscribe_at_start"] = [e for e in rec["subscribe_at_start"]
                                 if not e.startswith("/clock=")]
    rec["exclude"] = "^/clock$"
    overlay = str(graphspec.write_overlay(tmp_path / "overlay.yaml", ov))
    procs = {name: graph.node(exe, "--params-file", PAPER, "--params-file", overlay)
             for name, exe in graphspec.graph_nodes("smc", record=True)}
    for name, p in procs.items():
        assert p.wait(120) == 0, f"{name}: {p.text()}"
    assert "holds_for_recorder=0," in procs["plant"].text()
    counts = {}
    for topic, _, _, _ in iter_messages(tmp_path / "bag", ["/joint_states"]):
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == {"/joint_states": 600}


def test_definitions_are_full_and_parse():
    from rosbags.typesys import get_types_from_msg
    d = message_definition("trajectory_msgs/msg/JointTrajectory")
    assert "MSG: trajectory_msgs/JointTrajectoryPoint" in d
    assert "MSG: builtin_interfaces/Duration" in d
    assert get_types_from_msg(d.split("=" * 80)[0], "trajectory_msgs/msg/JointTrajectory")


def test_lockstep_bag_counts_equal_steps(recorded):
    meta = yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    for topic in LOCKSTEP_TOPICS:
        assert counts[topic] == expected_count(topic, 500), (topic, counts)
    assert has_summary(recorded)


def test_rosbags_yields_every_message_with_published_values(recorded):
    got = rosbags_read(recorded)
    for topic in LOCKSTEP_TOPICS:
        assert len(got[topic]) == expected_count(topic, 500), topic
    run = read_run(recorded)        # decoded from the raw CDR by bag.cdr, rosbags apart
    states = [m for _, m in got["/joint_states"]]
    np.testing.assert_array_equal([m.position for m in states], run.q)
    np.testing.assert_array_equal([m.velocity for m in states], run.dq)
    np.testing.assert_array_equal([m.effort for m in states[1:]], run.tau[:-1])
    cmds = np.array([m.data for _, m in got["/effort_controller/commands"]])
    np.testing.assert_array_equal(cmds[:-1], run.tau[:-1])
    np.testing.assert_array_equal(cmds[-1], run.tau[-1])
    points = [m.points[0] for _, m in got["/reference_trajectory"]][:500]  # same stamps
    for name, field in (("qd", "positions"), ("dqd", "velocities"), ("ddqd", "accelerations")):
        np.testing.assert_array_equal([getattr(p, field) for p in points], getattr(run, name))
    internals = np.array([m.data for _, m in got["/fsmc_controller/internals"]])
    np.testing.assert_array_equal(internals[:, 0:2], run.internals["s"])
    np.testing.assert_array_equal(internals[:, 8:10], run.internals["tau_f"])
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
              for _, m in got["/reference_trajectory"]]
    assert stamps == [k * 1_000_000 for k in range(500 + LOOKAHEAD)]
    # log time is the sim time of reception: /clock messages are logged at their own value
    clock = got["/clock"]
    assert [t for t, _ in clock] == [m.clock.sec * 10**9 + m.clock.nanosec for _, m in clock]


def test_kill_9_leaves_readable_data_and_repair_restores(graph, tmp_path):
    from graphutil import wait_until
    from test_graph import hand_made_graph

    bag = tmp_path / "crash"
    procs = hand_made_graph(graph, tmp_path, duration=0.0, bag=bag)
    rec = procs["recorder"]
    # flush_period (1 s) puts the chunks on disk and writes metadata.yaml (the .mcap is
    # there before it, from the start): wait for one.
    assert wait_until(lambda: (bag / "metadata.yaml").exists()
                      and read_metadata(bag)["message_count"] > 100
                      and sum(1 for _ in iter_messages(bag)) > 100, timeout=60), rec.text()
    rec.signal(signal.SIGKILL)
    rec.wait(10)
    assert not has_summary(bag)
    n_before = sum(1 for _ in iter_messages(bag))
    assert n_before > 100
    counts = repair(bag)
    assert has_summary(bag) and sum(counts.values()) == n_before
    got = rosbags_read(bag)
    assert {t: len(v) for t, v in got.items()} == {t: c for t, c in counts.items() if c}
    # A topic without a message yet is in the bag too, with its writer's QoS: its channel was
    # written at a flush once discovery showed the plant (not only with a first message).
    assert counts["/plant/finished"] == 0
    assert offered(bag)["/plant/finished"] == ("transient_local", 1)


def offered(bag) -> dict:
    """Topic -> (durability, depth) of the bag's offered QoS, from the MCAP channels (what a
    player reads); metadata.yaml must say the same."""
    import yaml

    from uw_manipulator.bag import channel_info

    out = {}
    for topic, _, qos in channel_info(bag):
        prof = yaml.safe_load(qos)[0]
        out[topic] = (prof["durability"], prof["depth"])
    meta = {t["topic_metadata"]["name"]: yaml.safe_load(t["topic_metadata"]
                                                        ["offered_qos_profiles"])[0]
            for t in read_metadata(bag)["topics_with_message_count"]}
    assert {t: (p["durability"], p["depth"]) for t, p in meta.items()} == out
    return out


def test_channel_info_lists_each_channel_once(recorded):
    from uw_manipulator.bag import channel_info

    topics = [t for t, _, _ in channel_info(recorded)]
    in_bag = [t["topic_metadata"]["name"]
              for t in read_metadata(recorded)["topics_with_message_count"]]
    assert sorted(topics) == sorted(in_bag), topics


def test_the_bag_says_what_the_writers_offered(recorded):
    """The recorder subscribes to the run's topics before their writers exist; the bag still
    gives each topic its writers' durability (the plant's stats and finish flag are latched),
    so that a replay latches them too.  It had written 'volatile' for all of them."""
    qos = offered(recorded)
    assert qos["/plant/finished"] == qos["/plant/stats"] == ("transient_local", 1), qos
    for topic in LOCKSTEP_TOPICS:
        assert qos[topic] == ("volatile", 1000), (topic, qos[topic])


def test_record_replay_record_gives_the_same_messages(graph, recorded, tmp_path):
    """The player waits for the recorder on every topic, and for its acknowledgements before it
    exits: then all that was replayed is in the recorder, which records it when stopped."""
    again = tmp_path / "again"
    # Every topic of the bag (the ready flags, stats and diagnostics too), or the player waits
    # its startup_timeout for a subscriber of those.
    in_bag = [(t["topic_metadata"]["name"], t["topic_metadata"]["type"])
              for t in read_metadata(recorded)["topics_with_message_count"]]
    topics = "[" + ",".join(f"'{t}'" for t in topic_type_list(in_bag)) + "]"
    rec = graph.node("recorder", "-p", f"bag:={again}", "-p", f"subscribe_at_start:={topics}",
                     "-p", "discovery_period:=0.0", "-p", "stop_with_plant:=false")
    r = graph.cli("replay", str(recorded), "--rate", "4", "--wait-for-subscribers", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    rec.signal(signal.SIGINT)
    assert rec.wait(30) == 0
    # One publisher per topic: a player that made one per channel record (the summary repeats
    # them) had two on /clock, and the recorder took the replay for two graphs.
    assert "mixed_sources" not in read_metadata(again)["custom_data"], read_metadata(again)
    assert "several publishers" not in rec.text(), rec.text()
    # Latched topics were replayed latched (the player offers what the bag says).
    assert offered(again)["/plant/finished"] == ("transient_local", 1)
    first = {}
    for topic, _, t, data in iter_messages(recorded, LOCKSTEP_TOPICS):
        first.setdefault(topic, []).append(bytes(data))
    second = {}
    for topic, _, t, data in iter_messages(again, LOCKSTEP_TOPICS):
        second.setdefault(topic, []).append(bytes(data))
    for topic in LOCKSTEP_TOPICS:
        assert second[topic] == first[topic], topic
    np.testing.assert_array_equal(read_run(again).q, read_run(recorded).q)


def test_a_replay_of_some_topics_still_publishes_the_bags_clock(graph, recorded, tmp_path):
    """`replay --topics /joint_states`: the states and the bag's /clock (their sim time; a
    replay of some topics had published no /clock at all); an unknown topic is one line."""
    again = tmp_path / "some"
    rec = graph.node("recorder", "-p", f"bag:={again}", "-p", "discovery_period:=0.0",
                     "-p", "stop_with_plant:=false", "-p",
                     "subscribe_at_start:=['/clock=rosgraph_msgs/msg/Clock',"
                     "'/joint_states=sensor_msgs/msg/JointState']")
    r = graph.cli("replay", str(recorded), "--topics", "/joint_states", "--rate", "8",
                  "--wait-for-subscribers", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    rec.signal(signal.SIGINT)
    assert rec.wait(30) == 0
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in read_metadata(again)["topics_with_message_count"]}
    n = len(read_run(recorded).t)
    assert counts["/joint_states"] == n and counts["/clock"] >= n, counts
    r = graph.cli("replay", str(recorded), "--topics", "/nosuch")
    assert r.returncode == 1 and "error: not in " in r.stderr and "/nosuch (its topics:" \
        in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_looped_replay_does_not_end_the_nodes_that_follow_the_plant(graph, recorded):
    """``loop``: the bag's plant/finished is held back, for a loop never ends; replayed at the
    end of the first pass, it stopped every node with ``stop_with_plant`` (here a trajectory
    following the bag's /clock)."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Bool

    traj = graph.node("trajectory")
    probe = graph.probe()
    probe.subscribe("/clock", Clock)
    probe.subscribe("/plant/finished", Bool, latched=True)
    player = graph.node("player", "-p", f"bag:={recorded}", "-p", "loop:=true", "-p",
                        "rate:=2.0", "-p", "topics:=['/clock','/plant/finished']", "-p",
                        "wait_for_subscribers:=2")
    ticks = len(read_run(recorded).t)               # /clock messages in one pass, at least
    assert probe.spin_until(lambda: len(probe.received["/clock"]) >= 3 * ticks
                            or player.popen.poll() is not None
                            or traj.popen.poll() is not None, 120), player.text()
    # Not drain(): the loop goes on, and a drain lasts as long as messages come (10-15 s).
    # A /plant/finished of the first pass would have come long before the third pass's ticks.
    assert not probe.spin_until(lambda: probe.received["/plant/finished"], 0.2)
    assert probe.received["/plant/finished"] == []
    assert player.popen.poll() is None and traj.popen.poll() is None, \
        traj.text() + player.text()
    assert "plant finished" not in traj.text(), traj.text()
    assert "(without /plant/finished: a loop does not end)" in player.text(), player.text()
    for p in (player, traj):
        p.signal(signal.SIGINT)
        assert p.wait(30) == 0, p.text()


def test_replay_stopped_by_a_signal_exits_130(graph, recorded):
    """``uw-manipulator replay`` is a command like the others: Ctrl-C or SIGTERM ends it with
    exit 130 (the player node inside it ends cleanly); it had exited 0, like a node."""
    import subprocess

    from graphutil import CLI, Proc

    for sig in (signal.SIGINT, signal.SIGTERM):
        log = graph.tmp / f"replay-{sig.name}.log"
        with open(log, "w") as fh:
            p = subprocess.Popen([*CLI, "replay", str(recorded), "--loop"], stdout=fh,
                                 stderr=subprocess.STDOUT, env=graph.env,
                                 start_new_session=True)
        proc = Proc(p, log)
        graph.procs.append(proc)
        assert proc.wait_for("in a loop", 60), proc.text()
        p.send_signal(sig)
        assert p.wait(30) == 130, proc.text()
        assert "uw-manipulator replay: interrupted" in proc.text(), proc.text()


def test_a_player_waiting_for_subscribers_says_what_for(graph, recorded):
    """``wait_for_subscribers``: after 2 s the player names the topics short of readers, and
    at ``startup_timeout`` it plays without them, saying so (it had waited 30 s in silence
    for topics no follower reads)."""
    p = graph.node("player", "-p", f"bag:={recorded}", "-p", "wait_for_subscribers:=1",
                   "-p", "topics:=['/joint_states']", "-p", "startup_timeout:=3.5",
                   "-p", "rate:=8.0")
    assert p.wait(60) == 0, p.text()
    text = p.text()
    assert "waiting for 1 subscriber(s) on /joint_states (at most startup_timeout=3.5 s" in text
    assert "playing without 1 subscriber(s) on /joint_states after startup_timeout=3.5 s" in text
    assert "played " in text, text


def test_report_from_bags(recorded, tmp_path):
    from uw_manipulator.report import load_bags, make_report
    out = tmp_path / "rep"
    metrics = make_report(load_bags([recorded]), out, animate=True, progress=lambda s: None)
    for name in ("index.html", "metrics.md", "metrics.json", "arms.gif",
                 "fuzzy_membership.png", "fuzzy_surface.png", "runs_angles.png",
                 "runs_errors.png", "runs_torques.png", "runs_surface.png"):
        assert (out / name).stat().st_size > 100, name
    def no_nan(constant):
        raise AssertionError(f"metrics.json holds {constant}, which JSON does not have")
    saved = json.loads((out / "metrics.json").read_text(), parse_constant=no_nan)
    np.testing.assert_allclose(saved["bag"]["rms_error"],
                               summarize(read_run(recorded))["rms_error"], rtol=1e-12)
    assert metrics["bag"]["peak_torque"][0] > 0


def test_decode_matches_rosbags_for_markers(recorded):
    ours = [m for t, _, m in decode_messages(recorded, ["/plant/markers"])]
    theirs = rosbags_read(recorded)["/plant/markers"]
    assert len(ours) == len(theirs) > 0
    assert ours[0].markers[1].points[1].x == theirs[0][1].markers[1].points[1].x


def test_recorder_picks_up_topics_that_appear_late(graph, tmp_path):
    """No topic given: the recorder finds /reference_trajectory once the trajectory starts,
    and accounts for every message the trajectory sent (recorded, or sent before the
    trajectory's writer had matched the recorder's new reader)."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticStatus
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from uw_manipulator.nodes._common import DATA_QOS

    bag = tmp_path / "late"
    rec = graph.node("recorder", "-p", f"bag:={bag}", "-p", "regex:=^/reference",
                     "-p", "discovery_period:=0.1", "-p", "stats_period:=0.05")
    probe = graph.probe()
    graph.node("trajectory")
    probe.subscribe("/reference_trajectory", JointTrajectory)
    probe.subscribe("/recorder/stats", DiagnosticStatus, latched=True)
    # The recorder's subscription and ours: the trajectory has both readers in the graph.
    assert probe.spin_until(
        lambda: probe.node.count_subscribers("/reference_trajectory") >= 2, 60), rec.text()
    pub = probe.node.create_publisher(Clock, "/clock", DATA_QOS)
    assert probe.spin_until(lambda: pub.get_subscription_count() >= 1, 60)
    probe.wait_ready("/trajectory/ready")

    def recorded() -> int:
        stats = probe.received["/recorder/stats"]
        values = {kv.key: kv.value for kv in stats[-1].values} if stats else {}
        return int(values.get("/reference_trajectory recorded", 0))

    # One tick at a time until the recorder has a reference (the trajectory's writer may match
    # the recorder's reader later than the graph shows it), then a burst.
    k = 0
    while k < 40 and recorded() == 0:
        pub.publish(Clock(clock=Time(nanosec=k * 1_000_000)))   # the trajectory's dt apart
        k += 1
        probe.wait_for_messages("/reference_trajectory", JointTrajectory, k + LOOKAHEAD)
        probe.spin_until(lambda: recorded() > 0, 0.5)
    assert recorded() > 0, rec.text()
    for k in range(k, 50):
        pub.publish(Clock(clock=Time(nanosec=k * 1_000_000)))
    probe.wait_for_messages("/reference_trajectory", JointTrajectory, 50 + LOOKAHEAD)
    rec.signal(signal.SIGINT)
    assert rec.wait(30) == 0
    topics = [t for t, _, _, _ in iter_messages(bag)]
    custom = read_metadata(bag)["custom_data"]
    early = json.loads(custom.get("missed_before_first", "{}")).get("/reference_trajectory", 0)
    assert set(topics) == {"/reference_trajectory"}
    assert len(topics) + early == 50 + LOOKAHEAD, (len(topics), early)
    assert json.loads(custom["lost_messages"]) == {"/reference_trajectory": 0}
