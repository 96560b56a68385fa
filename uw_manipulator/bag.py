"""rosbag2-layout MCAP bags: writing, reading, repairing (no rclpy here).

A bag is a directory ``<name>/`` with ``metadata.yaml`` (rosbag2 version 9, Jazzy) and
``<name>_0.mcap`` (profile ``ros2``, ``ros2msg`` schemas with full concatenated definitions,
``cdr`` messages, channel metadata ``offered_qos_profiles`` equal to metadata.yaml's).
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
_INF_DURATION = {"sec": 2147483647, "nsec": 4294967295}


class BagError(Exception):
    """A bag cannot be written or read; the message says why."""


def msg_search_dirs() -> list[Path]:
    """``share/`` directories that may hold ``<pkg>/msg/<Name>.msg``."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, "/opt/ros/jazzy"]
    return [Path(p) / "share" for p in prefixes if (Path(p) / "share").is_dir()]


def _msg_text(msgtype: str) -> str:
    pkg, _, name = msgtype.partition("/msg/")
    for d in msg_search_dirs():
        f = d / pkg / "msg" / f"{name}.msg"
        if f.exists():
            return f.read_text()
    raise BagError(f"no .msg definition found for {msgtype} (looked under "
                   f"{', '.join(str(d) for d in msg_search_dirs())})")


