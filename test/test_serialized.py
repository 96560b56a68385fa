"""uw_manipulator.serialized reads what rclpy's serializer writes, exactly."""

import math
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Duration, Time
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uw_manipulator import serialized
from uw_manipulator.serialized import MalformedMessage

floats = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5)
texts = st.text(max_size=12).filter(lambda s: "\x00" not in s)
stamps = st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 999_999_999))


def same(a, b):
    """Float sequences equal bit for bit (NaN included)."""
    np.testing.assert_array_equal(np.asarray(a, float).view(np.uint64),
                                  np.asarray(b, float).view(np.uint64))


@settings(max_examples=200, deadline=None)
@given(stamp=stamps, frame=texts, names=st.lists(texts, max_size=4), pos=floats, vel=floats,
       eff=floats)
def test_joint_state_equals_the_message(stamp, frame, names, pos, vel, eff):
    msg = JointState(name=names, position=pos, velocity=vel, effort=eff)
    msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    msg.header.frame_id = frame
    got = serialized.joint_state(serialize_message(msg))
    assert got.stamp_ns == stamp[0] * 1_000_000_000 + stamp[1]
    assert got.frame_id == frame and got.names == tuple(names)
    for a, b in ((got.position, pos), (got.velocity, vel), (got.effort, eff)):
        same(a, b)


@settings(max_examples=200, deadline=None)
@given(stamp=stamps, names=st.lists(texts, max_size=3),
       points=st.lists(st.tuples(floats, floats, floats, floats, stamps), max_size=3))
def test_joint_trajectory_equals_the_message(stamp, names, points):
    msg = JointTrajectory(joint_names=names)
    msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    msg.points = [JointTrajectoryPoint(positions=p, velocities=v, accelerations=a, effort=e,
                                       time_from_start=Duration(sec=t[0], nanosec=t[1]))
                  for p, v, a, e, t in points]
    got = serialized.joint_trajectory(serialize_message(msg))
    assert got.stamp_ns == stamp[0] * 1_000_000_000 + stamp[1]
    assert got.joint_names == tuple(names) and len(got.points) == len(points)
    for g, (p, v, a, e, t) in zip(got.points, points):
        for x, y in zip(g[:4], (p, v, a, e)):
            same(x, y)
        assert g.time_from_start_ns == t[0] * 1_000_000_000 + t[1]


@settings(max_examples=200, deadline=None)
@given(dims=st.lists(st.tuples(texts, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)),
                     max_size=3),
       offset=st.integers(0, 2**32 - 1), data=floats)
def test_float64_multiarray_equals_the_message(dims, offset, data):
    msg = Float64MultiArray(data=data)
    msg.layout.dim = [MultiArrayDimension(label=lb, size=sz, stride=sd) for lb, sz, sd in dims]
    msg.layout.data_offset = offset
    same(serialized.float64_multiarray(serialize_message(msg)), data)


@given(stamp=stamps)
def test_stamp_of_a_clock_equals_the_message(stamp):
    data = serialize_message(Clock(clock=Time(sec=stamp[0], nanosec=stamp[1])))
    assert serialized.stamp_ns(data) == stamp[0] * 1_000_000_000 + stamp[1]


def test_big_endian_is_read_too():
    """Another vendor's big-endian CDR: same fields, the other byte order."""
    # JointState: stamp 5 s + 7 ns, frame "", names ["a"], position [1.5], no velocity/effort.
    body = struct.pack(">iI", 5, 7) + struct.pack(">I", 1) + b"\x00"
    body += b"\x00" * 3 + struct.pack(">I", 1) + struct.pack(">I", 2) + b"a\x00"
    body += b"\x00" * 2 + struct.pack(">I", 1) + struct.pack(">d", 1.5)
    body += struct.pack(">I", 0) + struct.pack(">I", 0)
    got = serialized.joint_state(b"\x00\x00\x00\x00" + body)
    assert got == (5_000_000_007, "", ("a",), (1.5,), (), ())
    data = b"\x00\x00\x00\x00" + struct.pack(">II", 0, 0) + struct.pack(">I", 2) + \
        b"\x00" * 4 + struct.pack(">2d", -2.0, math.pi)
    assert serialized.float64_multiarray(data) == (-2.0, math.pi)


