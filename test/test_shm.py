"""uw_manipulator.shm: abandoned Fast DDS segments are found, live and young ones are not."""

import fcntl
import os
import re
import signal
import time

from uw_manipulator import shm


def _pair(directory, name, age):
    seg, lock = directory / name, directory / f"{name}_el"
    seg.write_bytes(b"\0" * 100)
    lock.write_bytes(b"")
    then = time.time() - age
    for p in (seg, lock):
        os.utime(p, (then, then))
    return seg, lock


def test_only_old_unlocked_segments_are_abandoned(tmp_path):
    dead = _pair(tmp_path, "fastrtps_0123456789abcdef", 120)
    young = _pair(tmp_path, "fastrtps_1111111111111111", 1)
    live = _pair(tmp_path, "fastrtps_2222222222222222", 120)
    port = _pair(tmp_path, "fastrtps_port7413", 120)
    fd = os.open(live[1], os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)         # another open file: conflicts like another process
    try:
        assert sorted(shm.abandoned_segments(tmp_path, 60)) == sorted(dead)
        assert shm.remove_abandoned(tmp_path, 60, dry_run=True) == (2, 100)
        assert all(p.exists() for p in dead)
        assert shm.remove_abandoned(tmp_path, 60) == (2, 100)
    finally:
        os.close(fd)
    assert not any(p.exists() for p in dead)
    assert all(p.exists() for p in (*young, *live, *port))


def test_since_keeps_what_was_there_before(tmp_path):
    """A test run removes what its own killed processes left (``since`` its start)."""
    before = _pair(tmp_path, "fastrtps_3333333333333333", 120)
    after = _pair(tmp_path, "fastrtps_4444444444444444", 10)
    start = time.time() - 60
    assert sorted(shm.abandoned_segments(tmp_path, 5, since=start)) == sorted(after)
    assert shm.remove_abandoned(tmp_path, 5, since=start) == (2, 100)
    assert all(p.exists() for p in before) and not any(p.exists() for p in after)


def _segment_locks(pid):
    fds = f"/proc/{pid}/fd"
    out = set()
    for fd in os.listdir(fds):
        try:
            target = os.readlink(f"{fds}/{fd}")
        except OSError:
            continue
        path = os.path.split(target)
        if path[0] == str(shm.SHM_DIR) and shm._SEGMENT_LOCK.match(path[1]):
            out.add(target)
    return out


def test_a_killed_nodes_segment_is_abandoned_and_a_live_ones_is_not(graph):
    """With real Fast DDS participants: the lock a node holds while it lives is the one the
    module tests (flock), and a node killed with SIGKILL leaves its segment behind."""
    from graphutil import wait_until

    live = graph.node("trajectory")
    dead = graph.node("smc_controller")
    locks = {}
    def up(proc):
        # Its first log line: the node is built, and with it its participant and segment (a
        # kill in the middle of that once left a lock file without its segment yet).
        found = _segment_locks(proc.popen.pid)
        return bool(found) and proc.text().strip() != "" and all(
            os.path.exists(lock[:-3]) for lock in found)
    for proc in (live, dead):
        assert wait_until(lambda: up(proc), 60), proc.text()
        locks[proc] = _segment_locks(proc.popen.pid)
    os.kill(dead.popen.pid, signal.SIGKILL)
    assert dead.wait(30) == -signal.SIGKILL
    # Only our own nodes' files are probed: taking the lock of a segment another test's
    # participant is creating right now could fail its start (the age rule protects those).
    assert all(shm.held(lock) for lock in locks[live])
    assert not any(shm.held(lock) for lock in locks[dead])
    assert all(os.path.exists(lock[:-3]) for lock in locks[dead])   # left behind
    for lock in locks[dead]:
        for path in (lock, lock[:-3]):
            os.unlink(path)


def test_cli_dry_run_reports_a_count(capsys):
    from uw_manipulator import cli

    assert cli.main(["shm-clean", "--dry-run", "--min-age", "3600"]) == 0
    out = capsys.readouterr().out
    assert re.match(r"would remove \d+ files \([\d.]+ MiB\) of abandoned Fast DDS segments", out)
