"""Vectorised CDR decoding (bag.cdr) and indexed MCAP reading (bag.reader.read_topics) give the
bits rclpy's and rosbags' decoders give, also for messages whose layout differs."""

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from uw_manipulator.bag import BagError, BagWriter, cdr, read_run
from uw_manipulator.bag.reader import read_topics
from uw_manipulator.bag.schema import message_definition
from uw_manipulator.controllers import INTERNAL_NAMES
from uw_manipulator.names import ARRAY_TYPE, JOINT_STATE_TYPE, TRAJECTORY_TYPE
from uw_manipulator.simtime import ns_to_s

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
CLASSES = {JOINT_STATE_TYPE: JointState, TRAJECTORY_TYPE: JointTrajectory,
           ARRAY_TYPE: Float64MultiArray}
N = 150


# Messages are made as rosbags objects and put on the wire by both libraries.
def header(stamp_ns: int, frame: str = ""):
    sec, nsec = divmod(stamp_ns, 10**9)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame)


def f64(values):
    return np.array(values, np.float64)                        # a contiguous copy


def joint_state(stamp, pos, vel, eff, names=("joint1", "joint2"), frame=""):
    return T[JOINT_STATE_TYPE](header=header(stamp, frame), name=list(names), position=f64(pos),
                               velocity=f64(vel), effort=f64(eff))


def point(pos, vel, acc=(), eff=(), tfs_ns=0):
    return T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=f64(pos), velocities=f64(vel), accelerations=f64(acc), effort=f64(eff),
        time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=tfs_ns))


def reference(stamp, points, names=("joint1", "joint2")):
    return T[TRAJECTORY_TYPE](header=header(stamp), joint_names=list(names), points=list(points))


def multiarray(data, dims=(("quantity", 5, 10), ("joint", 2, 2)), offset=0):
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[T["std_msgs/msg/MultiArrayDimension"](label=a, size=b, stride=c) for a, b, c in dims],
        data_offset=offset)
    return T[ARRAY_TYPE](layout=layout, data=f64(data))


def wire(msgs, msgtype) -> list[bytes]:
    """Every message serialized by rclpy (which pads), then by rosbags little-endian, then
    the first ten by rosbags big-endian."""
    le = [bytes(STORE.serialize_cdr(m, msgtype)) for m in msgs]
    rclpy = [serialize_message(deserialize_message(d, CLASSES[msgtype])) for d in le]
    be = [bytes(STORE.serialize_cdr(m, msgtype, little_endian=False)) for m in msgs[:10]]
    return rclpy + le + be


def decodings(data: bytes, msgtype: str, seen: dict) -> list:
    """The message as rclpy and as rosbags decode it.  rosbags refuses more than 3 bytes after
    the last field, and rclpy's serialized size can count alignment it never writes (4 or 8
    bytes after an empty float64 array): ``seen`` counts what each library decoded."""
    out = [deserialize_message(data, CLASSES[msgtype])]
    seen["rclpy"] += 1
    try:
        out.append(STORE.deserialize_cdr(data, msgtype))
        seen["rosbags"] += 1
    except SerdeError as exc:
        assert "size mismatch" in str(exc)
    return out


def stamp_of(m) -> int:
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def joint_state_messages(rng) -> list:
    out = [joint_state(1_000_000 * k, rng.normal(size=2), rng.normal(size=2), rng.normal(size=2))
           for k in range(N)]
    m = out[3]
    out[3] = joint_state(stamp_of(m), m.position, m.velocity, m.effort,
                         names=("joint2", "joint1"))                   # names order swapped
    out[4] = joint_state(stamp_of(m), m.position, m.velocity, [])     # no effort
    out[5] = joint_state(stamp_of(m), [9.0, *m.position], [8.0, *m.velocity],
                         [7.0, *m.effort], names=("base", "joint1", "joint2"))  # longer arrays
    out[6] = joint_state(stamp_of(m), m.position, m.velocity, m.effort, frame="world")
    out[10] = joint_state(-2 * 10**9 + 5, [np.nan, -0.0], [np.inf, 1e-310], [0.0, 0.0])
    return out


