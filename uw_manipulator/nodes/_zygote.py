"""A warm parent for the node processes of one graph (``uw-manipulator run``, ``paper``).

Every node process spends most of its start-up importing rclpy, numpy and numba and loading
the compiled kernels from numba's cache: about 1.5 s of CPU each, and the three or four
processes of a graph start together on two cores.  The zygote does that work once and then forks
one child per node; each child is a process of its own (its own pid, DDS participant, log file
and exit code) that runs exactly what ``python -m uw_manipulator.nodes._boot EXE`` runs.

It talks to the launcher (:mod:`uw_manipulator.launcher`) over its standard streams, one JSON
object per line.  In, per node: ``{"name": ..., "exe": ..., "argv": [...], "log": ...}``,
optionally with ``"env"`` (variables set in the child) and ``"session": true`` (a process group
of its own); end of file when there are no more.  Each is forked once the preload is done, a
node without numerics (:data:`EARLY_EXES`) already after its first part.  Out: ``{"started":
name, "pid": pid}``, ``{"exited": name, "code": code}`` (code as ``subprocess.Popen.returncode``:
negative for a signal), and ``{"error": text}`` if preloading failed.  It ignores SIGINT (a stop
is for the nodes; it leaves once they all have, after end of file); SIGTERM ends it too, once
the children it forked, which get a SIGTERM from it, have left (their exits reported).

Nothing here may start a thread or load Fast DDS before the forks: rclpy is left to the
children, and BLAS threads are kept off (``OPENBLAS_NUM_THREADS=1``, set by the launcher).
"""

from __future__ import annotations

import gc
import json
import os
import select
import signal
import sys
import time

from uw_manipulator import names
from uw_manipulator.stopsignals import STOP_SIGNALS, signals_held


