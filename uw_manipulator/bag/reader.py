"""Reading rosbag2-layout MCAP bags, complete or truncated (no rclpy)."""

from __future__ import annotations

from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from uw_manipulator import names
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
        if topic == names.resolve(names.JOINT_STATES):
            joints = list(msg.name)
            idx = [joints.index(j) for j in names.JOINT_NAMES]
            states.append((stamp_ns(msg.header.stamp), [msg.position[i] for i in idx],
                           [msg.velocity[i] for i in idx],
                           [msg.effort[i] for i in idx] if len(msg.effort) else [np.nan] * 2))
        elif topic == names.resolve(names.REFERENCE):
            pt = msg.points[0]
            refs[stamp_ns(msg.header.stamp)] = (list(pt.positions), list(pt.velocities),
                                           list(pt.accelerations) or [0.0, 0.0])
        elif topic == names.resolve(names.COMMANDS):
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


def read_metadata(path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag's ``metadata.yaml``."""
    import yaml

    meta = Path(path) / "metadata.yaml"
    try:
        return yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError) as exc:
        raise BagError(f"cannot read {meta}: {exc}") from None
