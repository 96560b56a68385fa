"""One ``uw-manipulator`` graph per ROS domain on this host (standard library only).

Two graphs on one ROS domain share ``/clock``, ``/joint_states`` and the command topic.  The
nodes notice that from DDS discovery and the newcomer refuses itself, but discovery shows
another graph's endpoints one by one: a second ``uw-manipulator run`` started beside a running
one could step before its plant saw the other plant, and its controller, answering the first
graph's states, put commands into the first graph's run.  So the command line claims each
domain it starts a graph on, with a file lock held while the graph runs, before any node
exists: a second ``run`` (or ``paper``) on a claimed domain stops at once with the holder's pid
and never joins the domain.  The launch file claims its domain too, for as long as the launch
runs.  Graphs started otherwise (``ros2 run``, or on another host) are still caught by the
nodes' own checks.

The lock is a ``flock`` on ``/tmp/uw_manipulator_graph_<domain>.lock`` (a fixed directory, not
``$TMPDIR``: every user of the host shares the DDS domains), released by the kernel when the
command exits, however it ends (a ``run`` killed with SIGKILL frees it while its nodes, sent
SIGTERM, are still leaving).  A claim that cannot be taken (an unwritable directory) is
reported on stderr and the command goes on, as it did before claims.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import sys
import tempfile
import time
from pathlib import Path

#: Where the lock files are: /tmp where there is one (shared whatever ``$TMPDIR`` says).
LOCK_DIR = Path("/tmp") if os.path.isdir("/tmp") else Path(tempfile.gettempdir())


class DomainBusy(RuntimeError):
    """Another graph of this host holds the domain."""

    def __init__(self, domain_id: int, holder: str):
        self.domain_id = domain_id
        self.holder = holder
        super().__init__(
            f"another uw-manipulator graph ({holder or 'a process of this host'}) runs on "
            f"ROS_DOMAIN_ID {domain_id}; give each graph its own domain (--domain-id N, or "
            "ROS_DOMAIN_ID)")


#: The highest ROS domain id Fast DDS accepts on Linux (its port arithmetic).
MAX_DOMAIN_ID = 232
_ULONG = 2**64


def rcl_domain_id(text: str) -> int:
    """What rcl makes of ``ROS_DOMAIN_ID=text``: C's ``strtoul(text, &end, 0)``, so ``0x1f`` is
    hexadecimal and ``0226`` octal (150), trailing characters after a number are ignored, and
    ``-1`` (SIZE_MAX, rcl's "default") is domain 0; ValueError where rcl refuses it too.

    The command line must claim the domain its nodes will really join: ``int()`` read
    ``0226`` as 226 while the nodes joined 150, where another graph ran unclaimed."""
    t = text.lstrip(" \t\n\v\f\r")
    sign = 1
    if t and t[0] in "+-":
        sign, t = (-1 if t[0] == "-" else 1), t[1:]
    if t[:2].lower() == "0x" and t[2:3] and t[2] in "0123456789abcdefABCDEF":
        base, t = 16, t[2:]
    elif t[:1] == "0":
        base = 8
    else:
        base = 10
    digits = "0123456789abcdef"[:base]
    n = 0
    while t and t[0].lower() in digits:
        n, t = n * base + digits.index(t[0].lower()), t[1:]
    if n == 0 and t:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is not a domain id (an integer, as rcl reads "
                         "it)")
    if n >= _ULONG:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is out of range")
    n = n if sign > 0 else (_ULONG - n) % _ULONG
    return 0 if n == _ULONG - 1 else n          # SIZE_MAX: rcl's default domain


def current_domain(domain_id: int | None = None, env=None) -> int:
    """``domain_id``, or the one rcl takes from the environment ``env`` (default this
    process's; ``ROS_DOMAIN_ID``, 0 when unset or empty: :func:`rcl_domain_id`); ValueError
    outside 0 .. ``MAX_DOMAIN_ID``."""
    if domain_id is None:
        text = (os.environ if env is None else env).get("ROS_DOMAIN_ID", "")
        domain_id = rcl_domain_id(text) if text.strip() else 0
        where = f"ROS_DOMAIN_ID={text!r}"
    else:
        domain_id = int(domain_id)
        where = f"domain id {domain_id}"
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"{where} is outside 0 .. {MAX_DOMAIN_ID}, the domains Fast DDS can "
                         "use")
    return domain_id


def claim_path(domain_id: int) -> Path:
    return LOCK_DIR / f"uw_manipulator_graph_{int(domain_id)}.lock"


def _open(path: Path) -> int:
    """A descriptor on the lock file, created (mode 0666) if need be; OSError if neither.

    Opened without ``O_CREAT`` first: where ``fs.protected_regular`` is set (systemd's
    default), opening another user's file in a sticky directory with ``O_CREAT`` fails even
    when its mode allows it.  Read-only where it is not ours to write: a flock needs no more."""
    for flags in (os.O_RDWR, os.O_RDWR | os.O_CREAT | os.O_EXCL, os.O_RDONLY):
        try:
            fd = os.open(path, flags, 0o666)
        except FileExistsError:
            continue                # made by another claimant meanwhile: open it
        except FileNotFoundError:
            if flags & os.O_CREAT:
                raise
            continue
        except PermissionError:
            continue
        if flags & os.O_CREAT:
            with contextlib.suppress(OSError):
                os.fchmod(fd, 0o666)    # our umask must not lock the other users out
        return fd
    raise PermissionError(errno.EACCES, "cannot open", str(path))


def _lock_holders(fd: int) -> set[int]:
    """The pids the kernel names as holding a flock on ``fd``'s file (``/proc/locks``)."""
    st = os.fstat(fd)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    pids = set()
    with contextlib.suppress(OSError):
        with open("/proc/locks") as fh:
            for line in fh:
                f = line.split()
                if len(f) >= 6 and f[1] == "FLOCK" and f[5] == dev and f[4].isdigit():
                    pids.add(int(f[4]))
    return pids


def _holder(fd: int) -> str:
    """Who holds the claim: what the holder wrote (it writes just after it locks: read again
    briefly if empty), unless the kernel names another process.  A holder that could open the
    file only read-only (another user's, mode 0644) wrote nothing, and the text there is an
    earlier holder's, long gone."""
    text = ""
    for _ in range(5):
        with contextlib.suppress(OSError):
            text = os.pread(fd, 512, 0).decode(errors="replace").strip()
            if text:
                break
        time.sleep(0.01)
    holders = _lock_holders(fd)
    written = text.split(":", 1)[0].removeprefix("pid ").strip()
    if not holders or (written.isdigit() and int(written) in holders):
        return text
    pid = min(holders)
    with contextlib.suppress(OSError):
        args = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
        cmd = " ".join(os.path.basename(a) if k < 2 else a for k, a in enumerate(args) if a)
        return f"pid {pid}: {cmd[:160]}"
    return f"pid {pid}"


def hold(domains, what: str) -> list[int]:
    """Claim every domain of ``domains`` until the descriptors returned are closed or the
    process ends (the launch file holds its claim so); :class:`DomainBusy` if another process
    holds one, with none of them claimed.  ``what`` is written into the lock file (with our
    pid), for the message the next claimant shows."""
    fds = []
    try:
        for d in domains:
            path = claim_path(d)
            try:
                fd = _open(path)
            except OSError as exc:
                print(f"warning: ROS domain {d} not claimed ({path}: {exc.strerror}); another "
                      "graph started on it would not be refused at once", file=sys.stderr)
                continue
            fds.append(fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise DomainBusy(int(d), _holder(fd)) from None
            with contextlib.suppress(OSError):      # read-only: the lock holds all the same
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"pid {os.getpid()}: {what}\n".encode(), 0)
    except BaseException:
        release(fds)
        raise
    return fds


#: Domains this process holds for the rest of its life (:func:`hold_for_process`): fd by id.
_FOR_PROCESS: dict[int, int] = {}


def hold_for_process(domain_id: int, what: str) -> None:
    """Claim ``domain_id`` until this process ends (:func:`hold`); a second call for a domain
    this process holds so does nothing.  For the launch file: ``ros2 launch`` ends with its
    graph, and launch_testing runs one launch after another in one pytest process, each of
    which would otherwise find the domain held (by that process)."""
    if int(domain_id) not in _FOR_PROCESS:
        for fd in hold([domain_id], what):
            _FOR_PROCESS[int(domain_id)] = fd


def release(fds) -> None:
    """Give up the claims :func:`hold` returned."""
    for fd in fds:
        os.close(fd)            # closing releases the lock (with the last copy of the fd)


@contextlib.contextmanager
def claimed(domains, what: str):
    """Hold every domain of ``domains`` for the block (:func:`hold`); :class:`DomainBusy`
    before the block runs if another process holds one."""
    fds = hold(domains, what)
    try:
        yield
    finally:
        release(fds)