def check(datas, msgtype, compare):
    """``compare(k, message)`` for each datum and each library that decodes it."""
    seen = {"rclpy": 0, "rosbags": 0}
    for k, data in enumerate(datas):
        for m in decodings(data, msgtype, seen):
            compare(k, m)
    assert seen == {"rclpy": len(datas), "rosbags": seen["rosbags"]}
    assert seen["rosbags"] >= len(datas) - N, seen           # at least all it serialized


def test_joint_states_equal_rclpy_and_rosbags(rng):
    datas = wire(joint_state_messages(rng), JOINT_STATE_TYPE)
    got = cdr.joint_states(cdr.Messages.from_list(datas))

    def compare(k, m):
        idx = [list(m.name).index("joint1"), list(m.name).index("joint2")]
        assert got.stamp[k] == stamp_of(m), k
        np.testing.assert_array_equal(got.position[k], np.asarray(m.position)[idx])
        np.testing.assert_array_equal(got.velocity[k], np.asarray(m.velocity)[idx])
        want = np.asarray(m.effort)[idx] if len(m.effort) else [np.nan, np.nan]
        np.testing.assert_array_equal(got.effort[k], want)

    check(datas, JOINT_STATE_TYPE, compare)
    assert np.signbit(got.position[10, 1]) and got.velocity[10, 1] == 1e-310   # bits as sent


def test_a_joint_state_without_the_joints_is_an_error():
    msgs = [joint_state(0, [1, 2], [3, 4], []), joint_state(1, [1, 2], [3, 4], [],
                                                            names=("joint1", "elbow"))]
    with pytest.raises(BagError, match="joint2"):
        cdr.joint_states(cdr.Messages.from_list(wire(msgs, JOINT_STATE_TYPE)))


def reference_messages(rng) -> list:
    out = [reference(1_000_000 * k, [point(rng.normal(size=2), rng.normal(size=2),
                                           rng.normal(size=2), tfs_ns=k)])
           for k in range(N)]
    p = out[3].points[0]
    out[3] = reference(3, [point(p.positions, p.velocities)])         # no accelerations
    out[4] = reference(4, [])                                         # no point
    out[5] = reference(5, [p, point([7.0, 8.0], [])])                 # two points
    out[6] = reference(6, [point([1.0, 2.0, 3.0], p.velocities, p.accelerations)])
    out[9] = reference(9, [p], names=("joint2", "joint1"))
    return out


def test_references_equal_rclpy_and_rosbags(rng):
    datas = wire(reference_messages(rng), TRAJECTORY_TYPE)
    got = cdr.references(cdr.Messages.from_list(datas))

    def compare(k, m):
        assert got.stamp[k] == stamp_of(m)
        if not len(m.points):
            assert list(got.counts[k]) == [-1] * 4
            return
        p = m.points[0]
        arrays = (p.positions, p.velocities, p.accelerations, p.effort)
        assert list(got.counts[k]) == [len(a) for a in arrays], k
        for name, a in zip(("positions", "velocities", "accelerations"), arrays):
            a = np.asarray(a, float)[:2]
            np.testing.assert_array_equal(getattr(got, name)[k, :len(a)], a)
            assert np.isnan(getattr(got, name)[k, len(a):]).all()

    check(datas, TRAJECTORY_TYPE, compare)


def multiarray_messages(rng) -> list:
    out = [multiarray(rng.normal(size=10)) for _ in range(N)]
    out[3] = multiarray([1.0, 2.0, 3.0])                              # another length
    out[4] = multiarray([])
    out[5] = multiarray(out[5].data, dims=(("Quantity", 5, 10), ("joint", 2, 2)))  # same length
    out[6] = multiarray(out[6].data, offset=1)
    out[7] = multiarray(out[7].data, dims=())
    return out


