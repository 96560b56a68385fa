"""Start a graph of node processes, watch it, end it (no rclpy, numba or matplotlib here).

All nodes of a graph share one new process group, so the whole graph can be signalled at once
and nothing outside it is touched.  Each node's output goes to ``<run_dir>/<name>.log``.

Every node is started at once; the plant holds the first step until the others have raised
their ready flags (the lockstep handshake), and a run that reaches the plant's ``duration``
ends by itself: the plant announces it on ``plant/finished`` and every node exits 0.  What the
launcher learns of a run comes from exit codes, and (for progress) from the plant's ``~/stats``
through a monitor the caller may pass in.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from uw_manipulator import graphspec, names, paths, serverlink
from uw_manipulator.nodes._zygote import unblocked_child
from uw_manipulator.stopsignals import signals_held

#: How long the other nodes of a finished run get to exit by themselves (s): they leave once
#: their last messages are acknowledged, the recorder once it has written them.
FINISH_GRACE_S = 20.0
#: After a failure or Ctrl-C: how long the nodes get after SIGINT before SIGKILL (s).
STOP_TIMEOUT_S = 15.0
#: After a node failed: how long each node stopped gets before a SIGTERM tells it not to wait
#: for acknowledgements (s).  A crashed node's readers stay matched until their lease ends
#: (20 s), and every node that published to it would wait its full ACK_TIMEOUT_S for them.
INSIST_AFTER_S = 1.0
POLL_S = 0.02
RUN_DIR_ENV = "UW_GRAPH_RUN_DIR"
#: In a run directory: the processes of a graph forked by a warm server (pid, start time).
PIDS_FILE = "processes"


def graph_processes(run_dir) -> list[int]:
    """Live processes of the graph run in ``run_dir``: the launcher names it in every node's
    environment (``UW_GRAPH_RUN_DIR``), so tools and tests find what a run left behind."""
    tag = f"{RUN_DIR_ENV}={os.path.realpath(run_dir)}".encode()
    out = []
    try:
        with open(Path(run_dir) / PIDS_FILE) as fh:
            lines = fh.read().splitlines()
    except OSError:
        lines = []
    for line in lines:
        fields = line.split()
        if len(fields) == 2 and fields[0].isdigit():    # no start time: gone when noted
            pid = int(fields[0])
            if _start_time(pid) == fields[1] and not _zombie(pid):
                out.append(pid)
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/environ", "rb") as fh:
                if tag not in fh.read().split(b"\0"):
                    continue
            if _zombie(int(d)):
                continue                    # exited, not yet reaped
        except OSError:
            continue
        if int(d) not in out:
            out.append(int(d))
    return out


def _stat_fields(pid: int) -> list[str]:
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()


def _zombie(pid: int) -> bool:
    try:
        return _stat_fields(pid)[0] == "Z"
    except OSError:
        return True


def _start_time(pid: int) -> str:
    """The start time of process ``pid`` (clock ticks since boot; tells a pid reused later
    from the process noted), "" when it is gone."""
    try:
        return _stat_fields(pid)[19]
    except (OSError, IndexError):
        return ""


#: Interpreter flags of the node and zygote processes: unbuffered, and ``-P`` so that ``-m``
#: does not put the working directory first on sys.path (started from a checkout of this
#: repository, the nodes would otherwise run its source tree instead of the installed package
#: that the command itself runs).
CHILD_FLAGS = ("-u", "-P", "-m")


def node_command(exe: str, ros_args=()) -> list[str]:
    """The command line that runs node ``exe`` with this interpreter (through
    :mod:`uw_manipulator.nodes._boot`, so a stop during its start-up is a clean exit too)."""
    cmd = [sys.executable, *CHILD_FLAGS, "uw_manipulator.nodes._boot", exe]
    if ros_args:
        cmd += ["--ros-args", *ros_args]
    return cmd


def node_env(domain_id: int | None = None, base=None) -> dict:
    env = dict(os.environ if base is None else base)
    env.update(PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0",
               RCUTILS_LOGGING_BUFFERED_STREAM="0")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


@dataclass
class NodeProcess:
    name: str
    popen: subprocess.Popen
    log: Path
    #: Wall time (monotonic s) at which the process was seen to have exited.
    ended: float | None = None

    def tail(self, lines: int = 8) -> str:
        """The last lines of the node's log, errors first (shown to the user on failure)."""
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        errs = [ln for ln in text if "error" in ln.lower() or "Traceback" in ln]
        return "\n".join((errs or text)[-lines:])

    def poll(self) -> int | None:
        rc = self.popen.poll()
        if rc is not None and self.ended is None:
            self.ended = time.monotonic()
        return rc