def paper_messages():
    js = JointState(name=["joint1", "joint2"], position=[0.1, 0.2], velocity=[0.3, 0.4],
                    effort=[1.0, 2.0])
    jt = JointTrajectory(joint_names=["joint1", "joint2"], points=[JointTrajectoryPoint(
        positions=[1.0, 2.0], velocities=[3.0, 4.0], accelerations=[5.0, 6.0])])
    fa = Float64MultiArray(data=[1.0, -1.0])
    return [(serialized.joint_state, js), (serialized.joint_trajectory, jt),
            (serialized.float64_multiarray, fa), (serialized.stamp_ns, Clock())]


@pytest.mark.parametrize("read,msg", paper_messages())
def test_every_truncation_is_refused(read, msg):
    """A message cut inside its fields raises MalformedMessage, never reads past its end.
    (rclpy's serializer may append up to 7 bytes of padding; cutting those loses nothing.)"""
    data = serialize_message(msg)
    whole = read(data)
    cut = 0
    for n in range(len(data)):
        try:
            assert read(data[:n]) == whole
        except MalformedMessage:
            cut = n + 1
    assert len(data) - 8 < cut <= len(data)
    for n in range(cut):
        with pytest.raises(MalformedMessage):
            read(data[:n])


def test_not_cdr_is_refused():
    for read in (serialized.stamp_ns, serialized.joint_state):
        with pytest.raises(MalformedMessage):
            read(b"\x01\x00\x00\x00" + bytes(8))
    with pytest.raises(MalformedMessage, match="not plain CDR"):
        serialized.float64_multiarray(b"\x00\x02\x00\x00" + bytes(8))


def test_strings_are_read_as_rclpy_reads_them():
    """Bytes that are not UTF-8 replaced, a missing NUL tolerated (another vendor's writer)."""
    from rclpy.serialization import deserialize_message

    data = bytearray(serialize_message(JointState(name=["joint1"], position=[1.0])))
    data[data.index(b"joint1")] = 0xFF
    assert serialized.joint_state(bytes(data)).names == \
        tuple(deserialize_message(bytes(data), JointState).name)
    # "ab" with length 2 and no NUL, then an empty position sequence.
    body = struct.pack("<iI", 0, 0) + struct.pack("<I", 1) + b"\x00" + b"\x00" * 3
    body += struct.pack("<I", 1) + struct.pack("<I", 2) + b"ab" + b"\x00" * 2
    body += struct.pack("<III", 0, 0, 0)
    data = b"\x00\x01\x00\x00" + body
    assert serialized.joint_state(data).names == ("ab",)
    assert list(deserialize_message(data, JointState).name) == ["ab"]


def test_encoded_padding_is_zero():
    """The template's alignment gaps (rclpy leaves heap bytes there) are zeros: every process
    sends the same bytes for the same numbers."""
    msg = JointState(name=["joint1", "joint2"], position=[0.0, 0.0], velocity=[0.0, 0.0],
                     effort=[0.0, 0.0])
    raw = bytearray(serialize_message(msg))
    for k in (17, 18, 19, 35, 47):              # the gaps after frame_id and the two names
        raw[k] = 0xAB
    data = serialized.Encoder(bytes(raw), serialized.joint_state).write(
        5, [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    assert all(data[k] == 0 for k in (17, 18, 19, 35, 47)), data.hex()
    assert serialized.joint_state(data).position == (1.0, 2.0)


def swap_numbers(msg, rng):
    """The numbers of ``msg`` (a message object) replaced by random ones, in place; the values
    in serialization order, as Encoder.write takes them."""
    out = []

    def stamp(t):
        t.sec, t.nanosec = int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 10**9))
        out.append(t.sec * 1_000_000_000 + t.nanosec)

    def floats(obj, name):
        vals = [float(v) for v in rng.normal(size=len(getattr(obj, name)))]
        setattr(obj, name, vals)
        out.append(vals)

    if isinstance(msg, Clock):
        stamp(msg.clock)
    elif isinstance(msg, Float64MultiArray):
        floats(msg, "data")
    else:
        stamp(msg.header.stamp)
        if isinstance(msg, JointState):
            for f in ("position", "velocity", "effort"):
                floats(msg, f)
        else:
            for pt in msg.points:
                for f in ("positions", "velocities", "accelerations", "effort"):
                    floats(pt, f)
                stamp(pt.time_from_start)
    return out


