"""Serialized messages read one at a time, without rclpy or message objects.

A lockstep step hands a few small messages from node to node, and rclpy turns each one it
delivers into a Python message object (20-50 µs a message here, several times that on a VM
whose CPU has just woken up).  The nodes therefore take the messages of the critical path
serialized (``raw=True``) and read the few numbers they need here: a state, a reference, a
command, a tick; and they send theirs as bytes made by :class:`Encoder`, which rewrites the
numbers of a message serialized once.  :class:`FixedLayout` reads the messages laid out as
such a template at its offsets.  (:mod:`uw_manipulator.bag.cdr` reads whole topics of a
bag at once; this module one message.)

Encoding: plain CDR (XCDR1) as ROS 2 writes it: a 4-byte encapsulation header (``00 00``
big-endian, ``00 01`` little-endian, two option bytes), then the fields in order, each aligned
to its size counted from the end of the header; a string is a uint32 length (with its NUL) and
the bytes; a sequence a uint32 count and the elements.  A message that does not parse raises
:class:`MalformedMessage`.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_HEADER = 4
_U32 = {"<": struct.Struct("<I").unpack_from, ">": struct.Struct(">I").unpack_from}
_TIME = {"<": struct.Struct("<iI").unpack_from, ">": struct.Struct(">iI").unpack_from}


class MalformedMessage(ValueError):
    """Bytes that are not a serialized message of the expected type."""


class _Cursor:
    """Reads the fields of one serialized message in order."""

    __slots__ = ("data", "pos", "end")

    def __init__(self, data: bytes):
        if len(data) < _HEADER or data[0] != 0 or data[1] > 1:
            raise MalformedMessage(f"not plain CDR (encapsulation {bytes(data[:4]).hex()})")
        self.data = data
        self.pos = _HEADER
        self.end = "<" if data[1] else ">"

    def _at(self, size: int, align: int) -> int:
        start = self.pos + (-(self.pos - _HEADER) % align)
        self.pos = start + size
        if self.pos > len(self.data):
            raise MalformedMessage(f"message of {len(self.data)} bytes ends inside a field "
                                   f"at offset {start}")
        return start

    def count(self) -> int:
        """A uint32 (a sequence's or string's length)."""
        return _U32[self.end](self.data, self._at(4, 4))[0]

    def time_ns(self) -> int:
        """A builtin_interfaces/Time or Duration (int32 s, uint32 ns), in integer ns."""
        sec, nsec = _TIME[self.end](self.data, self._at(8, 4))
        return sec * 1_000_000_000 + nsec

    def string(self) -> str:
        """A string; its terminating NUL dropped (kept, as Fast CDR does, if missing) and bytes
        that are not UTF-8 replaced, as rclpy's message conversion does."""
        n = self.count()
        start = self._at(n, 1)
        raw = bytes(self.data[start:start + n])
        return (raw[:-1] if raw.endswith(b"\x00") else raw).decode(errors="replace")

    def strings(self) -> tuple[str, ...]:
        return tuple(self.string() for _ in range(self.count()))

    def float64s(self) -> tuple[float, ...]:
        n = self.count()
        if n == 0:
            return ()           # an empty sequence has no alignment padding
        return struct.unpack_from(f"{self.end}{n}d", self.data, self._at(8 * n, 8))


class JointStateData(NamedTuple):
    """A sensor_msgs/JointState: ``stamp_ns`` (header stamp, ns), joint names, positions
    (rad), velocities (rad/s) and efforts (N·m)."""

    stamp_ns: int
    frame_id: str
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class TrajectoryPointData(NamedTuple):
    """A trajectory_msgs/JointTrajectoryPoint; ``time_from_start_ns`` in ns."""

    positions: tuple[float, ...]
    velocities: tuple[float, ...]
    accelerations: tuple[float, ...]
    effort: tuple[float, ...]
    time_from_start_ns: int


class JointTrajectoryData(NamedTuple):
    """A trajectory_msgs/JointTrajectory: header stamp (ns), joint names and points."""

    stamp_ns: int
    frame_id: str
    joint_names: tuple[str, ...]
    points: tuple[TrajectoryPointData, ...]


def _walk_joint_state(c: _Cursor) -> JointStateData:
    stamp = c.time_ns()
    return JointStateData(stamp, c.string(), c.strings(), c.float64s(), c.float64s(),
                          c.float64s())


