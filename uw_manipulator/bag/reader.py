"""Reading rosbag2-layout MCAP bags, complete or truncated (no rclpy)."""

from __future__ import annotations

import struct
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from uw_manipulator.bag import BagError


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
    """(topic, type, offered_qos_profiles) of every channel, once each, from a complete or
    truncated file (a complete file's summary repeats the data section's channels)."""
    channels = {}
    with open(bag_file(path), "rb") as fh:
        schemas = {}
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel) and rec.id not in channels:
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""),
                                        rec.metadata.get("offered_qos_profiles", ""))
        except (McapError, EOFError, ValueError):
            pass  # truncated tail
    return list(channels.values())


def has_summary(path) -> bool:
    try:
        with open(bag_file(path), "rb") as fh:
            return make_reader(fh).get_summary() is not None
    except Exception:
        return False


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


#: MCAP opcodes, and the bytes of a Message record before its data (opcode, record length,
#: channel id, sequence, log time, publish time).
_CHUNK, _MESSAGE_INDEX, _MESSAGE = 0x06, 0x07, 0x05
_MESSAGE_HEAD = 1 + 8 + 2 + 4 + 8 + 8


def read_topics(path, topics) -> dict:
    """The serialized messages of some topics, in file order, without a Python object per
    message where the file has its index.

    Parameters
    ----------
    path : path
        A bag directory or its MCAP file (complete, or truncated: then read record by record).
    topics : iterable of str, or callable
        Topic names, or a predicate ``(topic, type) -> bool``.

    Returns
    -------
    dict
        ``{topic: (type, cdr.Messages)}`` for each selected topic the file has a channel for.
    """
    pick = topics if callable(topics) else (lambda t, _ty, s=frozenset(topics): t in s)
    with open(bag_file(path), "rb") as fh:
        try:
            summary = make_reader(fh).get_summary()
        except (McapError, EOFError, ValueError, struct.error):
            summary = None                              # truncated: no summary
        if summary is not None and summary.statistics is not None:
            fh.seek(0)
            got = _read_indexed(fh.read(), summary, pick)
            if got is not None:
                return got
    return _read_streamed(path, pick)


def _read_indexed(data: bytes, summary, pick):
    """:func:`read_topics` through the chunk and message indexes: chunks are decompressed whole
    and each message is located by its index entry; ``None`` where the indexes do not account
    for every message the statistics count (then the caller reads record by record)."""
    import numpy as np

    from uw_manipulator.bag.cdr import Messages

    types = {cid: summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else ""
             for cid, ch in summary.channels.items()}
    wanted = {cid for cid, ch in summary.channels.items() if pick(ch.topic, types[cid])}
    found = {cid: ([], []) for cid in wanted}           # record offsets, log times
    chunks, base = [], 0
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        ids = [cid for cid in wanted if cid in ci.message_index_offsets]
        if ci.message_index_offsets and not ids:
            continue                                    # nothing wanted in this chunk
        records = _chunk_records(data, ci.chunk_start_offset)
        if records is None:
            return None
        if not ci.message_index_offsets:                # a chunk written without its index
            located = _scan_chunk(records, wanted)
        else:
            located = {cid: _index_entries(data, ci.message_index_offsets[cid]) for cid in ids}
        for cid, (offsets, times) in located.items():
            found[cid][0].append(offsets + base)
            found[cid][1].append(times)
        chunks.append(records)
        base += len(records)
    buf = np.frombuffer(b"".join(chunks), np.uint8)
    counts = summary.statistics.channel_message_counts
    per_topic: dict[str, list] = {}
    for cid, (offs, times) in found.items():
        off = np.concatenate(offs) if offs else np.zeros(0, np.int64)
        lt = np.concatenate(times) if times else np.zeros(0, np.int64)
        if len(off) != counts.get(cid, 0):
            return None
        if len(off) and (np.any(off + _MESSAGE_HEAD > len(buf)) or np.any(buf[off] != _MESSAGE)):
            return None
        length = _u64(buf, off + 1)                     # record length after opcode and length
        per_topic.setdefault(summary.channels[cid].topic, []).append(
            (types[cid], off + _MESSAGE_HEAD, length - (_MESSAGE_HEAD - 9), lt))
    out = {}
    for topic, parts in per_topic.items():
        start = np.concatenate([p[1] for p in parts])
        order = np.argsort(start, kind="stable")        # file order (several channels of a topic)
        size = np.concatenate([p[2] for p in parts])[order]
        lt = np.concatenate([p[3] for p in parts])[order]
        out[topic] = (parts[0][0], Messages(buf, start[order], size, lt))
    return out


