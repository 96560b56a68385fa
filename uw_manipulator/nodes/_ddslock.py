"""One DDS participant created at a time per ROS domain on this machine (standard library only).

Participants created at the same moment (the node processes of a graph forked together, or
started by a test within milliseconds) sometimes failed to discover one another: a progress
monitor then never saw the plant of a run that otherwise went through.  With each creation
holding an exclusive lock (a file lock, released when the participant exists, or when the
process dies), they come up one after the other, a few milliseconds apart.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path


def lock_path(domain_id: int) -> Path:
    return Path(tempfile.gettempdir()) / f"uw_manipulator_dds_{os.getuid()}_{int(domain_id)}.lock"


@contextlib.contextmanager
def creating_participant(domain_id: int):
    """Hold the domain's lock while the block creates a DDS participant (an rclpy node that is
    the first of its context)."""
    try:
        fh = open(lock_path(domain_id), "a")
    except OSError:                     # an unwritable temporary directory: no lock then
        yield
        return
    with fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
