"""Which subscribers of a topic, and which nodes, live in processes that have gone.

A process killed without leaving (SIGKILL, a crash) keeps its DDS readers matched until its
participant's lease ends, 20 s, and a reliable writer waiting for every reader's
acknowledgement waits for it all that time.  Fast DDS makes each participant's GUID prefix from
its vendor id (``01 0f``), a host id (2 bytes) and the low 16 bits of its process id (2 bytes,
little-endian); rmw_fastrtps gives that GUID as an endpoint's gid.  A reliable reader whose gid
names this host and a process id no process here has is a dead one.

The same GUIDs name the processes of each node a node takes from: a predecessor in the stop
order whose every noted process has ended counts as gone soon after, whatever the graph view
still shows of it (a killed node's endpoints, or the name of one whose departure discovery lost:
both stay until the lease ends; :func:`._spin.unless_hollow`).

Conservative on purpose: a gid of another vendor, of another host, or a layout that this
process's own endpoints do not confirm names no dead process; a process whose pid shares the
low 16 bits and that runs Fast DDS too, or one we may not signal or look into, counts as
alive.  (A process in another pid namespace of this host, a container with the host's network,
would count as gone.)
"""

from __future__ import annotations

import errno
import functools
import os

from rclpy.qos import ReliabilityPolicy

#: The RTPS vendor id of eProsima (Fast DDS) at the start of a GUID prefix.
FASTDDS_VENDOR = b"\x01\x0f"
#: A node name rmw gives an endpoint whose node discovery has not named (yet).
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def endpoint_process(gid: bytes) -> tuple[bytes, int] | None:
    """``(host id, pid & 0xffff)`` of a Fast DDS endpoint gid; None for another vendor's."""
    gid = bytes(gid)
    if len(gid) < 12 or gid[:2] != FASTDDS_VENDOR:
        return None
    return gid[2:4], int.from_bytes(gid[4:6], "little")


@functools.cache
def _pid_max() -> int:
    try:
        with open("/proc/sys/kernel/pid_max") as fh:
            return int(fh.read())
    except (OSError, ValueError):
        return 1 << 22                  # Linux's largest


#: What a process running Fast DDS maps (2.x, Jazzy's: libfastrtps; 3.x: libfastdds; a wheel's
#: copy may carry a hash in its name).
FASTDDS_LIBS = (b"/libfastrtps", b"/libfastdds")
#: The processes seen to map Fast DDS: ``(pid, start time)`` (not the others: one looked at
#: before it loaded Fast DDS may load it later).
_runs_dds: set[tuple[int, bytes]] = set()


def _maps_dds(pid) -> bool | None:
    """Whether process ``pid`` ("self" too) maps Fast DDS; None if we may not look."""
    try:
        with open(f"/proc/{pid}/maps", "rb") as fh:
            maps = fh.read()
    except OSError:
        return None
    return any(lib in maps for lib in FASTDDS_LIBS)


@functools.cache
def _maps_tell() -> bool:
    """Whether a process's maps say if it runs Fast DDS: ours does (we are a participant) and
    they name it; a Fast DDS linked in statically or renamed leaves the check off."""
    return bool(_maps_dds("self"))


def _exists(pid: int) -> bool:
    """Whether process ``pid`` exists, is not a zombie and runs Fast DDS (one we may not
    signal or look into counts as such): another process with the same low pid bits, or one
    that took a dead participant's pid, is then no stand-in for it."""
    try:
        os.kill(pid, 0)
    except OSError as exc:
        return exc.errno == errno.EPERM
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        if fields[0] == b"Z":
            return False
        key = (pid, fields[19])                 # field 22, its start time
    except (OSError, IndexError):
        return True                     # not ours to read (hidepid): alive, to be safe
    if key in _runs_dds or not _maps_tell():
        return True
    dds = _maps_dds(pid)
    if dds is None or dds:
        _runs_dds.add(key)
        return True
    return False


def process_alive(pid_bits: int) -> bool:
    """Whether a process here that runs Fast DDS has a pid whose low 16 bits are ``pid_bits``
    (at most ``pid_max / 65536`` candidates: 64 on a default 64-bit kernel, one where pid_max
    is 32768)."""
    return any(_exists(pid) for pid in range(pid_bits or 0x10000, _pid_max() + 1, 0x10000))


def this_host(node, topics=None) -> bytes | None:
    """This host's id, read from ``node``'s own publisher on one of ``topics`` (default: any
    it has) whose gid carries this process's id where :func:`endpoint_process` expects it;
    None when none does."""
    me = (node.get_name(), node.get_namespace())
    pid_bits = os.getpid() & 0xFFFF
    for topic in topics if topics is not None else {p.topic_name for p in node.publishers}:
        for info in node.get_publishers_info_by_topic(topic):
            if (info.node_name, info.node_namespace) != me:
                continue
            proc = endpoint_process(info.endpoint_gid)
            if proc is not None and proc[1] == pid_bits:
                return proc[0]
    return None


def publisher_processes(node, topics) -> dict[tuple[str, str], set[int]]:
    """``(node name, namespace) -> {pid & 0xffff, ...}`` of the publishers of ``topics`` on
    this host that ``node``'s graph view shows now (a name may stand for several processes:
    a killed node and the one started again, two graphs)."""
    host = this_host(node)
    out: dict[tuple[str, str], set[int]] = {}
    if host is None:
        return out
    for topic in topics:
        for info in node.get_publishers_info_by_topic(topic):
            proc = endpoint_process(info.endpoint_gid)
            if proc is not None and proc[0] == host and info.node_name != UNKNOWN_NODE:
                out.setdefault((info.node_name, info.node_namespace), set()).add(proc[1])
    return out


def topics_with_gone_readers(node, topics) -> set[str]:
    """The ``topics`` (ones ``node`` publishes on) with a reliable subscriber whose process has
    gone (a best-effort one is never waited for)."""
    host = this_host(node)
    out = set()
    if host is None:
        return out
    for topic in topics:
        for info in node.get_subscriptions_info_by_topic(topic):
            if info.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            proc = endpoint_process(info.endpoint_gid)
            if proc is not None and proc[0] == host and not process_alive(proc[1]):
                out.add(topic)
                break
    return out
