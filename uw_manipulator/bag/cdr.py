"""Vectorised CDR decoding of the messages a report reads, straight from the serialized bytes
(NumPy only; no rclpy, no per-message Python objects where the layout repeats).

Within a run, every sensor_msgs/JointState, std_msgs/Float64MultiArray and
trajectory_msgs/JointTrajectory (one point) of a topic has the same *layout*: the same frame id,
joint names, array lengths and so the same byte offsets of every number.  A layout is found by
walking one message (:class:`_Walk`); the bytes that fix it (encapsulation, sequence lengths,
strings) are then compared for all messages of that length at once, and the numbers of every
matching message are read at their offsets from one ``(messages, bytes)`` array.  A message
that does not match (another length, other names, an empty array) starts a layout of its own;
past :data:`MAX_LAYOUTS` layouts the rest are walked one by one.  Padding bytes are never
compared: serializers leave them undefined (rclpy's are not zero).

Encoding: plain CDR (XCDR1) as ROS 2 writes it, little- or big-endian, alignment counted from
the end of the 4-byte encapsulation header; an empty sequence has no alignment padding.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from uw_manipulator.bag import BagError
from uw_manipulator.names import JOINT_NAMES
from uw_manipulator.serialized import skip_multiarray_layout

#: Distinct layouts per topic decoded in bulk; messages past them are walked one by one (each
#: new layout costs a pass over the remaining messages).
MAX_LAYOUTS = 16

_HEADER = 4  # encapsulation: 0x00, 0x00 (big-endian) or 0x01 (little-endian), two option bytes


@dataclass
class Messages:
    """Serialized messages of one topic in file order: message ``k`` is
    ``buf[start[k]:start[k] + size[k]]``; ``log_time`` in ns."""

    buf: np.ndarray
    start: np.ndarray
    size: np.ndarray
    log_time: np.ndarray

    @classmethod
    def from_list(cls, datas, log_times=None) -> "Messages":
        """From a sequence of byte strings (and their log times, ns)."""
        size = np.fromiter((len(d) for d in datas), np.int64, len(datas))
        start = np.zeros(len(datas), np.int64)
        np.cumsum(size[:-1], out=start[1:])
        buf = np.frombuffer(b"".join(bytes(d) for d in datas), np.uint8)
        lt = np.zeros(len(datas), np.int64) if log_times is None else np.asarray(log_times,
                                                                                 np.int64)
        return cls(buf, start, size, lt)

    def __len__(self) -> int:
        return len(self.start)

    def message(self, k: int) -> bytes:
        return self.buf[self.start[k]:self.start[k] + self.size[k]].tobytes()

    def rows(self, idx: np.ndarray, length: int) -> np.ndarray:
        """Messages ``idx`` (all ``length`` bytes long) as a ``(len(idx), length)`` uint8 array."""
        if length == 0:
            return np.zeros((len(idx), 0), np.uint8)
        return sliding_window_view(self.buf, length)[self.start[idx]]


@dataclass
class Layout:
    """Where the numbers of a message are, and which bytes must match for another message of
    the same length to have them at the same places.

    Attributes
    ----------
    length : int
        Bytes of the message.
    fixed : ndarray of int
        Offsets of the bytes that fix the layout (encapsulation, lengths, string contents).
    fields : dict
        ``name -> (offset, count, dtype)`` of each number or array of numbers.
    info : dict
        What the fixed bytes say (joint names, array lengths, point count).
    """

    length: int
    fixed: np.ndarray
    fields: dict
    info: dict = field(default_factory=dict)

    def read(self, rows: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of every row (one message per row) as ``(rows, count)``, native order."""
        off, count, dtype = self.fields[name]
        dt = np.dtype(dtype)
        raw = np.ascontiguousarray(rows[:, off:off + dt.itemsize * count])
        return raw.view(dt).reshape(len(rows), count).astype(dt.newbyteorder("="), copy=False)