def _dependencies(msgtype: str, text: str) -> list[str]:
    """Message types a .msg text refers to (constants and defaults have primitive types)."""
    pkg = msgtype.partition("/msg/")[0]
    deps = []
    for line in text.splitlines():
        parts = line.split("#", 1)[0].split()
        if len(parts) < 2:
            continue
        base = re.sub(r"(<=\d+)?(\[[^\]]*\])?$", "", parts[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        if base == "Header":
            deps.append("std_msgs/msg/Header")
        elif "/" in base:
            deps.append(f"{base.split('/')[0]}/msg/{base.split('/')[-1]}")
        else:
            deps.append(f"{pkg}/msg/{base}")
    return deps


def message_definition(msgtype: str) -> str:
    """The full ``ros2msg`` definition: the type's text, then each dependency once, each after
    a line of 80 '=' and ``MSG: pkg/Name`` (the format rosbag2 writes)."""
    main = _msg_text(msgtype)
    out, seen, queue = [main.rstrip("\n")], {msgtype}, _dependencies(msgtype, main)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(dep)
        pkg, _, name = dep.partition("/msg/")
        out.append("=" * 80 + f"\nMSG: {pkg}/{name}\n" + text.rstrip("\n"))
        queue += _dependencies(dep, text)
    return "\n".join(out) + "\n"


def qos_yaml(reliable: bool = True, transient_local: bool = False, depth: int = 1000) -> str:
    """``offered_qos_profiles`` as rosbag2 (Jazzy) serialises it: a YAML list in a string."""
    prof = {"history": "keep_last", "depth": depth,
            "reliability": "reliable" if reliable else "best_effort",
            "durability": "transient_local" if transient_local else "volatile",
            "deadline": dict(_INF_DURATION), "lifespan": dict(_INF_DURATION),
            "liveliness": "automatic", "liveliness_lease_duration": dict(_INF_DURATION),
            "avoid_ros_namespace_conventions": False}
    return yaml.safe_dump([prof], sort_keys=False)


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    qos: str
    channel_id: int
    count: int = 0


@dataclass
class BagWriter:
    """Write one bag directory.

    Parameters
    ----------
    path : Path
        The bag directory; must not exist, its parent must be writable.
    compression : str
        MCAP chunk compression: ``zstd``, ``lz4`` or ``none``.
    chunk_size : int
        Bytes per chunk; a chunk reaches the disk when full or on :meth:`flush`, so a crashed
        recorder loses at most one chunk.
    min_free_bytes : int
        Refuse to start when the file system has less free space than this.
    """

    path: Path
    compression: str = "zstd"
    chunk_size: int = 256 * 1024
    min_free_bytes: int = 64 * 1024 * 1024
    topics: dict = field(default_factory=dict)

    def __post_init__(self):
        self.path = Path(self.path)
        if self.compression not in COMPRESSION:
            raise BagError(f"compression must be one of {', '.join(COMPRESSION)} "
                           f"(got {self.compression!r})")
        if self.path.exists():
            raise BagError(f"bag directory {self.path} exists already")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise BagError(f"cannot create bag {self.path}: {parent} is not a directory")
        if not os.access(parent, os.W_OK):
            raise BagError(f"cannot create bag {self.path}: {parent} is not writable")
        free = shutil.disk_usage(parent).free
        if free < self.min_free_bytes:
            raise BagError(f"cannot create bag {self.path}: only {free // 2**20} MiB free on "
                           f"{parent} (need {self.min_free_bytes // 2**20} MiB)")
        self.path.mkdir()
        self.file = self.path / f"{self.path.name}_0.mcap"
        self._fh = open(self.file, "wb")
        self._writer = Writer(self._fh, chunk_size=self.chunk_size,
                              compression=COMPRESSION[self.compression])
        self._writer.start(profile="ros2", library="uw_manipulator")
        self._schemas: dict[str, int] = {}
        self.t_first: int | None = None
        self.t_last = 0
        self.closed = False
        self.write_metadata()

    def add_topic(self, name: str, msgtype: str, qos: str | None = None) -> TopicInfo:
        """Register a topic (idempotent); its channel carries ``offered_qos_profiles``."""
        if name in self.topics:
            return self.topics[name]
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg",
                data=message_definition(msgtype).encode())
        qos = qos if qos is not None else qos_yaml()
        cid = self._writer.register_channel(topic=name, message_encoding="cdr",
                                            schema_id=self._schemas[msgtype],
                                            metadata={"offered_qos_profiles": qos})
        info = TopicInfo(name, msgtype, qos, cid)
        self.topics[name] = info
        return info

    def _failed(self, exc: OSError) -> BagError:
        """The one-line error for a failed write (a full disk, a vanished directory)."""
        return BagError(f"cannot write bag {self.path}: {exc.strerror or exc}")

    def write(self, name: str, data: bytes, log_time: int, publish_time: int | None = None):
        """Append one serialized (CDR) message; times in ns.

        Raises
        ------
        BagError
            When the file system refuses the data (a full chunk reaches the disk here).
        """
        info = self.topics[name]
        try:
            self._writer.add_message(channel_id=info.channel_id, log_time=int(log_time),
                                     data=bytes(data),
                                     publish_time=int(publish_time if publish_time is not None
                                                      else log_time),
                                     sequence=info.count)
        except OSError as exc:
            raise self._failed(exc) from None
        info.count += 1
        if self.t_first is None or log_time < self.t_first:
            self.t_first = int(log_time)
        self.t_last = max(self.t_last, int(log_time))

    def flush(self):
        """Push the open chunk to disk (crash safety) and refresh metadata.yaml."""
        try:
            self._writer.flush()   # finishes the open chunk and writes it through to the file
            self.write_metadata()
        except OSError as exc:
            raise self._failed(exc) from None

    def close(self):
        """Write the MCAP summary and the final metadata.yaml.

        If the file system refuses them, the file is closed all the same and a
        :class:`BagError` says so; the chunks already written stay readable and
        ``uw-manipulator bag-repair`` restores summary and metadata once there is room.
        """
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._fh.close()
            self.write_metadata()
        except OSError as exc:
            try:
                self._fh.close()
            except OSError:
                pass                # the data that could not be written is lost either way
            raise BagError(f"{self._failed(exc)}; the bag is incomplete, run `uw-manipulator "
                           f"bag-repair {self.path}` once there is room") from None

    def write_metadata(self):
        counts = [(t.name, t.msgtype, t.qos, t.count) for t in self.topics.values()]
        write_metadata(self.path, [self.file.name], counts, self.t_first or 0,
                       self.t_last - (self.t_first or 0), self.compression)


def cdr_stamp_ns(data: bytes) -> int | None:
    """The ``header.stamp`` (ns) of a serialized message whose first field is a
    std_msgs/Header (also the ``clock`` of a rosgraph_msgs/Clock), read without decoding it."""
    if len(data) < 12 or data[0] != 0:
        return None
    sec, nsec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


class LogClock:
    """Sim-time log times for a recorder that do not depend on the order of delivery.

    A message is logged at the sim time at which it was *sent*: the tick of the latest
    ``/clock`` whose DDS source timestamp is not after the message's (both are wall times of
    the one host the graph runs on).  Taking ``/clock`` and the other topics as they come would
    log a command at its own step or the next one, depending on which of the two the recorder
    happened to take first.  In lockstep every message the plant sends, and every reply to it,
    is then logged at the step it belongs to, on every rerun.  A message stamped ahead of that
    time by at most ``max_stamp_lead_ns`` (a reference the trajectory sends ``lookahead``
    steps early, which races the plant's next tick) is logged at its stamp.

    Parameters
    ----------
    max_stamp_lead_ns : int
        Largest lead of a header stamp over the time of sending that is taken as the log time
        (ns); 0 never uses stamps.
    history : int
        Ticks remembered; a message sent before the oldest of them is logged at that one.

    Notes
    -----
    A message can reach the recorder before a tick sent earlier (the plant writes /clock to the
    trajectory before the recorder, and the trajectory answers at once): then it is looked up
    among older ticks.  Only references are sent in reaction to /clock alone, and their stamp
    puts them right.
    """

    def __init__(self, max_stamp_lead_ns: int = 1_000_000_000, history: int = 100_000):
        self.max_stamp_lead_ns = int(max_stamp_lead_ns)
        self._ticks: deque[tuple[int, int]] = deque(maxlen=history)

    def tick(self, source_ns: int, tick_ns: int) -> None:
        """Note a ``/clock`` message: sent at wall time ``source_ns``, for sim time ``tick_ns``."""
        self._ticks.append((int(source_ns), int(tick_ns)))

    def sent_time(self, source_ns: int) -> int | None:
        """Sim time (ns) at which a message sent at wall time ``source_ns`` was sent: the tick of
        the latest /clock sent before it; ``None`` before any tick is known."""
        if not self._ticks:
            return None
        for src, tick in reversed(self._ticks):     # the match is almost always the last one
            if src <= source_ns:
                return tick
        return self._ticks[0][1]

    def log_time(self, sent_ns: int, stamp_ns: int | None = None) -> int:
        """Log time (ns) of a message sent at sim time ``sent_ns`` with header stamp
        ``stamp_ns`` (``None``: no header)."""
        if stamp_ns is not None and 0 < stamp_ns - sent_ns <= self.max_stamp_lead_ns:
            return stamp_ns
        return sent_ns


def write_metadata(path: Path, files: list[str], topics, start: int, duration: int,
                   compression: str = "none"):
    """metadata.yaml of rosbag2 version 9 (Jazzy). ``topics``: (name, type, qos, count)."""
    total = sum(t[3] for t in topics)
    info = {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": n, "type": ty, "serialization_format": "cdr",
                                "offered_qos_profiles": q, "type_description_hash": ""},
             "message_count": c} for n, ty, q, c in topics],
        # MCAP chunk compression is inside the file; rosbag2-level compression is not used.
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": list(files),
        "files": [{"path": f, "starting_time": {"nanoseconds_since_epoch": int(start)},
                   "duration": {"nanoseconds": int(duration)}, "message_count": total}
                  for f in files],
        "custom_data": {"writer": "uw_manipulator", "chunk_compression": compression},
        "ros_distro": "jazzy",
    }
    tmp = Path(path) / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    os.replace(tmp, Path(path) / "metadata.yaml")