@settings(max_examples=100, deadline=None)
@given(names=st.lists(texts, max_size=3), n=st.integers(0, 4), points=st.integers(0, 2),
       seed=st.integers(0, 2**32 - 1))
def test_an_encoder_writes_what_rclpy_reads_back(names, n, points, seed):
    """A template's numbers rewritten: rclpy deserializes exactly the message with the new
    numbers (strings, lengths and layout kept)."""
    from rclpy.serialization import deserialize_message

    rng = np.random.default_rng(seed)
    msgs = [
        (serialized.joint_state, JointState(name=names, position=[0.0] * n,
                                            velocity=[1.0] * (n // 2), effort=[2.0] * n)),
        (serialized.joint_trajectory, JointTrajectory(joint_names=names, points=[
            JointTrajectoryPoint(positions=[0.0] * n, velocities=[0.0] * n,
                                 accelerations=[0.0] * (n % 3)) for _ in range(points)])),
        (serialized.float64_multiarray, Float64MultiArray(data=[0.0] * n, layout=MultiArrayLayout(
            dim=[MultiArrayDimension(label=x, size=n, stride=n) for x in names]))),
        (serialized.stamp_ns, Clock()),
    ]
    for read, msg in msgs:
        enc = serialized.Encoder(serialize_message(msg), read)
        values = swap_numbers(msg, rng)
        assert enc.fields == len(values)
        data = enc.write(*values)
        back = deserialize_message(data, type(msg))
        assert back == msg, (read.__name__, msg, back)


def test_an_encoder_refuses_a_wrong_number_of_values():
    enc = serialized.Encoder(serialize_message(JointState(position=[0.0, 0.0])),
                             serialized.joint_state)
    with pytest.raises(ValueError, match="4 fields"):
        enc.write(0, [1.0, 2.0])
    with pytest.raises(struct.error):
        enc.write(0, [1.0], [], [])          # a sequence of another length


@pytest.mark.parametrize("read,msg", paper_messages())
def test_encoded_messages_have_the_size_readers_check(read, msg):
    """No bytes after the last field but its padding to 4: rosbags refuses a message whose
    size does not match (rclpy's serialize_message adds 4 to a one-point JointTrajectory)."""
    from rosbags.typesys import Stores, get_typestore

    data = serialized.Encoder(serialize_message(msg), read).write(
        *serialized.numbers(read(serialize_message(msg))))
    assert len(data) % 4 == 0
    store = get_typestore(Stores.ROS2_JAZZY)
    got = store.deserialize_cdr(data, type(msg).__module__.split(".")[0] + "/msg/"
                                + type(msg).__name__)
    assert got is not None


def equal_results(a, b):
    """Two readers' results equal, floats bit for bit (NaN included)."""
    if isinstance(a, tuple) and a and isinstance(a[0], float) or a == () or b == ():
        same(a, b)
        return
    assert type(a) is type(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, tuple) and (not x or isinstance(x[0], float)):
            same(x, y)
        elif isinstance(x, tuple) and x and isinstance(x[0], tuple):
            for p, q in zip(x, y, strict=True):
                equal_results(p, q)
        else:
            assert x == y


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_fixed_layout_reads_its_layout_directly_and_as_the_reader_does(seed):
    """Messages written by an Encoder of the template (the graph's own) are read at the
    template's offsets, and the result is the reader's, whatever the numbers."""
    rng = np.random.default_rng(seed)
    for read, msg in paper_messages()[:3]:
        fixed = serialized.FixedLayout(serialize_message(msg), read)
        enc = serialized.Encoder(serialize_message(msg), read)
        data = enc.write(*swap_numbers(msg, rng))
        assert fixed.matches(data)
        equal_results(fixed(data), read(data))
        # rclpy's own serialization (other padding bytes, 4 more at the end of a reference)
        equal_results(fixed(serialize_message(msg)), read(serialize_message(msg)))
        assert fixed.matches(serialize_message(msg))


@settings(max_examples=200, deadline=None)
@given(stamp=stamps, frame=texts, names=st.lists(texts, max_size=3), pos=floats, vel=floats,
       n_points=st.integers(0, 2), dims=st.lists(texts, max_size=2))
def test_a_fixed_layout_reads_any_other_layout_as_the_reader_does(stamp, frame, names, pos,
                                                                    vel, n_points, dims):
    """Other strings, lengths or byte order: the reader's result (or its error) all the same."""
    js = JointState(name=names, position=pos, velocity=vel)
    js.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    js.header.frame_id = frame
    jt = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(
        positions=pos, velocities=vel) for _ in range(n_points)])
    jt.header.frame_id = frame
    fa = Float64MultiArray(data=pos, layout=MultiArrayLayout(
        dim=[MultiArrayDimension(label=x, size=1, stride=1) for x in dims]))
    for (read, template), msg in zip(paper_messages()[:3], (js, jt, fa)):
        fixed = serialized.FixedLayout(serialize_message(template), read)
        data = serialize_message(msg)
        equal_results(fixed(data), read(data))
        for cut in (len(data) // 2, 3):
            with pytest.raises(MalformedMessage):
                read(data[:cut])
            with pytest.raises(MalformedMessage):
                fixed(data[:cut])


def test_a_fixed_layout_falls_back_on_names_order_and_byte_order():
    """Same sizes, other bytes: names swapped, a frame id of the same length, big-endian."""
    read = serialized.joint_state
    template = JointState(name=["joint1", "joint2"], position=[0.0, 0.0], velocity=[0.0, 0.0],
                          effort=[0.0, 0.0])
    fixed = serialized.FixedLayout(serialize_message(template), read)
    swapped = JointState(name=["joint2", "joint1"], position=[1.0, 2.0], velocity=[3.0, 4.0],
                         effort=[5.0, 6.0])
    data = serialize_message(swapped)
    assert len(data) == len(serialize_message(template)) and not fixed.matches(data)
    assert fixed(data).names == ("joint2", "joint1") and fixed(data).position == (1.0, 2.0)
    big = bytearray(serialize_message(template))
    big[1] = 0                                 # the header says big-endian: a bad length
    assert not fixed.matches(bytes(big))
    for reader in (read, fixed):
        with pytest.raises(MalformedMessage, match="ends inside a field"):
            reader(bytes(big))


def test_the_graphs_own_messages_take_the_fast_path():
    """What the plant, trajectory and controller send (their Encoders' bytes) is what the
    controller's and plant's fixed readers read directly."""
    from rclpy.serialization import deserialize_message

    from uw_manipulator.nodes._common import (command_message, encoder, fixed_reader,
                                              reference_message, state_message)

    rng = np.random.default_rng(3)
    for make, read in ((state_message, serialized.joint_state),
                       (reference_message, serialized.joint_trajectory),
                       (command_message, serialized.float64_multiarray)):
        msg = make()
        data = encoder(make()).write(*swap_numbers(msg, rng))
        fixed = fixed_reader(make())
        assert fixed.matches(data), make.__name__
        equal_results(fixed(data), read(data))
        assert deserialize_message(data, type(msg)) == msg
