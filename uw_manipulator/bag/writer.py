"""Writing rosbag2-layout MCAP bags (no rclpy)."""

from __future__ import annotations

import itertools
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from uw_manipulator.bag import BagError
from uw_manipulator.bag.schema import message_definition, qos_yaml

#: metadata.yaml's emitter: libyaml's where PyYAML was built with it.
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}
#: An MCAP Message record's opcode, length, channel id, sequence, log time and publish time.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 22          # bytes of a Message record before its data
_RECORD_HEAD = 9             # opcode and length of any record


class _Index(MessageIndex):
    """A chunk's message index for one channel, written with one ``struct`` call (mcap packs
    two fields per message one by one when the chunk ends); the same bytes."""

    def write(self, stream) -> None:
        n = len(self.records)
        stream.write(struct.pack(f"<BQHI{2 * n}Q", Opcode.MESSAGE_INDEX, 6 + 16 * n,
                                 self.channel_id, 16 * n,
                                 *itertools.chain.from_iterable(self.records)))


class _Chunks:
    """Appends Message records to an ``mcap.writer.Writer``'s open chunk a batch at a time.

    ``Writer.add_message`` builds a record object and packs five fields one by one for every
    message: about 13 µs each here, more than the recorder's take of it.  This packs each
    record with one ``struct`` call into the same chunk buffer, keeps the same message index
    (:class:`_Index`), chunk times and statistics, updated once per run of messages that fit
    the chunk, and finishes a chunk at the very message ``add_message`` would: the file is byte
    for byte the one ``add_message`` writes (tested).  It reaches into the writer's private
    state, so :meth:`usable` checks that state first and the bag writer falls back to
    ``add_message`` when a future mcap moves it.
    """

    def __init__(self, writer: Writer, chunk_size: int):
        self.w = writer
        self.chunk_size = chunk_size

    @staticmethod
    def usable(writer: Writer) -> bool:
        cb = getattr(writer, "_Writer__chunk_builder", None)
        return (cb is not None and hasattr(writer, "_Writer__statistics")
                and hasattr(writer, "_Writer__maybe_finalize_chunk")
                and hasattr(cb, "record_writer") and hasattr(cb.record_writer, "_buffer")
                and hasattr(cb, "message_indices") and hasattr(cb, "num_messages")
                and hasattr(cb, "message_start_time") and hasattr(cb, "message_end_time"))

    def add(self, entries) -> None:
        """Append ``(topic info, data, log_time, publish_time)`` entries (a sequence) in order;
        counts each topic's messages in ``info.count`` (the record's sequence number)."""
        w = self.w
        stats = w._Writer__statistics
        counts = stats.channel_message_counts
        cb = w._Writer__chunk_builder
        pack = _MESSAGE_HEAD.pack
        opcode = Opcode.MESSAGE
        limit = self.chunk_size
        i, n = 0, len(entries)
        while i < n:
            # One run: the messages up to the one that fills the open chunk.
            buf = cb.record_writer._buffer
            write = buf.write
            indices = cb.message_indices
            offset = buf.tell()
            first = i
            lo = hi = entries[i][2]
            while i < n:
                info, data, log_time, publish_time = entries[i]
                cid = info.channel_id
                index = indices.get(cid)
                if index is None:
                    index = indices[cid] = _Index(channel_id=cid, records=[])
                index.records.append((log_time, offset))
                size = _MESSAGE_FIXED + len(data)
                write(pack(opcode, size, cid, info.count, log_time, publish_time))
                write(data)
                info.count += 1
                counts[cid] += 1
                if log_time < lo:
                    lo = log_time
                elif log_time > hi:
                    hi = log_time
                offset += _RECORD_HEAD + size
                i += 1
                if offset > limit:
                    break
            k = i - first
            cb.message_start_time = lo if cb.num_messages == 0 else min(cb.message_start_time,
                                                                         lo)
            cb.message_end_time = max(cb.message_end_time, hi)
            cb.num_messages += k
            stats.message_start_time = lo if stats.message_count == 0 else min(
                stats.message_start_time, lo)
            stats.message_end_time = max(stats.message_end_time, hi)
            stats.message_count += k
            if offset > limit:
                w._Writer__maybe_finalize_chunk()    # a new chunk: a new builder buffer


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    #: ``offered_qos_profiles``: may be changed until the channel is registered.
    qos: str
    #: The MCAP channel, or None until the topic's first message is written
    #: (``register_later``, :meth:`BagWriter.add_topic`).
    channel_id: int | None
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
    #: Written into metadata.yaml's ``custom_data`` (values as strings).
    custom_data: dict = field(default_factory=dict)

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
        self._chunks = (_Chunks(self._writer, self.chunk_size) if _Chunks.usable(self._writer)
                        else None)
        self._schemas: dict[str, int] = {}
        self._unregistered = False      # a topic waits for its first message (add_topic)
        self.t_first: int | None = None
        self.t_last = 0
        self.closed = False
        self.write_metadata()

    def add_topic(self, name: str, msgtype: str, qos: str | None = None,
                  register_later: bool = False) -> TopicInfo:
        """Register a topic (idempotent); its channel carries ``offered_qos_profiles``.

        With ``register_later`` the channel is written with the topic's first message (or when
        the bag closes), carrying ``info.qos`` as it is then: a recorder that subscribes before
        the writers exist learns their QoS (a latched topic's durability) only once they are
        there.  An unknown type raises :class:`BagError` here either way.
        """
        if name in self.topics:
            return self.topics[name]
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg",
                data=message_definition(msgtype).encode())
        info = TopicInfo(name, msgtype, qos if qos is not None else qos_yaml(), None)
        if not register_later:
            self.register(info)
        else:
            self._unregistered = True
        self.topics[name] = info
        return info

    def register(self, info: TopicInfo) -> None:
        """Write the channel of a topic added with ``register_later``, with ``info.qos`` as it
        is now (at once, not at its first message: a recorder that knows its writers)."""
        if info.channel_id is not None:
            return
        info.channel_id = self._writer.register_channel(
            topic=info.name, message_encoding="cdr", schema_id=self._schemas[info.msgtype],
            metadata={"offered_qos_profiles": info.qos})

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
        log_time = int(log_time)
        self.write_many([(self.topics[name], bytes(data), log_time,
                          log_time if publish_time is None else int(publish_time))])

    def write_many(self, entries) -> None:
        """Append serialized messages ``(topic info, data, log_time, publish_time)``, in order:
        the recorder's batch, with the least Python per message.

        Raises
        ------
        BagError
            When the file system refuses the data.
        """
        if not entries:
            return
        if self._unregistered:
            for e in entries:
                if e[0].channel_id is None:
                    self.register(e[0])
            self._unregistered = any(t.channel_id is None for t in self.topics.values())
        times = [e[2] for e in entries]
        lo, hi = min(times), max(times)
        self.t_first = lo if self.t_first is None else min(self.t_first, lo)
        self.t_last = max(self.t_last, hi)
        try:
            if self._chunks is not None:
                self._chunks.add(entries)
                return
            add = self._writer.add_message
            for info, data, log_time, publish_time in entries:
                add(info.channel_id, log_time, data, publish_time, info.count)
                info.count += 1
        except OSError as exc:
            raise self._failed(exc) from None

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
            for info in self.topics.values():    # topics that got no message are listed too
                if info.channel_id is None:
                    self.register(info)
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
                       self.t_last - (self.t_first or 0), self.compression, self.custom_data)



def write_metadata(path: Path, files: list[str], topics, start: int, duration: int,
                   compression: str = "none", custom_data: dict | None = None):
    """metadata.yaml of rosbag2 version 9 (Jazzy). ``topics``: (name, type, qos, count);
    ``custom_data``: extra string entries (rosbag2's map<string, string>)."""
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
        "custom_data": {"writer": "uw_manipulator", "chunk_compression": compression,
                        **{str(k): str(v) for k, v in (custom_data or {}).items()}},
        "ros_distro": "jazzy",
    }
    tmp = Path(path) / "metadata.yaml.tmp"
    # libyaml's emitter where PyYAML has it: a recorder rewrites this file at every flush, and
    # the pure-Python one costs about 2 % of its CPU (same document, long strings folded
    # differently).
    tmp.write_text(yaml.dump({"rosbag2_bagfile_information": info}, Dumper=_DUMPER,
                             sort_keys=False))
    os.replace(tmp, Path(path) / "metadata.yaml")