def joint_state(data: bytes) -> JointStateData:
    """Read a serialized sensor_msgs/JointState."""
    return _walk_joint_state(_Cursor(data))


def _walk_joint_trajectory(c: _Cursor) -> JointTrajectoryData:
    stamp = c.time_ns()
    frame_id = c.string()
    names = c.strings()
    points = tuple(TrajectoryPointData(c.float64s(), c.float64s(), c.float64s(), c.float64s(),
                                       c.time_ns())
                   for _ in range(c.count()))
    return JointTrajectoryData(stamp, frame_id, names, points)


def joint_trajectory(data: bytes) -> JointTrajectoryData:
    """Read a serialized trajectory_msgs/JointTrajectory."""
    return _walk_joint_trajectory(_Cursor(data))


def skip_multiarray_layout(cursor) -> None:
    """Move ``cursor`` (anything with ``count()`` and ``string()``, also
    :mod:`uw_manipulator.bag.cdr`'s) past a std_msgs/MultiArrayLayout."""
    for _ in range(cursor.count()):     # dim: label, size, stride
        cursor.string()
        cursor.count()
        cursor.count()
    cursor.count()                      # data_offset


def _walk_float64_multiarray(c: _Cursor) -> tuple[float, ...]:
    skip_multiarray_layout(c)
    return c.float64s()


def float64_multiarray(data: bytes) -> tuple[float, ...]:
    """The ``data`` of a serialized std_msgs/Float64MultiArray (its layout is skipped)."""
    return _walk_float64_multiarray(_Cursor(data))


def stamp_ns(data: bytes) -> int:
    """The ``header.stamp`` (ns) of a serialized message whose first field is a
    std_msgs/Header, or the ``clock`` of a rosgraph_msgs/Clock (a recorder reads it from every
    message: no cursor)."""
    if len(data) < _HEADER + 8 or data[0] != 0 or data[1] > 1:
        raise MalformedMessage(f"no stamp in {len(data)} bytes starting {bytes(data[:4]).hex()}")
    sec, nsec = _TIME["<" if data[1] else ">"](data, _HEADER)
    return sec * 1_000_000_000 + nsec


def numbers(read_result) -> tuple:
    """A reader's result as :meth:`Encoder.write`'s values (its number fields in order)."""
    if isinstance(read_result, JointStateData):
        return (read_result.stamp_ns, read_result.position, read_result.velocity,
                read_result.effort)
    if isinstance(read_result, JointTrajectoryData):
        out = [read_result.stamp_ns]
        for p in read_result.points:
            out += [p.positions, p.velocities, p.accelerations, p.effort, p.time_from_start_ns]
        return tuple(out)
    return (read_result,)           # a stamp, or a Float64MultiArray's data


class _Marking(_Cursor):
    """A cursor that notes where each number field is (in the order read), and the alignment
    gaps between fields."""

    __slots__ = ("numbers", "gaps")

    def __init__(self, data: bytes):
        super().__init__(data)
        self.numbers: list[tuple[int, struct.Struct, bool]] = []   # offset, packer, is time
        self.gaps: list[tuple[int, int]] = []

    def _at(self, size: int, align: int) -> int:
        before = self.pos
        start = super()._at(size, align)
        if start > before:
            self.gaps.append((before, start))
        return start

    def time_ns(self) -> int:
        t = super().time_ns()
        self.numbers.append((self.pos - 8, struct.Struct(self.end + "iI"), True))
        return t

    def float64s(self) -> tuple[float, ...]:
        values = super().float64s()
        n = len(values)
        self.numbers.append((self.pos - 8 * n, struct.Struct(f"{self.end}{n}d"), False))
        return values


#: The message types an :class:`Encoder` writes: the reader of each and how it walks them.
_WALKS = {joint_state: _walk_joint_state, joint_trajectory: _walk_joint_trajectory,
          float64_multiarray: _walk_float64_multiarray, stamp_ns: lambda c: c.time_ns()}