def test_multiarrays_equal_rclpy_and_rosbags(rng):
    datas = wire(multiarray_messages(rng), ARRAY_TYPE)
    got = cdr.multiarrays(cdr.Messages.from_list(datas))
    assert got.data.shape == (len(datas), 10)
    check(datas, ARRAY_TYPE,
          lambda k, m: np.testing.assert_array_equal(got.row(k), np.asarray(m.data, float)))


def test_many_layouts_are_decoded_one_by_one_past_the_limit(rng):
    msgs = [joint_state(k, rng.normal(size=2), rng.normal(size=2), [], frame="f" * k)
            for k in range(3 * cdr.MAX_LAYOUTS)]                      # each its own layout
    got = cdr.joint_states(cdr.Messages.from_list(wire(msgs, JOINT_STATE_TYPE)))
    np.testing.assert_array_equal(got.position[:len(msgs)], [m.position for m in msgs])
    np.testing.assert_array_equal(got.stamp[:len(msgs)], np.arange(len(msgs)))


# -- reading the bytes out of the MCAP ------------------------------------------------------

def run_messages(rng):
    """A small run, as a namespaced graph publishes it: (topic, type, [messages])."""
    states = [joint_state(1_000_000 * k, rng.normal(size=2), rng.normal(size=2),
                          rng.normal(size=2)) for k in range(100)]
    m = states[3]
    states[3] = joint_state(stamp_of(m), m.position[::-1], m.velocity[::-1], m.effort[::-1],
                            names=("joint2", "joint1"))
    states[4] = joint_state(stamp_of(m) + 1_000_000, m.position, m.velocity, [])
    refs = [reference(1_000_000 * k, [point(rng.normal(size=2), rng.normal(size=2),
                                            rng.normal(size=2))]) for k in range(101)]
    refs.append(refs[50])                                     # a stamp recorded twice: last wins
    refs[50] = reference(stamp_of(refs[50]), [point([1.0, 2.0], [3.0, 4.0])])
    refs[60] = reference(stamp_of(refs[60]), [])              # no point
    refs[61] = reference(stamp_of(refs[61]), [point([1.0, 2.0, 3.0], [3.0, 4.0])])  # malformed
    cmds = [multiarray(rng.normal(size=2), dims=()) for _ in range(100)]
    internals = [multiarray(rng.normal(size=10)) for _ in range(100)]
    return [("/arm1/joint_states", JOINT_STATE_TYPE, states),
            ("/arm1/reference_trajectory", TRAJECTORY_TYPE, refs),
            ("/arm1/effort_controller/commands", ARRAY_TYPE, cmds),
            ("/arm1/fsmc_controller/internals", ARRAY_TYPE, internals),
            ("/arm1/plant/torque_breakdown", ARRAY_TYPE, cmds)]


def interleaved(topics):
    """(topic, type, data serialized by rclpy, log time) in the order a recorder writes them."""
    wired = {t: wire(ms, ty)[:len(ms)] for t, ty, ms in topics}
    out = []
    for k in range(max(len(m) for _, _, m in topics)):
        for topic, ty, msgs in topics:
            if k < len(msgs):
                out.append((topic, ty, wired[topic][k], 1_000_000 * k))
    return out


def expected_run(topics):
    """read_run's documented result, computed message by message from the messages."""
    msgs = {t: ms for t, _, ms in topics}
    states = msgs["/arm1/joint_states"]
    pick = [[list(m.name).index(j) for j in ("joint1", "joint2")] for m in states]
    refs = {}
    for m in msgs["/arm1/reference_trajectory"]:
        p = m.points[0] if len(m.points) else None
        if p is not None and len(p.positions) == len(p.velocities) == 2 and len(
                p.accelerations) in (0, 2):
            acc = list(p.accelerations) if len(p.accelerations) else [0.0, 0.0]
            refs[stamp_of(m)] = (list(p.positions), list(p.velocities), acc)
    nan = [np.nan, np.nan]
    R = [refs.get(stamp_of(m), (nan, nan, nan)) for m in states]
    effort = [np.asarray(m.effort)[i] if len(m.effort) else nan for m, i in zip(states, pick)]
    internals = np.array([m.data for m in msgs["/arm1/fsmc_controller/internals"]])
    return dict(t=[ns_to_s(stamp_of(m)) for m in states],
                q=[np.asarray(m.position)[i] for m, i in zip(states, pick)],
                dq=[np.asarray(m.velocity)[i] for m, i in zip(states, pick)],
                qd=[r[0] for r in R], dqd=[r[1] for r in R], ddqd=[r[2] for r in R],
                tau=effort[1:] + [msgs["/arm1/effort_controller/commands"][-1].data],
                internals={n: internals[:, 2 * i:2 * i + 2]
                           for i, n in enumerate(INTERNAL_NAMES)})


