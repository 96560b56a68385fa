"""launch_testing-style helpers: real node processes, own ROS domain, always cleaned up."""

from __future__ import annotations

import fcntl
import itertools
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from uw_manipulator.launcher import node_command  # noqa: F401  (tests start fresh nodes)

#: Test runs on one machine split ROS domains 1..100 into blocks; a run holds one block (an
#: flock, released when the process ends) and gives each test the next domain of it, so two
#: runs at the same time never share a domain (a pid-based offset did not guarantee that).
#: ``uw-manipulator`` as the tests start it: this interpreter and the installed package, as in
#: the test process itself (``-P``: ``-m`` from the checkout would import the checkout's copy).
CLI = (sys.executable, "-P", "-m", "uw_manipulator.cli")
DOMAIN_BLOCK = 25


def _reserve_block():
    folder = Path(tempfile.gettempdir()) / "uw_manipulator_test_domains"
    folder.mkdir(exist_ok=True)
    blocks = list(range(100 // DOMAIN_BLOCK))
    random.shuffle(blocks)
    for b in blocks:
        fh = open(folder / f"block{b}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return b, fh
        except BlockingIOError:
            fh.close()
    fh = open(folder / f"block{blocks[0]}.lock", "w")
    fcntl.flock(fh, fcntl.LOCK_EX)          # every block busy: wait for that run to end
    return blocks[0], fh


_BLOCK, _BLOCK_LOCK = _reserve_block()
_DOMAINS = itertools.cycle(range(1 + _BLOCK * DOMAIN_BLOCK, 1 + (_BLOCK + 1) * DOMAIN_BLOCK))


def _claimed_now(domain: int) -> bool:
    """Whether a ``uw-manipulator run``/``paper`` of this host holds ``domain`` at the moment
    (:mod:`uw_manipulator.domainclaim`): a user's paper on domains 0 and 1 beside a test run."""
    from uw_manipulator.domainclaim import claim_path
    from uw_manipulator.shm import held

    path = claim_path(domain)
    return path.exists() and held(path)


def next_domain() -> int:
    """A ROS domain that no other test run on this machine uses while this one runs, nor a
    graph of ``uw-manipulator`` started outside the tests, as far as it has claimed it."""
    for _ in range(DOMAIN_BLOCK):
        d = next(_DOMAINS)
        if not _claimed_now(d):
            return d
    return d


def use_own_domain() -> str:
    """Point this process's ``ROS_DOMAIN_ID`` at a domain of this run's own (a launch_testing
    test: its launch, the launch file's domain claim and the probes it makes in this process
    all read it); the domain, as text."""
    os.environ["ROS_DOMAIN_ID"] = str(next_domain())
    return os.environ["ROS_DOMAIN_ID"]


def next_domains(n: int) -> int:
    """The first of ``n`` consecutive domains of this run's block (``paper --jobs n``)."""
    first = next(_DOMAINS)
    while (first - 1) % DOMAIN_BLOCK > DOMAIN_BLOCK - n:     # would run past the block
        first = next(_DOMAINS)
    for _ in range(n - 1):
        next(_DOMAINS)
    return first


def wait_until(cond, timeout: float = 60.0, poll: float = 0.005) -> bool:
    """Poll ``cond()`` until it holds (True) or ``timeout`` s pass (False)."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() >= end:
            return False
        time.sleep(poll)
    return True


def catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` catches ``signum`` (/proc/PID/status SigCgt)."""
    line = [ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
            if ln.startswith("SigCgt:")][0]
    return bool(int(line.split()[1], 16) & (1 << (signum - 1)))


def graph_env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0",
               RCUTILS_LOGGING_BUFFERED_STREAM="0")
    # No warm server (a user's at the default socket) unless a test starts its own.
    env["UW_MANIPULATOR_SERVER"] = ""
    return env


class Proc:
    def __init__(self, popen: subprocess.Popen, log: Path):
        self.popen, self.log = popen, log

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for(self, pattern: str, timeout: float = 30.0) -> bool:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if rx.search(self.text()):
                return True
            if self.popen.poll() is not None:
                return bool(rx.search(self.text()))
            time.sleep(0.05)
        return False

    def wait(self, timeout: float = 60.0) -> int:
        return self.popen.wait(timeout)

    def signal(self, sig=signal.SIGINT) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)


_ZYGOTE = None


def zygote():
    """This test run's zygote (:mod:`uw_manipulator.nodes._zygote`): node processes forked from
    it start in a fraction of a second instead of importing and loading kernels each time."""
    global _ZYGOTE
    from uw_manipulator.launcher import Zygote

    if _ZYGOTE is None or _ZYGOTE.popen.poll() is not None:
        env = graph_env(0)
        env["OPENBLAS_NUM_THREADS"] = "1"
        _ZYGOTE = Zygote(Path(tempfile.mkdtemp(prefix="uw_test_zygote_")), env, None)
    return _ZYGOTE


def close_zygote() -> None:
    """No more requests: the zygote leaves once its children have."""
    if _ZYGOTE is not None and _ZYGOTE.popen.poll() is None:
        _ZYGOTE.close_requests()
        try:
            _ZYGOTE.popen.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(_ZYGOTE.popen.pid, signal.SIGKILL)
            _ZYGOTE.popen.wait()


_NODE_IDS = itertools.count()


class GraphHarness:
    """Starts node processes, each in its own process group; :meth:`cleanup` kills them all.

    A node started by name is forked from the run's zygote (the same entry point as ``python -m
    uw_manipulator.nodes._boot EXE``, in a process of its own); ``cmd=`` starts a command as a
    fresh process instead (the installed launchers, ``uw-manipulator node``, start-up itself).
    """

    def __init__(self, tmp: Path):
        self.tmp = Path(tmp)
        self.domain = next_domain()
        self.env = graph_env(self.domain)
        self.procs: list[Proc] = []
        self.probes: list[RosProbe] = []

    def node(self, exe: str, *ros_args: str, name: str | None = None, cmd=None) -> Proc:
        log = self.tmp / f"{name or exe}-{len(self.procs)}.log"
        if cmd is None:
            log.write_text("")
            env = {k: self.env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
            p = zygote().request(f"{exe}-{next(_NODE_IDS)}", exe,
                                 ["--ros-args", *ros_args] if ros_args else [], log, env=env,
                                 session=True)
        else:
            fh = open(log, "w")
            p = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, env=self.env, start_new_session=True)
            fh.close()
        proc = Proc(p, log)
        self.procs.append(proc)
        return proc

    def cli(self, *args: str, timeout: float = 300, cwd=None,
            env: dict | None = None) -> subprocess.CompletedProcess:
        """``uw-manipulator ARGS`` in its own session, killed with its group on timeout;
        ``env`` adds to the harness's environment."""
        p = subprocess.Popen([*CLI, *args],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env={**self.env, **(env or {})}, start_new_session=True, cwd=cwd)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            out, err = p.communicate()
        return subprocess.CompletedProcess(p.args, p.returncode, out, err)

    def probe(self, name: str = "probe") -> RosProbe:
        """A :class:`RosProbe` on this harness's domain, closed by :meth:`cleanup`."""
        p = RosProbe(self.domain, name)
        self.probes.append(p)
        return p

    def logs(self, tail: int = 40) -> str:
        """The last ``tail`` lines of every process's log, with its exit code (or "running")."""
        parts = []
        for proc in self.procs:
            code = proc.popen.poll()
            try:
                lines = proc.text().splitlines()[-tail:]
            except OSError as exc:          # a command whose output went elsewhere
                lines = [f"(no log: {exc.strerror})"]
            parts.append(f"--- {proc.log.name} ({'running' if code is None else f'exit {code}'})"
                         "\n" + "\n".join(lines))
        return "\n".join(parts)

    def cleanup(self) -> None:
        for p in self.probes:
            p.close()
        for proc in self.procs:
            if proc.popen.poll() is None and proc.popen.pid is not None:
                try:
                    os.killpg(proc.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.popen.wait()


class RosProbe:
    """An rclpy node of the test's own, in its own context on a graph's domain: waits for
    messages and latched flags (the events graph tests synchronise on), and publishes."""

    def __init__(self, domain: int, name: str = "probe"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from uw_manipulator.nodes._ddslock import creating_participant

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        with creating_participant(domain):
            self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list] = {}

    def subscribe(self, topic: str, msg_type, qos=None, latched: bool = False):
        """Keep every message of ``topic`` in :attr:`received` [topic]."""
        from uw_manipulator.nodes._common import DATA_QOS, LATCHED_QOS

        got = self.received.setdefault(topic, [])
        return self.node.create_subscription(msg_type, topic, got.append,
                                             qos or (LATCHED_QOS if latched else DATA_QOS))

    def spin_until(self, cond, timeout: float = 60.0) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() >= end:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def drain(self) -> None:
        """Take whatever has reached our subscriptions (their publishers may be gone)."""
        while True:
            before = sum(len(v) for v in self.received.values())
            self.executor.spin_once(timeout_sec=0.05)
            if sum(len(v) for v in self.received.values()) == before:
                return

    def wait_for_messages(self, topic: str, msg_type, count: int = 1,
                          timeout: float = 60.0, latched: bool = False) -> list:
        """Subscribe (once) to ``topic`` and wait until ``count`` messages have arrived."""
        if topic not in self.received:
            self.subscribe(topic, msg_type, latched=latched)
        ok = self.spin_until(lambda: len(self.received[topic]) >= count, timeout)
        assert ok, f"{len(self.received[topic])} of {count} messages on {topic} in {timeout} s"
        return self.received[topic]

    def wait_ready(self, topic: str, timeout: float = 60.0) -> None:
        """Wait for a node's latched ``~/ready`` flag (``/recorder/ready`` ...)."""
        from std_msgs.msg import Bool

        self.wait_for_messages(topic, Bool, 1, timeout, latched=True)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def rcl_parameters(path, node: str, names, namespace: str = "/") -> dict:
    """What rcl makes of the parameter file ``path`` for the node ``node`` in ``namespace``:
    ``name -> value`` for each of ``names`` (rclpy in this process, on its own context)."""
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context)
    try:
        probe = Node(node, namespace=namespace, context=context,
                     allow_undeclared_parameters=True,
                     automatically_declare_parameters_from_overrides=True)
        out = {name: probe.get_parameter(name).value for name in names
               if probe.has_parameter(name)}
        probe.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    return out