class Encoder:
    """Messages of one layout written as bytes: a serialized template with its numbers
    rewritten.

    Parameters
    ----------
    template : bytes
        One message, serialized (rclpy's ``serialize_message``); its strings and sequence
        lengths are those of every message written.
    read : callable
        This module's reader of its type (:func:`joint_state`, :func:`joint_trajectory`,
        :func:`float64_multiarray`, or :func:`stamp_ns` for a rosgraph_msgs/Clock).

    :meth:`write` takes the message's number fields in the order they are serialized: a time
    as integer ns (a header stamp, a ``time_from_start``), a float64 sequence as a sequence of
    its (fixed) length; strings and lengths stay the template's.
    """

    def __init__(self, template: bytes, read):
        c = _Marking(template)
        _WALKS[read](c)
        # rclpy's serialize_message may add bytes after the last field (4 to a one-point
        # JointTrajectory), where DDS sends none; a reader that checks the size (rosbags)
        # wants the fields padded to a multiple of 4 and no more.
        end = c.pos + (-c.pos % 4)
        buf = bytearray(template[:end])
        # Padding as rclpy's serializer leaves it is whatever its buffer held (heap bytes,
        # different in every process): zeros instead, so that every run sends the same bytes.
        for a, b in c.gaps + [(c.pos, end)]:
            buf[a:b] = bytes(b - a)
        self._template = bytes(buf)
        self._fields = c.numbers

    @property
    def fields(self) -> int:
        """How many values :meth:`write` takes."""
        return len(self._fields)

    def write(self, *values) -> bytes:
        """The serialized message with these numbers."""
        if len(values) != len(self._fields):
            raise ValueError(f"{len(values)} values for {len(self._fields)} fields")
        buf = bytearray(self._template)
        for (offset, packer, is_time), value in zip(self._fields, values):
            if is_time:
                packer.pack_into(buf, offset, *divmod(value, 1_000_000_000))
            else:
                packer.pack_into(buf, offset, *value)
        return bytes(buf)


def _with_numbers(like, values: list):
    """``like`` (a reader's result) with its number fields replaced by ``values`` (in
    :func:`numbers`' order)."""
    if isinstance(like, JointStateData):
        return JointStateData(values[0], like.frame_id, like.names, values[1], values[2],
                              values[3])
    if isinstance(like, JointTrajectoryData):
        points = tuple([TrajectoryPointData(*values[i:i + 5])
                        for i in range(1, 1 + 5 * len(like.points), 5)])
        return JointTrajectoryData(values[0], like.frame_id, like.joint_names, points)
    return values[0]


class FixedLayout:
    """One of this module's readers (:func:`joint_state`, :func:`joint_trajectory`,
    :func:`float64_multiarray`), fast for messages laid out as a template.

    The nodes of a graph send every state, reference and command with the same strings and
    sequence lengths (:class:`Encoder`).  Such a message differs from the template only in its
    numbers and its alignment padding; once every other byte is found equal, the numbers are
    read at the template's offsets (about 3 µs, against 8-10 µs for walking a state's or a
    reference's strings: ``bench/bench_messages.py``).  Any other message goes to the reader
    itself, so the result is always the reader's, errors included.

    Parameters
    ----------
    template : bytes
        One message, serialized; ``read`` must read it.
    read : callable
        The reader of its type.
    """

    def __init__(self, template: bytes, read):
        c = _Marking(template)
        self._like = _WALKS[read](c)
        self._read = read
        self._size = c.pos
        # The bytes to compare: all up to the last field but the numbers and the padding.
        skip = sorted([(off, off + p.size) for off, p, _ in c.numbers] + c.gaps)
        spans, pos = [], 0
        for a, b in skip:
            if a > pos:
                spans.append((pos, a, template[pos:a]))
            pos = max(pos, b)
        if pos < c.pos:
            spans.append((pos, c.pos, template[pos:c.pos]))
        self._spans = tuple(spans)
        self._fields = tuple((off, p.unpack_from, is_time) for off, p, is_time in c.numbers)

    def matches(self, data: bytes) -> bool:
        """Whether ``data`` is laid out as the template (its numbers are read directly)."""
        if len(data) < self._size:
            return False
        for a, b, want in self._spans:
            if data[a:b] != want:
                return False
        return True

    def __call__(self, data: bytes):
        """``read(data)``."""
        if not self.matches(data):
            return self._read(data)
        values = []
        for off, unpack, is_time in self._fields:
            if is_time:
                sec, nsec = unpack(data, off)
                values.append(sec * 1_000_000_000 + nsec)
            else:
                values.append(unpack(data, off))
        return _with_numbers(self._like, values)