def assert_run_equal(res, want):
    for f in ("t", "q", "dq", "qd", "dqd", "ddqd", "tau"):
        np.testing.assert_array_equal(getattr(res, f), np.asarray(want[f], float), err_msg=f)
    assert res.internals.keys() == want["internals"].keys()
    for n, a in want["internals"].items():
        np.testing.assert_array_equal(res.internals[n], a, err_msg=n)
    assert res.meta["controller"] == "fsmc" and res.meta["commands"] == 100


@pytest.fixture
def run(rng):
    return run_messages(rng)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_read_run_of_a_namespaced_bag_equals_rosbags_decoding(run, tmp_path, compression):
    w = BagWriter(tmp_path / "b", compression=compression, chunk_size=4096, min_free_bytes=0)
    for topic, ty, data, t in interleaved(run):
        w.add_topic(topic, ty)
        w.write(topic, data, t)
    w.close()
    assert_run_equal(read_run(tmp_path / "b"), expected_run(run))


def write_mcap(path, messages, index_types):
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=2048, compression=CompressionType.ZSTD, index_types=index_types)
        w.start(profile="ros2", library="test")
        ids = {}
        for topic, ty, data, t in messages:
            if topic not in ids:
                sid = w.register_schema(name=ty, encoding="ros2msg",
                                        data=message_definition(ty).encode())
                ids[topic] = w.register_channel(topic=topic, message_encoding="cdr",
                                                schema_id=sid)
            w.add_message(channel_id=ids[topic], log_time=t, data=data, publish_time=t)
        w.finish()


@pytest.mark.parametrize("index_types", [IndexType.ALL, IndexType.CHUNK, IndexType.NONE],
                         ids=["indexed", "chunk-index-only", "no-index"])
def test_read_topics_in_file_order_with_or_without_indexes(run, tmp_path, index_types):
    messages = interleaved(run)
    write_mcap(tmp_path / "run.mcap", messages, index_types)
    got = read_topics(tmp_path / "run.mcap", lambda t, ty: ty != TRAJECTORY_TYPE)
    assert set(got) == {t for t, ty, _ in run if ty != TRAJECTORY_TYPE}
    for topic, (ty, msgs) in got.items():
        want = [(d, t) for tp, _, d, t in messages if tp == topic]
        assert ty == dict((t, ty) for t, ty, _ in run)[topic]
        assert [msgs.message(k) for k in range(len(msgs))] == [d for d, _ in want]
        assert msgs.log_time.tolist() == [t for _, t in want]
    assert_run_equal(read_run(tmp_path / "run.mcap"), expected_run(run))


def test_a_truncated_bag_reads_what_reached_the_disk(run, tmp_path):
    messages = interleaved(run)
    write_mcap(tmp_path / "full.mcap", messages, IndexType.ALL)
    data = (tmp_path / "full.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) * 2 // 3])     # no summary, a chunk cut
    got = read_topics(tmp_path / "cut.mcap", ["/arm1/joint_states"])["/arm1/joint_states"][1]
    full = read_topics(tmp_path / "full.mcap", ["/arm1/joint_states"])["/arm1/joint_states"][1]
    assert 0 < len(got) < len(full)
    assert [got.message(k) for k in range(len(got))] == [full.message(k)
                                                          for k in range(len(got))]
    np.testing.assert_array_equal(read_run(tmp_path / "cut.mcap").q,
                                  read_run(tmp_path / "full.mcap").q[:len(got)])