def bag_file(path) -> Path:
    """The MCAP file of a bag directory (or the file itself)."""
    p = Path(path)
    if p.is_file():
        return p
    files = sorted(p.glob("*.mcap"))
    if not files:
        raise BagError(f"{p} holds no .mcap file")
    return files[0]


def _stream(path, topics=None):
    """Yield ``(channel, schema, message)`` records in file order; a truncated tail (a recorder
    that died) ends the stream instead of raising."""
    wanted = set(topics) if topics else None
    with open(bag_file(path), "rb") as fh:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    if wanted is None or ch.topic in wanted:
                        yield ch, schemas[ch.schema_id], rec
        except (McapError, EOFError, ValueError):
            pass


def iter_messages(path, topics=None):
    """Yield ``(topic, msgtype, log_time_ns, data)`` in file order (works on truncated files)."""
    for ch, schema, rec in _stream(path, topics):
        yield ch.topic, schema.name, rec.log_time, rec.data


def channel_info(path) -> list[tuple[str, str, str]]:
    """(topic, type, offered_qos_profiles) of every channel, from a complete or truncated file."""
    out = []
    with open(bag_file(path), "rb") as fh:
        schemas = {}
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    out.append((rec.topic, schemas.get(rec.schema_id, ""),
                                rec.metadata.get("offered_qos_profiles", "")))
        except (McapError, EOFError, ValueError):
            pass  # truncated tail
    return out