def set_parent_death_signal(sig: int) -> None:
    """Have the kernel send ``sig`` to this process when its parent dies (Linux; 0: never)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, sig)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def die_with_parent() -> None:
    """SIGTERM when the parent dies: a killed launcher (or graph handler) leaves no nodes
    behind in their own process group."""
    set_parent_death_signal(signal.SIGTERM)


def preload(parts=None) -> None:
    """Import the numerical core and load every kernel the nodes call, once (``parts``: the
    preload functions to run, by default all of :data:`PRELOAD`).

    Not rclpy: loading it loads Fast DDS, whose static state (among it the process id its
    participants' GUIDs are made from) would then be the zygote's in every child, and peers
    would take the children for one participant.  Each child imports rclpy itself (a tenth of
    the start-up); numpy, numba and the kernels, the bulk, come from here.

    The garbage collector is off meanwhile and what it made is frozen before it is on again:
    nearly all of it lives as long as the process, and collections during these imports cost
    about 0.1 s, as the first one after them would have (every object still young).  The few
    cycles they would have freed (about 1,100 objects) stay, frozen with the rest: a full
    collection to find them costs as much again."""
    gc.disable()
    try:
        for part in PRELOAD if parts is None else parts:
            part()
        warm_inspect_cache()
        if any("fastrtps" in line for line in open("/proc/self/maps")):
            raise RuntimeError("Fast DDS was loaded before the fork")
    finally:
        gc.freeze()
        gc.enable()


def preload_light() -> None:
    """What the nodes without numerics (:data:`EARLY_EXES`) import, numpy among it."""
    import yaml  # noqa: F401

    from uw_manipulator import schema, serialized, simtime  # noqa: F401
    from uw_manipulator.bag import logtime, loss, writer  # noqa: F401  (the recorder's)


def preload_numerics() -> None:
    """numba, the core and every kernel, each called once (numba's first dispatch)."""
    from uw_manipulator import config, schema
    from uw_manipulator.simulator import PlantStepper

    model = config.build_plant(schema.node_params({}, "plant"))
    PlantStepper(model, 1e-3).warm_up()
    model.torque_breakdown((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    config.build_controller("fsmc", schema.node_params({}, "fsmc_controller")).warm_up()
    config.build_trajectory(schema.node_params({}, "trajectory")).evaluate(0.0)


#: The preload, in order.
PRELOAD = (preload_light, preload_numerics)

#: Nodes that load no numerics (``test_imports``): the zygote forks them once the light part of
#: the preload is done, so that their rclpy import and DDS participant take the core that the
#: rest of the preload (single-threaded, about 1 s) leaves idle.
EARLY_EXES = frozenset({names.RECORDER, names.PLAYER})


def warm_inspect_cache() -> None:
    """Fill ``inspect``'s module-by-file cache for every module loaded so far.

    rclpy's logger finds its caller's module with ``inspect.getframeinfo``, whose first use
    walks ``sys.modules`` and resolves every file's real path: 0.26 s in a node with numba
    loaded, at its first log line.  Done here once, the forks inherit the cache and a node's
    first lookup only adds the modules it imported itself."""
    import inspect

    inspect.getframeinfo(sys._getframe())


def emit(event: dict) -> None:
    """Tell the launcher (a line of JSON on our stdout)."""
    try:
        sys.stdout.write(json.dumps(event) + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # The launcher is gone (killed): nobody to tell, but the nodes are still taken down
        # and waited for.  What is left in the buffer goes nowhere, at exit too.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def child(request: dict) -> None:
    """In the forked child: become the node process (never returns)."""
    from uw_manipulator.nodes import _boot

    try:
        # A stop from now on ends the child with exit 0, as one in the node's imports does.
        signal.signal(signal.SIGINT, _boot._stop)
        signal.signal(signal.SIGTERM, _boot._stop)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)    # blocked by fork_child
        die_with_parent()
        if request.get("session"):
            os.setsid()                 # a process group of its own, to be ended by its id
        adopt(request)
        fd = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        sys.argv = [request["exe"], *request["argv"]]
        _boot.run(request["exe"], list(request["argv"]))
    except SystemExit as exc:      # a stop signal before _boot.run took it (exit 0)
        _boot.end_process(_boot.exit_code(exc))
    except BaseException:          # anything, before or after the node: end this process
        import traceback
        traceback.print_exc()
        _boot.end_process(1)
    _boot.end_process(0)


class Requests:
    """The zygote's side of the protocol on one input stream: requests in, one fork each, and
    the reports out through ``emit``.

    ``fork(request)`` makes the node process and returns its pid (:func:`fork_child` here; a
    warm server hands the request to a child it forked before).  The input ends with end of
    file, or with a ``{"done": true}`` line when the stream stays open (a socket; with
    ``eof_ends_nodes`` its end of file means the launcher is gone, and the nodes running then
    get SIGTERM, as they do from their parent-death signal when a launcher's own zygote
    dies)."""

    def __init__(self, fd: int, emit_fn, fork, eof_ends_nodes: bool = False):
        self.fd, self.emit, self.fork = fd, emit_fn, fork
        self.eof_ends_nodes = eof_ends_nodes
        self.running: dict[int, str] = {}
        #: While set, requests for which ``defer(request)`` holds wait in :attr:`deferred`
        #: until :meth:`release`.
        self.defer = None
        self.deferred: list[dict] = []
        self.open = True
        self.done = False
        self._pending = b""

    def take(self, timeout: float) -> None:
        """Read what has come (waiting up to ``timeout`` s) and fork for every request."""
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return
        try:
            chunk = os.read(self.fd, 65536)
        except ConnectionError:
            chunk = b""
        if not chunk:
            self.open = False
            self.done = True
            if self.eof_ends_nodes:
                self.end_nodes()
        self._pending += chunk
        *lines, self._pending = self._pending.split(b"\n")
        for line in lines:
            if not line.strip():
                continue
            req = json.loads(line)
            if req.get("done"):
                self.done = True
            elif self.defer is not None and self.defer(req):
                self.deferred.append(req)
            else:
                self.start(req)

    def start(self, req: dict) -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        pid = self.fork(req)
        self.running[pid] = req["name"]
        self.emit({"started": req["name"], "pid": pid})

    def release(self) -> None:
        """Start the deferred requests, in the order they came, and defer no more."""
        self.defer = None
        while self.deferred:
            self.start(self.deferred.pop(0))

    def take_down(self) -> None:
        """Start nothing more and end the nodes running (SIGTERM); :meth:`serve` then reports
        their exits."""
        self.deferred.clear()
        self.defer = None
        self.open = False
        self.done = True
        self.end_nodes()

    def end_nodes(self) -> None:
        """The launcher is gone while nodes run: end them as its death would have (SIGTERM)."""
        for pid in list(self.running):
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def reap(self) -> None:
        """Report every node that has exited."""
        while self.running:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                self.running.clear()
                return
            if pid == 0:
                return
            name = self.running.pop(pid, None)
            if name is not None:
                self.emit({"exited": name, "code": os.waitstatus_to_exitcode(status)})

    def serve(self) -> None:
        """Until the input has ended and every node has been reported."""
        while (self.open and not self.done) or self.running:
            if self.open:
                self.take(0.02)
            else:
                time.sleep(0.02)
            self.reap()


def adopt(request: dict) -> None:
    """Take the environment and directory a request brings: the launching command's whole
    ``environ`` and ``cwd`` (from a warm server, whose processes started elsewhere), then the
    variables ``env`` sets."""
    if "environ" in request:
        os.environ.clear()
        os.environ.update(request["environ"])
    os.environ.update(request.get("env") or {})
    if request.get("cwd"):
        os.chdir(request["cwd"])


def fork() -> int:
    """``os.fork()``, the caller's objects frozen first (:func:`gc.freeze`).

    A full collection in the child would otherwise walk every object inherited from the
    parent and write to its header, copying every page they lie in: 0.18-0.25 s in each node
    at its start (numba alone brings some 100,000 objects), against 0.07 s for the same
    collection in a warm process.  Frozen objects are never collected, in the parent either,
    so the garbage is collected first (cheap: it walks only what the last freeze left out; a
    server forks for every graph and command it serves)."""
    gc.collect()
    gc.freeze()
    return os.fork()


def unblocked_child() -> None:
    """``preexec_fn`` of a process started inside :func:`signals_held`: the signal mask is
    inherited through fork and exec, so unblock the stop signals, then die with the parent."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    die_with_parent()


def fork_child(request: dict, close=()) -> int:
    """Fork the node process of ``request``; the child closes the sockets in ``close`` first
    (a graph handler's connection: the launcher must see the handler's end of file, not
    wait for the node's copy).  Its pid.

    The stop signals are blocked across the fork: one that reaches the child before it has
    its own handlers waits until :func:`child` has them (it would otherwise meet the parent's
    handler, or be swallowed inside ``os.fork``'s at-fork hooks, and the node would run on)."""
    with signals_held():
        pid = fork()
        if pid == 0:            # never returns: the mask stays blocked until child() has handlers
            for s in close:
                s.close()
            child(request)
    return pid


class TakenDown(SystemExit):
    """SIGTERM: the launcher ends the zygote (a stop before every node was forked)."""

    def __init__(self):
        super().__init__(0)


#: Set by the SIGTERM handler: numba loads its cached kernels through ctypes callbacks, and
#: an exception raised inside one is printed and swallowed ("Exception ignored on calling
#: ctypes callback function"), so the preload went on and the graph ran as if never stopped
#: (a soak run interrupted at 0.7 s ran on for 16 s until the launcher's escalation).
_taken = False


def _taken_down(signum, frame):
    global _taken
    _taken = True
    raise TakenDown


def _check_taken_down() -> None:
    """Raise the :class:`TakenDown` that a SIGTERM meant, if something swallowed it."""
    if _taken:
        raise TakenDown


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # SIGTERM ends the preload, and the nodes forked so far get it too, but they are waited
    # for and their exits reported (a recorder forked early is closing its bag).  A child
    # forked meanwhile takes the exception as a stop before it started (exit 0).
    signal.signal(signal.SIGTERM, _taken_down)
    die_with_parent()
    stdin = sys.stdin.buffer.raw if hasattr(sys.stdin.buffer, "raw") else sys.stdin.buffer
    requests = Requests(stdin.fileno(), emit, fork_child)
    requests.defer = lambda req: req.get("exe") not in EARLY_EXES
    try:
        try:
            preload(PRELOAD[:1])
            _check_taken_down()
            requests.take(0.0)      # what the launcher has sent by now: the early nodes start
            preload(PRELOAD[1:])
            _check_taken_down()
        except TakenDown:
            raise
        except Exception as exc:
            _check_taken_down()     # a swallowed stop that broke the preload: still a stop
            emit({"error": f"preloading the nodes failed: {exc!r}"})
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            requests.take_down()
            requests.serve()        # report the early nodes' exits
            return 1
        requests.release()
        requests.serve()
    except TakenDown:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)   # a second one changes nothing
        requests.take_down()
        requests.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