class _Walk:
    """A cursor over one serialized message that notes each field's offset and the bytes that
    fix the layout."""

    def __init__(self, data: bytes):
        if len(data) < _HEADER or data[0] != 0 or data[1] not in (0, 1):
            raise BagError(f"not a plain CDR message (encapsulation {bytes(data[:4]).hex()})")
        self.data = data
        self.end = "<" if data[1] == 1 else ">"
        self.pos = _HEADER
        self.fixed: list[int] = [0, 1]
        self.fields: dict = {}

    def _take(self, n: int, align: int) -> int:
        self.pos += -(self.pos - _HEADER) % align
        start = self.pos
        self.pos += n
        if self.pos > len(self.data):
            raise BagError(f"CDR message of {len(self.data)} bytes ends inside a field "
                           f"(offset {start}, {n} bytes)")
        return start

    def count(self) -> int:
        """A uint32 that fixes the layout (a sequence or string length)."""
        s = self._take(4, 4)
        self.fixed.extend(range(s, s + 4))
        return struct.unpack_from(self.end + "I", self.data, s)[0]

    def string(self) -> str:
        n = self.count()
        s = self._take(n, 1)
        self.fixed.extend(range(s, s + n))
        return bytes(self.data[s:s + max(n - 1, 0)]).decode("utf-8", "replace")

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self.count())]

    def value(self, name: str, code: str) -> None:
        """A number that varies from message to message (``code``: ``i4``, ``u4``, ``f8``)."""
        size = int(code[1])
        self.fields[name] = (self._take(size, size), 1, self.end + code)

    def float64s(self, name: str) -> int:
        """A float64 sequence; returns its length."""
        n = self.count()
        s = self._take(8 * n, 8) if n else self.pos
        self.fields[name] = (s, n, self.end + "f8")
        return n

    def stamp(self) -> None:
        self.value("sec", "i4")
        self.value("nanosec", "u4")

    def layout(self, **info) -> Layout:
        return Layout(len(self.data), np.array(self.fixed, np.int64), self.fields, info)


def joint_state_layout(data: bytes) -> Layout:
    """Layout of a serialized sensor_msgs/JointState."""
    w = _Walk(data)
    w.stamp()
    w.string()                                        # header.frame_id
    names = w.strings()
    counts = {f: w.float64s(f) for f in ("position", "velocity", "effort")}
    return w.layout(names=names, **counts)


def multiarray_layout(data: bytes) -> Layout:
    """Layout of a serialized std_msgs/Float64MultiArray."""
    w = _Walk(data)
    skip_multiarray_layout(w)                          # its sizes are fixed bytes
    return w.layout(data=w.float64s("data"))


_POINT = ("positions", "velocities", "accelerations", "effort")


def trajectory_layout(data: bytes) -> Layout:
    """Layout of a serialized trajectory_msgs/JointTrajectory; the fields are those of its first
    point (``positions``, ``velocities``, ``accelerations``, ``effort``, ``tfs_sec``,
    ``tfs_nanosec``)."""
    w = _Walk(data)
    w.stamp()
    w.string()
    names = w.strings()
    points = w.count()
    counts = {}
    for k in range(points):                           # later points are walked, not read
        prefix = f"point{k}." if k else ""
        got = {f: w.float64s(prefix + f) for f in _POINT}
        w.value(prefix + "tfs_sec", "i4")
        w.value(prefix + "tfs_nanosec", "u4")
        counts = counts or got
    return w.layout(joint_names=names, points=points, **counts)


def _groups(msgs: Messages, layout_of):
    """Yield ``(indices, layout, rows)``: messages that share a layout and their bytes."""
    left = np.arange(len(msgs))
    for _ in range(MAX_LAYOUTS):
        if not left.size:
            return
        lay = layout_of(msgs.message(left[0]))
        same = left[msgs.size[left] == lay.length]
        rows = msgs.rows(same, lay.length)
        mask = np.zeros(lay.length, bool)
        mask[lay.fixed] = True
        ok = ~np.any((rows != rows[0]) & mask, axis=1)  # rows[0] is the message walked
        yield same[ok], lay, rows[ok]
        left = left[~np.isin(left, same[ok], assume_unique=True)]
    for k in left:                                    # too many layouts: one by one
        data = msgs.message(k)
        lay = layout_of(data)
        yield np.array([k]), lay, np.frombuffer(data, np.uint8)[None, :]


