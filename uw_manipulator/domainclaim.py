"""One ``uw-manipulator`` graph per ROS domain on this host (standard library only).

Two graphs on one ROS domain share ``/clock``, ``/joint_states`` and the command topic.  The
nodes notice that from DDS discovery and the newcomer refuses itself, but discovery shows
another graph's endpoints one by one: a second ``uw-manipulator run`` started beside a running
one could step before its plant saw the other plant, and its controller, answering the first
graph's states, put commands into the first graph's run.  So the command line claims each
domain it starts a graph on, with a file lock held while the graph runs, before any node
exists: a second ``run`` (or ``paper``) on a claimed domain stops at once with the holder's pid
and never joins the domain.  Graphs started otherwise (``ros2 run``, ``ros2 launch``, or on
another host) are still caught by the nodes' own checks.

The lock is a ``flock`` on ``<tmp>/uw_manipulator_graph_<domain>.lock``, shared by every user
of the host (DDS domains are), released by the kernel when the holder exits, however it ends.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path


class DomainBusy(RuntimeError):
    """Another graph of this host holds the domain."""

    def __init__(self, domain_id: int, holder: str):
        self.domain_id = domain_id
        self.holder = holder
        super().__init__(
            f"another uw-manipulator graph ({holder or 'a process of this host'}) runs on "
            f"ROS_DOMAIN_ID {domain_id}; give each graph its own domain (--domain-id N, or "
            "ROS_DOMAIN_ID)")


def current_domain(domain_id: int | None = None) -> int:
    """``domain_id``, or the one rcl would take from the environment (``ROS_DOMAIN_ID``, 0 when
    unset or empty)."""
    if domain_id is not None:
        return int(domain_id)
    return int(os.environ.get("ROS_DOMAIN_ID", "").strip() or 0)


def claim_path(domain_id: int) -> Path:
    return Path(tempfile.gettempdir()) / f"uw_manipulator_graph_{int(domain_id)}.lock"


def _open(path: Path) -> int | None:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return None                 # an unwritable temporary directory: no claim then
    with contextlib.suppress(OSError):
        os.fchmod(fd, 0o666)        # the first user's umask must not lock the others out
    return fd


@contextlib.contextmanager
def claimed(domains, what: str):
    """Hold every domain of ``domains`` for the block; :class:`DomainBusy` (before the block
    runs) if another process holds one.  ``what`` is written into the lock file (with our pid),
    for the message the next claimant shows."""
    fds = []
    try:
        for d in domains:
            fd = _open(claim_path(d))
            if fd is None:
                continue
            fds.append(fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = ""
                with contextlib.suppress(OSError):
                    holder = os.pread(fd, 512, 0).decode(errors="replace").strip()
                raise DomainBusy(int(d), holder) from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()}: {what}\n".encode(), 0)
        yield
    finally:
        for fd in fds:
            os.close(fd)            # closing releases the lock (with the last copy of the fd)