def _u64(buf, at):
    """Little-endian uint64 at each offset ``at`` of a uint8 array, as int64."""
    import numpy as np
    from numpy.lib.stride_tricks import sliding_window_view

    if not len(at):
        return np.zeros(0, np.int64)
    return np.ascontiguousarray(sliding_window_view(buf, 8)[at]).view("<u8")[:, 0].astype(
        np.int64)


def _chunk_records(data: bytes, at: int):
    """The decompressed records of the Chunk record at file offset ``at`` (``None``: not a chunk,
    or a compression this reader lacks)."""
    if data[at] != _CHUNK:
        return None
    # start and end time, uncompressed size and CRC, then the compression's name
    uncompressed, _crc, n = struct.unpack_from("<QII", data, at + 25)
    compression = bytes(data[at + 41:at + 41 + n]).decode()
    size = struct.unpack_from("<Q", data, at + 41 + n)[0]
    raw = memoryview(data)[at + 49 + n:at + 49 + n + size]
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(raw, uncompressed)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(raw)
    return bytes(raw) if compression == "" else None


def _index_entries(data: bytes, at: int):
    """(record offsets, log times) of the MessageIndex record at file offset ``at``."""
    import numpy as np

    if data[at] != _MESSAGE_INDEX:
        raise BagError(f"no message index at offset {at}")
    n = struct.unpack_from("<I", data, at + 11)[0] // 16
    pairs = np.frombuffer(data, "<u8", 2 * n, at + 15).reshape(n, 2).astype(np.int64)
    return pairs[:, 1], pairs[:, 0]


def _scan_chunk(records: bytes, wanted):
    """(record offsets, log times) per wanted channel, by walking the chunk's records."""
    import numpy as np

    found: dict[int, tuple[list, list]] = {}
    pos, end = 0, len(records)
    while pos + 9 <= end:
        op, length = struct.unpack_from("<BQ", records, pos)
        if op == _MESSAGE:
            cid, _, log_time = struct.unpack_from("<HIQ", records, pos + 9)
            if cid in wanted:
                found.setdefault(cid, ([], []))[0].append(pos)
                found[cid][1].append(log_time)
        pos += 9 + length
    return {cid: (np.array(o, np.int64), np.array(t, np.int64)) for cid, (o, t) in found.items()}


def _read_streamed(path, pick) -> dict:
    """:func:`read_topics` record by record (a truncated file, or one without an index)."""
    from uw_manipulator.bag.cdr import Messages

    got: dict[str, tuple[str, list, list]] = {}
    for ch, schema, rec in _stream(path):
        entry = got.get(ch.topic)
        if entry is None:
            if not pick(ch.topic, schema.name):
                continue
            entry = got[ch.topic] = (schema.name, [], [])
        entry[1].append(rec.data)
        entry[2].append(rec.log_time)
    return {t: (ty, Messages.from_list(d, lt)) for t, (ty, d, lt) in got.items()}


def run_topics(topics: dict, namespace: str | None = None) -> dict:
    """The topics of one run among a bag's ``{topic: type}``: ``states``, ``reference``,
    ``commands`` and ``internals`` (``None`` where absent).

    The run is the one of ``namespace``; by default the only one with a
    sensor_msgs/JointState topic ``<ns>/joint_states``, or the root namespace's where several
    are.  Internals are a Float64MultiArray ``<ns>/<node>/internals``, a controller's of
    :data:`~uw_manipulator.names.CONTROLLERS` first.
    """
    from uw_manipulator import names as N

    suffix = "/" + N.JOINT_STATES
    states = sorted(t for t, ty in topics.items() if ty == N.JOINT_STATE_TYPE
                    and t.endswith(suffix))
    if namespace is not None:
        want = N.resolve(N.JOINT_STATES, namespace)
        states = [t for t in states if t == want]
    elif len(states) > 1:
        root = N.resolve(N.JOINT_STATES)
        if root not in states:
            raise BagError(f"several runs in one bag ({', '.join(states)}): pick a namespace")
        states = [root]
    if not states:
        return {}
    ns = states[0][:-len(suffix)] or "/"

    def typed(name, ty):
        t = N.resolve(name, ns)
        return t if topics.get(t) == ty else None

    prefix = N.resolve("", ns).rstrip("/") + "/"
    internals = [t for t, ty in topics.items() if ty == N.ARRAY_TYPE
                 and t.startswith(prefix) and t.endswith("/internals")
                 and t[len(prefix):].count("/") == 1]
    known = {N.resolve(N.INTERNALS, ns, node) for node in N.CONTROLLERS.values()}
    internals.sort(key=lambda t: (t not in known, t))
    return {"states": states[0], "reference": typed(N.REFERENCE, N.TRAJECTORY_TYPE),
            "commands": typed(N.COMMANDS, N.ARRAY_TYPE), "internals": internals}