def has_summary(path) -> bool:
    try:
        with open(bag_file(path), "rb") as fh:
            return make_reader(fh).get_summary() is not None
    except Exception:
        return False


def repair(path) -> dict:
    """Rewrite a bag whose recorder died: a complete MCAP (summary, index) and metadata.yaml.

    Every message that reached the disk is kept.  Returns the per-topic message counts.
    """
    path = Path(path)
    src = bag_file(path)
    chans = {t: (ty, q) for t, ty, q in channel_info(src)}
    tmp_dir = path.parent / f".{path.name}.repair"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    w = BagWriter(tmp_dir, compression="zstd", min_free_bytes=0)
    for topic, (ty, q) in chans.items():
        w.add_topic(topic, ty, q)
    for topic, ty, t, data in iter_messages(src):
        w.write(topic, data, t)
    w.close()
    counts = {t.name: t.count for t in w.topics.values()}
    os.replace(w.file, src)
    files = [src.name]
    write_metadata(path, files, [(t.name, t.msgtype, t.qos, t.count) for t in w.topics.values()],
                   w.t_first or 0, w.t_last - (w.t_first or 0), "zstd")
    shutil.rmtree(tmp_dir)
    return counts


def decode_messages(path, topics=None):
    """Yield ``(topic, log_time_ns, message)`` decoded without ROS (mcap-ros2-support)."""
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    decoders = {}
    for ch, schema, rec in _stream(path, topics):
        dec = decoders.get(ch.id)
        if dec is None:
            dec = decoders[ch.id] = factory.decoder_for("cdr", schema)
        yield ch.topic, rec.log_time, dec(rec.data)


def read_run(path):
    """A recorded run as a :class:`~uw_manipulator.simulator.SimResult`.

    One row per ``/joint_states`` message; the reference of the same stamp; τ_k is the effort of
    the next state (the torque applied over that step) and, for the last row, the last command;
    controller internals (``/<controller>/internals``) by order when their count matches.
    """
    import numpy as np

    from uw_manipulator.controllers import INTERNAL_NAMES
    from uw_manipulator.simulator import SimResult, ns_to_s, stamp_ns

    states, refs, cmds, internals, controller = [], {}, [], [], None
    for topic, _, msg in decode_messages(path):
        if topic == "/joint_states":
            names = list(msg.name)
            idx = [names.index("joint1"), names.index("joint2")]
            states.append((stamp_ns(msg.header.stamp), [msg.position[i] for i in idx],
                           [msg.velocity[i] for i in idx],
                           [msg.effort[i] for i in idx] if len(msg.effort) else [np.nan] * 2))
        elif topic == "/reference_trajectory":
            pt = msg.points[0]
            refs[stamp_ns(msg.header.stamp)] = (list(pt.positions), list(pt.velocities),
                                           list(pt.accelerations) or [0.0, 0.0])
        elif topic == "/effort_controller/commands":
            cmds.append(list(msg.data))
        elif topic.endswith("/internals"):
            controller = topic.strip("/").split("/")[0]
            internals.append(list(msg.data))
    if not states:
        raise BagError(f"{path}: no /joint_states messages")
    n = len(states)
    nan3 = ([np.nan] * 2,) * 3
    t = np.array([ns_to_s(s[0]) for s in states])
    q = np.array([s[1] for s in states])
    dq = np.array([s[2] for s in states])
    R = [refs.get(s[0], nan3) for s in states]
    tau = np.array([states[k + 1][3] for k in range(n - 1)]
                   + [cmds[-1] if cmds else [np.nan] * 2]).reshape(n, 2)
    ints = {}
    if len(internals) == n:
        arr = np.array(internals)
        ints = {name: arr[:, 2 * i:2 * i + 2] for i, name in enumerate(INTERNAL_NAMES)}
    meta = {"source": str(path), "controller": (controller or "").replace("_controller", ""),
            "commands": len(cmds)}
    return SimResult(t=t, q=q, dq=dq, qd=np.array([r[0] for r in R]),
                     dqd=np.array([r[1] for r in R]), ddqd=np.array([r[2] for r in R]),
                     tau=tau, internals=ints, meta=meta)