def _stamps(lay: Layout, rows: np.ndarray) -> np.ndarray:
    """header.stamp of each row as integer ns."""
    return (lay.read(rows, "sec")[:, 0].astype(np.int64) * 1_000_000_000
            + lay.read(rows, "nanosec")[:, 0].astype(np.int64))


@dataclass
class JointStates:
    """Decoded sensor_msgs/JointState messages, one row per message, columns in the order of
    the joints asked for: ``stamp`` ns; ``position`` rad, ``velocity`` rad/s, ``effort`` N·m
    (NaN where a message has no effort)."""

    stamp: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def joint_states(msgs: Messages, joints=JOINT_NAMES) -> JointStates:
    """Decode JointState messages, picking ``joints`` by name in every message.

    Raises
    ------
    BagError
        A message lacks one of ``joints`` or has fewer positions or velocities than names.
    """
    n, m = len(msgs), len(joints)
    out = JointStates(np.zeros(n, np.int64), *(np.full((n, m), np.nan) for _ in range(3)))
    for idx, lay, rows in _groups(msgs, joint_state_layout):
        names = lay.info["names"]
        missing = [j for j in joints if j not in names]
        if missing:
            raise BagError(f"joint state {idx[0]} names {names}, not {', '.join(missing)}")
        cols = [names.index(j) for j in joints]
        out.stamp[idx] = _stamps(lay, rows)
        for f in ("position", "velocity", "effort"):
            if f == "effort" and lay.info[f] == 0:
                continue                              # no effort: NaN
            if lay.info[f] <= max(cols):
                raise BagError(f"joint state {idx[0]} has {lay.info[f]} {f} values for "
                               f"{len(names)} names")
            getattr(out, f)[idx] = lay.read(rows, f)[:, cols]
    return out


@dataclass
class Arrays:
    """Decoded std_msgs/Float64MultiArray data, one row per message: ``data`` padded with NaN
    to the longest message, ``length`` the number of values each message has."""

    data: np.ndarray
    length: np.ndarray

    def row(self, k: int) -> np.ndarray:
        return self.data[k, :self.length[k]]


def multiarrays(msgs: Messages) -> Arrays:
    """Decode Float64MultiArray messages (the layout dimensions are not returned)."""
    parts = [(idx, lay.read(rows, "data")) for idx, lay, rows in
             _groups(msgs, multiarray_layout)]
    width = max((v.shape[1] for _, v in parts), default=0)
    out = Arrays(np.full((len(msgs), width), np.nan), np.zeros(len(msgs), np.int64))
    for idx, v in parts:
        out.data[idx, :v.shape[1]] = v
        out.length[idx] = v.shape[1]
    return out


@dataclass
class References:
    """Decoded trajectory_msgs/JointTrajectory messages, first point only, one row per message:
    ``stamp`` ns; ``positions`` rad, ``velocities`` rad/s, ``accelerations`` rad/s² (NaN
    padded); ``counts`` (messages, 4): number of positions, velocities, accelerations, effort
    values (-1 for a message without points)."""

    stamp: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    counts: np.ndarray


def references(msgs: Messages, width: int = len(JOINT_NAMES)) -> References:
    """Decode JointTrajectory messages: stamp and the first point's arrays (values past
    ``width`` are dropped; the counts tell)."""
    n = len(msgs)
    out = References(np.zeros(n, np.int64), *(np.full((n, width), np.nan) for _ in range(3)),
                     np.full((n, 4), -1, np.int64))
    for idx, lay, rows in _groups(msgs, trajectory_layout):
        out.stamp[idx] = _stamps(lay, rows)
        if not lay.info["points"]:
            continue
        out.counts[idx] = [lay.info[f] for f in _POINT]
        for f in _POINT[:3]:
            k = min(lay.info[f], width)
            if k:
                getattr(out, f)[idx, :k] = lay.read(rows, f)[:, :k]
    return out
