"""Fast DDS shared-memory segments that no live process holds any more (no rclpy).

Every DDS participant of Fast DDS's shared-memory transport maps a segment
``/dev/shm/fastrtps_<16 hex digits>`` (about 0.5 MB here) and holds an ``flock`` on its
``..._el`` file while it lives.  A process that ends normally removes both; one that is killed
(``kill -9``, a timeout's SIGKILL, a crash) leaves them behind, and nothing else removes them:
after a day of graph tests here 1,900 files (about 0.5 GB of RAM in tmpfs) had piled up.  This
module finds and removes those, as ``fastdds shm clean`` does on a full ROS install.

Only segments are touched, never the ``fastrtps_port<N>`` files: a port's name is reused by the
next participant with the same domain and index, and deleting one while such a participant opens
it would split its readers from its writers.  A segment counts as abandoned when its lock can be
taken and both files are older than ``min_age`` (a participant creates the segment and then
locks it; the age keeps that moment out of reach).
"""

from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path

SHM_DIR = Path("/dev/shm")
_SEGMENT_LOCK = re.compile(r"^fastrtps_[0-9a-f]{16}_el$")


def held(lock: Path) -> bool:
    """Whether a live process holds the ``flock`` on ``lock`` (True when it cannot be read)."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)            # also releases the lock we may have taken
    return False


def abandoned_segments(directory: Path = SHM_DIR, min_age: float = 60.0,
                       since: float | None = None) -> list[Path]:
    """The files of every abandoned segment in ``directory``: segment and lock file pairs
    whose lock nobody holds and that are older than ``min_age`` (s); with ``since`` (a
    ``time.time()``), only those whose lock file was written at or after it (a test run
    removes what its own killed processes left, not what it found)."""
    directory = Path(directory)
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    cutoff = time.time() - min_age
    out = []
    for name in names:
        if not _SEGMENT_LOCK.match(name):
            continue
        lock = directory / name
        files = [p for p in (directory / name[:-3], lock) if p.exists()]
        try:
            if any(p.stat().st_mtime > cutoff for p in files):
                continue
            if since is not None and lock.stat().st_mtime < since:
                continue
        except OSError:
            continue
        if not held(lock):
            out.extend(files)
    return out


def remove_abandoned(directory: Path = SHM_DIR, min_age: float = 60.0,
                     dry_run: bool = False, since: float | None = None) -> tuple[int, int]:
    """Remove the abandoned segments' files (``since``: as :func:`abandoned_segments`);
    (files, bytes) removed (or found, ``dry_run``)."""
    n = size = 0
    for path in abandoned_segments(directory, min_age, since):
        try:
            nbytes = path.stat().st_size
            if not dry_run:
                path.unlink()
        except OSError:
            continue
        n += 1
        size += nbytes
    return n, size
