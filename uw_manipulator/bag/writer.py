"""Writing rosbag2-layout MCAP bags (no rclpy)."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from uw_manipulator.bag import BagError
from uw_manipulator.bag.schema import message_definition, qos_yaml

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}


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

    def write_many(self, entries) -> None:
        """Append serialized messages ``(topic info, data, log_time, publish_time)``, in order:
        the recorder's batch, with the least Python per message.

        Raises
        ------
        BagError
            When the file system refuses the data.
        """
        add = self._writer.add_message
        t_first, t_last = self.t_first, self.t_last
        try:
            for info, data, log_time, publish_time in entries:
                add(info.channel_id, log_time, data, publish_time, info.count)
                info.count += 1
                if t_first is None or log_time < t_first:
                    t_first = log_time
                if log_time > t_last:
                    t_last = log_time
        except OSError as exc:
            raise self._failed(exc) from None
        finally:
            self.t_first, self.t_last = t_first, t_last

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
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    os.replace(tmp, Path(path) / "metadata.yaml")