def read_run(path, namespace: str | None = None):
    """A recorded run as a :class:`~uw_manipulator.simulator.SimResult`.

    One row per joint-state message (``<ns>/joint_states``, see :func:`run_topics`), in file
    order: θ (rad), θ̇ (rad/s) of ``joint1, joint2`` picked by name; the reference of the same
    stamp (the last one recorded for it; NaN where none, or where its first point does not
    hold two positions, two velocities and two or no accelerations, as controllers reject
    such references; no accelerations count as 0); τ_k (N·m) is the effort of the next state
    (the torque applied over that step) and, for the last row, the last command; controller
    internals (``<ns>/<controller>/internals``) when one message per state was recorded.
    Decoded with :mod:`uw_manipulator.bag.cdr` from the raw bytes of these topics only.
    """
    import numpy as np

    from uw_manipulator.bag import cdr
    from uw_manipulator.controllers import INTERNAL_NAMES
    from uw_manipulator.simulator import SimResult, ns_to_s

    from uw_manipulator import names as N

    got = read_topics(path, lambda _t, ty: ty in (N.JOINT_STATE_TYPE, N.TRAJECTORY_TYPE,
                                                    N.ARRAY_TYPE))
    chosen = run_topics({t: ty for t, (ty, _) in got.items()}, namespace)
    if not chosen or not len(got[chosen["states"]][1]):
        raise BagError(f"{path}: no joint states (sensor_msgs/JointState <ns>/joint_states)")

    js = cdr.joint_states(got[chosen["states"]][1])
    n = len(js.stamp)
    qd, dqd, ddqd = (np.full((n, 2), np.nan) for _ in range(3))
    if chosen["reference"] in got:
        refs = cdr.references(got[chosen["reference"]][1])
        c = refs.counts
        ok = (c[:, 0] == 2) & (c[:, 1] == 2) & ((c[:, 2] == 2) | (c[:, 2] == 0))
        acc = np.where((c[:, 2] == 0)[:, None], 0.0, refs.accelerations)
        stamp, vals = refs.stamp[ok], np.hstack([refs.positions, refs.velocities, acc])[ok]
        # The last reference recorded for a stamp wins: sort stably, keep each run's last.
        order = np.argsort(stamp, kind="stable")
        stamp, vals = stamp[order], vals[order]
        last = np.append(stamp[1:] != stamp[:-1], True) if len(stamp) else stamp.astype(bool)
        stamp, vals = stamp[last], vals[last]
        at = np.minimum(np.searchsorted(stamp, js.stamp), max(len(stamp) - 1, 0))
        hit = (stamp[at] == js.stamp) if len(stamp) else np.zeros(n, bool)
        qd[hit], dqd[hit], ddqd[hit] = vals[at[hit], 0:2], vals[at[hit], 2:4], vals[at[hit], 4:6]
    cmds = cdr.multiarrays(got[chosen["commands"]][1]) if chosen["commands"] in got else None
    last_cmd = np.full(2, np.nan)
    if cmds is not None and len(cmds.length) and cmds.length[-1] == 2:
        last_cmd = cmds.row(len(cmds.length) - 1)
    tau = np.vstack([js.effort[1:], last_cmd[None, :]])
    ints, controller = {}, ""
    for topic in chosen["internals"]:
        arr = cdr.multiarrays(got[topic][1]) if topic in got else None
        if arr is not None and len(arr.length) == n and np.all(arr.length == 2 * len(
                INTERNAL_NAMES)):
            ints = {name: arr.data[:, 2 * i:2 * i + 2] for i, name in enumerate(INTERNAL_NAMES)}
            controller = topic.rsplit("/", 2)[-2]
            break
    if not controller and chosen["internals"]:
        controller = chosen["internals"][0].rsplit("/", 2)[-2]
    meta = {"source": str(path), "controller": controller.replace("_controller", ""),
            "commands": 0 if cmds is None else len(cmds.length)}
    return SimResult(t=ns_to_s(js.stamp), q=js.position, dq=js.velocity, qd=qd, dqd=dqd,
                     ddqd=ddqd, tau=tau, internals=ints, meta=meta)


def read_metadata(path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag's ``metadata.yaml``."""
    import yaml

    meta = Path(path) / "metadata.yaml"
    try:
        return yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError) as exc:
        raise BagError(f"cannot read {meta}: {exc}") from None
