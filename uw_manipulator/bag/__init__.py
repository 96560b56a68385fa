"""rosbag2-layout MCAP bags: writing, reading, repairing (no rclpy here).

A bag is a directory ``<name>/`` with ``metadata.yaml`` (rosbag2 version 9, Jazzy) and
``<name>_0.mcap`` (profile ``ros2``, ``ros2msg`` schemas with full concatenated definitions,
``cdr`` messages, channel metadata ``offered_qos_profiles`` equal to metadata.yaml's).

Each concern has its module: :mod:`~uw_manipulator.bag.schema` (message definitions, QoS
strings), :mod:`~uw_manipulator.bag.writer`, :mod:`~uw_manipulator.bag.reader` (with
:mod:`~uw_manipulator.bag.cdr`, vectorised CDR decoding),
:mod:`~uw_manipulator.bag.repair` and :mod:`~uw_manipulator.bag.logtime` (the recorder's timing
rules).  The names below are loaded on first use, so a process that only writes bags does not
import the reader's dependencies, and the other way round.
"""

from uw_manipulator import _lazy


class BagError(Exception):
    """A bag cannot be written or read; the message says why."""


_EXPORTS = {
    "message_definition": "schema", "qos_yaml": "schema", "msg_search_dirs": "schema",
    "BagWriter": "writer", "TopicInfo": "writer", "write_metadata": "writer",
    "COMPRESSION": "writer",
    "bag_file": "reader", "iter_messages": "reader", "channel_info": "reader",
    "has_summary": "reader", "decode_messages": "reader", "read_run": "reader",
    "read_metadata": "reader", "read_topics": "reader", "run_topics": "reader",
    "repair": "repair",
    "LogClock": "logtime", "cdr_stamp_ns": "logtime",
}

__all__ = ["BagError", *_EXPORTS]


__getattr__, __dir__ = _lazy.exports(__name__, _EXPORTS, globals())