class ForkedProcess:
    """A node process forked by the graph's zygote (:mod:`uw_manipulator.nodes._zygote`), with
    the part of :class:`subprocess.Popen`'s interface the launcher uses; its pid and exit code
    come from the zygote's reports."""

    def __init__(self, zygote: "Zygote", name: str):
        self.zygote, self.name = zygote, name
        self._pid: int | None = None
        self.returncode: int | None = None

    @property
    def pid(self) -> int | None:
        """The process id, once the zygote has forked it (waits for that, at most a minute)."""
        end = time.monotonic() + 60.0
        while self._pid is None and self.returncode is None and time.monotonic() < end:
            self.zygote.pump(POLL_S)
        return self._pid

    def poll(self) -> int | None:
        self.zygote.pump()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(self.name, timeout)
            self.zygote.pump(POLL_S)
        return self.returncode

    def send_signal(self, sig) -> None:
        if self.returncode is not None:
            return
        if self._pid is None:            # not forked yet: the zygote takes it with it
            self.zygote.taken_down = True
            self.zygote.popen.send_signal(signal.SIGTERM)
            return
        try:
            os.kill(self._pid, sig)
        except ProcessLookupError:
            pass


class _HandlerProcess:
    """A warm server's graph handler (:mod:`uw_manipulator.nodes._server`), with the part of
    :class:`subprocess.Popen`'s interface :class:`Zygote` uses: it is not our child, so it has
    ended when its connection has (it closes it as it leaves), which ``pump`` (the Zygote's
    reading of the connection) finds out."""

    def __init__(self, pid: int, pump):
        self.pid, self._pump = pid, pump
        self.returncode: int | None = None

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired("graph handler", timeout)
            self._pump(POLL_S)
        return self.returncode

    def send_signal(self, sig) -> None:
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:
            pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """One warm process that forks the graph's node processes (see
    :mod:`uw_manipulator.nodes._zygote`): the imports and kernel loading of every node are paid
    once per graph instead of once per node.

    With ``server`` (a socket path), a warm server's graph handler takes that part
    (:mod:`uw_manipulator.nodes._server`) and nothing is imported here at all; when the server
    cannot be used (:attr:`note` says why), the graph gets a zygote of its own as without one,
    started at once or, with ``spawn=False``, by :meth:`spawn`.
    """

    def __init__(self, run_dir: Path, env: dict, pgid: int | None, server: str | None = None,
                 spawn: bool = True):
        self.log = run_dir / "zygote.log"
        self.children: dict[str, ForkedProcess] = {}
        self._buf = b""
        self.error = ""
        self.note = ""
        #: We ended it to stop nodes it had not forked yet: those never ran, and that is no
        #: failure.
        self.taken_down = False
        self._env = env
        self._pgid = pgid
        self._sock = None
        self._closed = False
        #: The zygote (or the server's graph handler); None until :meth:`spawn`.
        self.popen = None
        self._pids = run_dir / PIDS_FILE
        if server is not None and pgid is None:
            sock, reply, self.note = serverlink.connect(server, "graph")
            if sock is not None:
                self._sock = sock
                sock.setblocking(False)
                self._buf = reply["_rest"]
                self.popen = _HandlerProcess(int(reply["pgid"]), self.pump)
                self.log.write_text(f"graph handler {reply['pgid']} of the server at "
                                    f"{server}\n")
                self._record_pid(self.popen.pid)
                return
        if spawn:
            self.spawn()

    def spawn(self) -> None:
        """Start the zygote process (nothing to do with a server's graph handler).

        Call it with SIGINT and SIGTERM blocked (:func:`signals_held`) where a Ctrl-C must not
        lose the process: one that lands inside :class:`subprocess.Popen` or before
        :attr:`popen` is set leaves a zygote nobody reaps.  The child unblocks them."""
        if self.popen is not None:
            return
        with open(self.log, "w") as log:
            kw = {"process_group": 0 if self._pgid is None else self._pgid}
            self.popen = subprocess.Popen([sys.executable, *CHILD_FLAGS,
                                           "uw_manipulator.nodes._zygote"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=log, env=self._env,
                                          preexec_fn=unblocked_child, **kw)
        os.set_blocking(self.popen.stdout.fileno(), False)

    def _record_pid(self, pid: int) -> None:
        """Note a process of the graph in the run directory (:func:`graph_processes` finds
        it there: a process forked by a server does not carry our environment in
        ``/proc/PID/environ``)."""
        try:
            with open(self._pids, "a") as fh:
                fh.write(f"{pid} {_start_time(pid)}\n")
        except OSError:
            pass

    def _send(self, data: bytes) -> None:
        if self._sock is not None:
            # Bounded: requests are sent with the stop signals held (a hung server's handler
            # would otherwise leave a command that only SIGKILL ends).
            self._sock.settimeout(serverlink.TIMEOUT_S)
            try:
                self._sock.sendall(data)
            finally:
                self._sock.setblocking(False)
        else:
            self.popen.stdin.write(data)
            self.popen.stdin.flush()

    def request(self, name: str, exe: str, argv, log: Path, env: dict | None = None,
                session: bool = False) -> ForkedProcess:
        """Ask for node ``exe`` as process ``name`` (unique); ``env``: variables set in the
        child; ``session``: in a process group of its own."""
        proc = self.children[name] = ForkedProcess(self, name)
        req = {"name": name, "exe": exe, "argv": list(argv), "log": str(log),
               "env": env or {}, "session": session}
        if self._sock is not None:
            # The server's processes started elsewhere: ours is the environment and the
            # directory a node of this command runs in.
            req.update(environ=dict(self._env), cwd=os.getcwd())
        self._send((json.dumps(req) + "\n").encode())
        return proc

    def close_requests(self) -> None:
        """No more nodes: the zygote leaves once those it forked have (once only)."""
        if self._closed or self.popen is None:
            return
        self._closed = True
        try:
            if self._sock is not None:
                self._send(b'{"done": true}\n')   # the connection stays: closing it ends the nodes
            else:
                self.popen.stdin.close()
        except OSError:
            pass                                    # it has left already

    def _read(self) -> bytes | None:
        if self._sock is not None:
            try:
                chunk = self._sock.recv(65536)
            except BlockingIOError:
                return None
            except OSError:
                chunk = b""
            if not chunk:
                self.popen.returncode = 0       # the handler has left
            return chunk
        try:
            return self.popen.stdout.read()
        except (OSError, ValueError):
            return None

    def pump(self, wait: float = 0.0) -> None:
        """Take the zygote's reports that have arrived (waiting up to ``wait`` s for one)."""
        if wait > 0 and self.popen.poll() is None:
            select.select([self._sock if self._sock is not None else self.popen.stdout], [],
                          [], wait)
        chunk = self._read()
        if chunk:
            self._buf += chunk
        *lines, self._buf = self._buf.split(b"\n")
        for line in lines:
            if not line.strip():
                continue
            event = json.loads(line)
            if "started" in event:
                self.children[event["started"]]._pid = event["pid"]
                if self._sock is not None:
                    self._record_pid(event["pid"])
            elif "exited" in event:
                self.children[event["exited"]].returncode = event["code"]
            elif "error" in event:
                self.error = event["error"]
        if self.popen.poll() is not None and not chunk and not self._buf:
            # The zygote is gone: a node it never reported on did not run.
            for child in self.children.values():
                if child.returncode is None:
                    if child._pid is not None:
                        child.returncode = -signal.SIGKILL
                    else:           # never ran: a failure unless we took the zygote down
                        child.returncode = 0 if self.taken_down else 1

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()


@dataclass
class Graph:
    """Node processes in one process group (started one by one, or forked by a zygote)."""

    run_dir: Path
    env: dict
    procs: list[NodeProcess] = field(default_factory=list)
    pgid: int | None = None
    zygote: Zygote | None = None

    def start_forked(self, nodes) -> list[NodeProcess]:
        """Start the nodes ``[(name, exe, ros_args)]`` as children of one zygote."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.zygote = Zygote(self.run_dir, self.env, self.pgid,
                             server=paths.server_socket(self.env), spawn=False)
        if self.zygote.note and not serverlink.quiet_refusal(self.env, self.zygote.note):
            print(f"uw-manipulator: {self.zygote.note}; the nodes start without it",
                  file=sys.stderr, flush=True)
        out = []
        # Held until the zygote and every node asked of it are known to stop() and
        # reap_zygote(): a Ctrl-C inside would leave a process nobody ends (a few ms).
        with signals_held():
            self.zygote.spawn()
            if self.pgid is None:
                self.pgid = self.zygote.popen.pid
            for name, exe, ros_args in nodes:
                log = self.run_dir / f"{name}.log"
                log.write_text("")
                argv = ["--ros-args", *ros_args] if ros_args else []
                proc = NodeProcess(name, self.zygote.request(name, exe, argv, log), log)
                self.procs.append(proc)
                out.append(proc)
            self.zygote.close_requests()
        return out

    def start(self, name: str, exe: str, ros_args=()) -> NodeProcess:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log = self.run_dir / f"{name}.log"
        # Held until the process is in self.procs, which stop() and codes() go by.
        with open(log, "w") as fh, signals_held():
            kw = {"process_group": 0 if self.pgid is None else self.pgid}
            p = subprocess.Popen(node_command(exe, ros_args), stdout=fh,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=self.env, preexec_fn=unblocked_child, **kw)
            if self.pgid is None:
                self.pgid = p.pid
            proc = NodeProcess(name, p, log)
            self.procs.append(proc)
        return proc

    def running(self) -> list[NodeProcess]:
        return [p for p in self.procs if p.poll() is None]

    def failed(self) -> NodeProcess | None:
        for p in self.procs:
            rc = p.poll()
            if rc is not None and rc != 0:
                return p
        return None

    def signal(self, sig=signal.SIGINT) -> None:
        if self.pgid is not None and self.running():
            try:
                os.killpg(self.pgid, sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float, tick=None) -> bool:
        """Wait until every process has exited (``tick(dt)`` is called meanwhile, else the
        launcher sleeps ``dt``); whether they all did within ``timeout``."""
        end = time.monotonic() + timeout
        while self.running():
            if time.monotonic() >= end:
                return False
            (tick or time.sleep)(POLL_S)
        return True

    def stop(self, timeout: float = STOP_TIMEOUT_S,
             insist_after: float | None = None) -> dict[str, int]:
        """SIGINT to one node at a time, in :data:`uw_manipulator.names.STOP_ORDER` (plant
        first, recorder last, so it keeps receiving while the others wait for its
        acknowledgements), each once the one before has exited; with ``insist_after``, a
        SIGTERM to a node still there after that long (it then stops waiting for
        acknowledgements); SIGKILL to what is left after ``timeout`` in all, or at once on a
        second Ctrl-C; exit codes.

        One at a time because a node stopped while a peer's departure is being processed can
        spin in ``destroy_node`` (eProsima/Fast-DDS#6513, see
        :func:`uw_manipulator.nodes._spin.wait_until_gone`)."""
        end = time.monotonic() + timeout
        order = sorted(self.procs, key=lambda p: (names.stop_rank(p.name) is None,
                                                  names.stop_rank(p.name) or 0))
        try:
            for p in order:
                if p.poll() is not None:
                    continue
                try:
                    p.popen.send_signal(signal.SIGINT)
                    if insist_after is not None:
                        try:
                            p.popen.wait(min(insist_after, max(0.1, end - time.monotonic())))
                        except subprocess.TimeoutExpired:
                            p.popen.send_signal(signal.SIGTERM)
                    p.popen.wait(max(0.1, end - time.monotonic()))
                except ProcessLookupError:
                    continue
                except subprocess.TimeoutExpired:
                    break
        except KeyboardInterrupt:
            pass  # asked again: stop waiting, kill below
        if self.running():
            self.signal(signal.SIGKILL)
            for p in self.procs:
                p.popen.wait()
                p.poll()
        self.reap_zygote()
        return self.codes()

    def reap_zygote(self, timeout: float = 5.0) -> None:
        """The zygote leaves once its children have and it has no more requests (a run
        interrupted before it sent them all never told it so): wait for it, kill it after
        ``timeout``."""
        if self.zygote is None or self.zygote.popen is None:
            return
        self.zygote.close_requests()
        try:
            self.zygote.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.zygote.popen.kill()
            self.zygote.popen.wait()
        self.zygote.close()

    def codes(self) -> dict[str, int | None]:
        return {p.name: p.poll() for p in self.procs}


@dataclass
class RunOutcome:
    code: int
    codes: dict
    message: str
    run_dir: Path
    bag: Path | None
    wall: float
    #: Wall time from the start of the run until the plant had exited, and until every node had
    #: (s); ``None`` when that did not happen by itself.
    plant_done: float | None = None
    all_done: float | None = None


class _GraphError(Exception):
    def __init__(self, proc: NodeProcess, message: str):
        super().__init__(message)
        self.proc = proc


def run_graph(controller: str, params: list[str], run_dir: Path, mode: str | None = None,
              duration: float | None = None, bag: Path | None = None,
              domain_id: int | None = None, monitor=None, namespace: str = "/",
              plant_overrides: dict | None = None,
              finish_grace: float = FINISH_GRACE_S,
              stop_timeout: float = STOP_TIMEOUT_S, stop=None,
              forked: bool = True, stats_readers: int = 0) -> RunOutcome:
    """Plant, trajectory, controller (and recorder when ``bag``) as processes; wait for the end.

    Parameters
    ----------
    namespace : str
        Namespace pushed onto every node (``-r __ns:=...``): its topics follow it, ``/clock``
        stays global.
    monitor : callable, optional
        ``monitor(graph)`` is called once the processes are started and returns an object with
        ``spin_once(timeout_s)`` and ``close()`` (a :class:`~uw_manipulator.nodes.monitor.
        RunMonitor`), turned while the launcher waits: how the caller shows progress.
    stats_readers : int
        Subscribers of the plant's ``~/stats`` it waits for before the first step, besides the
        recorder: 1 with a monitor that reads them (else a short run can end before the
        monitor has matched).
    forked : bool
        Fork the node processes from one warm zygote (default) rather than start each from
        scratch; the same processes either way, the first only sooner.
    stop : threading.Event, optional
        Set from another thread: end the run as Ctrl-C would (a caller running several graphs
        at once in threads; signals reach only the main thread).

    Returns
    -------
    RunOutcome
        ``code`` is 0 when the plant finished and every node exited 0 by itself, 130 after
        Ctrl-C/SIGTERM, 1 otherwise (``message`` says which node failed and how).
    """
    run_dir = Path(run_dir)
    files = []
    for f in params:
        files += ["--params-file", str(f)]
    env = node_env(domain_id)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")     # no BLAS threads (none is used; see _zygote)
    env[RUN_DIR_ENV] = str(run_dir.resolve())   # lets tools find the graph's nodes
    graph = Graph(run_dir, env)
    t0 = time.monotonic()
    overlay = graphspec.overlay(controller, mode=mode, duration=duration, bag=bag,
                                plant=plant_overrides, namespace=namespace, params=params,
                                stats_readers=stats_readers)
    if namespace.strip("/"):
        files += ["-r", f"__ns:=/{namespace.strip('/')}"]
    overlay_file = graphspec.write_overlay(run_dir / "run_overrides.yaml", overlay)
    message = ""
    failed = False              # a node failed: the others need not wait for its readers
    watcher = None
    plant_done = all_done = None
    try:
        nodes = [(name, exe, [*files, *(["--params-file", str(overlay_file)]
                                        if name in overlay else [])])
                 for name, exe in graphspec.graph_nodes(controller, record=bag is not None)]
        if forked:
            procs = graph.start_forked(nodes)
        else:
            procs = [graph.start(*node) for node in nodes]
        plant = next(p for p in procs if p.name == names.PLANT)
        if monitor is not None:
            watcher = monitor(graph)

        def tick(dt):
            if stop is not None and stop.is_set():
                raise KeyboardInterrupt
            if watcher is not None:
                watcher.spin_once(dt)
            else:
                time.sleep(dt)

        while plant.poll() is None:
            bad = graph.failed()
            if bad is not None:
                raise _GraphError(bad, f"{bad.name} failed (exit {bad.popen.returncode})")
            tick(POLL_S)
        if plant.popen.returncode != 0:
            raise _GraphError(plant, f"plant failed (exit {plant.popen.returncode})")
        plant_done = plant.ended - t0
        # The plant announced the end of the run: the others leave by themselves.
        if graph.wait(finish_grace, tick):
            all_done = max(p.ended for p in graph.procs) - t0
        else:
            late = ", ".join(p.name for p in graph.running())
            message = (f"{late} still running {finish_grace:g} s after the plant finished; "
                       "stopped with SIGINT")
    except _GraphError as err:
        failed = True
        if graph.zygote is not None and err.proc.popen._pid is None:
            # The zygote could not fork this node: its own log says why.
            why = graph.zygote.error or "see its log"
            message = (f"{err}: the zygote could not start it ({why})"
                       f"\n--- last lines of {graph.zygote.log} ---\n"
                       + "\n".join(graph.zygote.log.read_text(errors="replace")
                                   .splitlines()[-8:]))
        else:
            message = f"{err}\n--- last lines of {err.proc.log} ---\n{err.proc.tail()}"
    except KeyboardInterrupt:
        message = "interrupted"
    finally:
        try:
            if watcher is not None:
                watcher.spin_once(0.0)      # the last statistics
        finally:
            # The nodes before the watcher: its close waits (up to 2 s) for them to be gone,
            # and an interrupted or failed graph is still running here (a Ctrl-C while the
            # graph stepped used to reach the nodes only after that wait).
            try:
                codes = (graph.stop(stop_timeout, INSIST_AFTER_S if failed else None)
                         if graph.running() else graph.codes())
            finally:
                if watcher is not None:
                    watcher.close()
    if graph.zygote is not None:
        graph.reap_zygote()
    bad = {n: c for n, c in codes.items() if c != 0}
    if message == "interrupted" and bad:
        message += "; did not stop cleanly: " + ", ".join(f"{n} (exit {c})"
                                                          for n, c in bad.items())
    elif not message and bad:
        name = next(iter(bad))
        proc = next(p for p in graph.procs if p.name == name)
        message = (f"{name} exited with {bad[name]} at the end of the run\n--- last lines of "
                   f"{proc.log} ---\n{proc.tail()}")
    code = 0 if not message else (130 if message.startswith("interrupted") else 1)
    return RunOutcome(code, codes, message, run_dir, bag, time.monotonic() - t0,
                      plant_done, all_done)
