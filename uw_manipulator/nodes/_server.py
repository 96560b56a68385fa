"""A warm server kept between commands (``uw-manipulator serve``): graphs start without paying
the imports again.

A graph's own zygote (:mod:`uw_manipulator.nodes._zygote`) pays numpy, numba and the kernels
(1.3-1.9 s here) once per command, and each node then imports rclpy and its modules (another
0.3-0.4 s each, three or four of them on two cores).  The server pays the first once for as
long as it runs and keeps a *graph handler* ready, forked from it, whose node processes have
done the second already and wait for their request:

* ``serve`` preloads as the zygote does, listens on a Unix socket (mode 0600) and keeps one
  handler ready;
* a launcher connects and sends ``{"hello": <code signature>}``; a server whose code differs
  (the package was reinstalled or edited since it started, another interpreter) answers
  ``{"error": ...}`` and the launcher starts its own zygote as without a server;
* otherwise the server passes the connection to the ready handler (``SCM_RIGHTS``) and forks the
  next one once no graph it handed over is running (not at once: its imports would slow the
  graph that is stepping; measured, real-time factor 0.26-0.41 against 0.29-0.65); a command
  meanwhile (``paper --jobs 2``) gets a handler forked on the spot, whose nodes import rclpy as
  they would without a server;
* the handler answers ``{"ready": true, "pgid": <its pid>}`` and then speaks the zygote's own
  protocol (:class:`~uw_manipulator.nodes._zygote.Requests`) on the connection: each request
  goes to one of its waiting processes, which takes the launcher's environment and working
  directory and becomes the node.  The graph is the handler's process group, which the
  launcher signals as it would its own zygote's; a launcher that dies (end of file on the
  connection) takes its nodes with it (SIGTERM), and a graph keeps running if the server stops.

A launcher may also ask for a *command* (``{"want": "command"}``; ``uw-manipulator simulate``
does, :func:`uw_manipulator.serverlink.run_command`): the server forks a process that takes the
command's standard streams (passed over the socket), environment, directory and arguments, runs
it with the compiled loops already loaded, and sends back its exit code.  A launcher that dies
first (end of file on the connection: its forwarding of Ctrl-C went with it) interrupts the
command as a Ctrl-C would.

The waiting processes import rclpy but create no context: no DDS participant exists before a
request says which domain and environment to use.
"""

from __future__ import annotations

import importlib
import json
import os
import select
import signal
import socket
import sys
import threading
import time

from uw_manipulator import names, paths, serverlink
from uw_manipulator.nodes import _boot, _zygote
from uw_manipulator.stopsignals import STOP_SIGNALS

#: Node processes a ready handler keeps waiting: plant, trajectory, controller and recorder.
WARM_NODES = 4
#: The next handler is forked once no graph of ours has run for this long (s): its imports
#: (about 0.4 s of CPU per waiting node) would slow a graph that is stepping.
REPLENISH_S = 0.5
#: Longest wait for a launcher's hello (s).
HELLO_TIMEOUT_S = 5.0


#: Interfaces whose type support a node loads as it creates its entities: ours, and rclpy's
#: own (parameter services and events, /rosout, the type description service).
_INTERFACES = (names.CLOCK_TYPE, names.JOINT_STATE_TYPE, names.TRAJECTORY_TYPE,
               names.ARRAY_TYPE, names.MARKERS_TYPE, names.DIAGNOSTIC_TYPE, names.BOOL_TYPE,
               "diagnostic_msgs/msg/DiagnosticArray", "rcl_interfaces/msg/ParameterEvent",
               "rcl_interfaces/msg/Log", "rcl_interfaces/srv/DescribeParameters",
               "rcl_interfaces/srv/GetParameters", "rcl_interfaces/srv/GetParameterTypes",
               "rcl_interfaces/srv/ListParameters", "rcl_interfaces/srv/SetParameters",
               "rcl_interfaces/srv/SetParametersAtomically",
               "type_description_interfaces/srv/GetTypeDescription")


def warm_node_imports() -> None:
    """What a node process does before its node exists, done ahead: rclpy and every node
    module imported, the type supports loaded (0.09 s), and ``inspect``'s module cache filled
    (rclpy's logger looks up its caller's module; the first lookup walks every loaded module,
    0.26 s with numba loaded).  Measured on a plant: its construction 0.46 s -> 0.06 s."""
    import rclpy.node  # noqa: F401
    from rclpy.type_support import check_for_type_support
    for exe in names.EXECUTABLES:
        importlib.import_module(f"uw_manipulator.nodes.{exe}")
    for iface in _INTERFACES:
        pkg, kind, name = iface.split("/")
        check_for_type_support(getattr(importlib.import_module(f"{pkg}.{kind}"), name))
    _zygote.warm_inspect_cache()


def _waiting_node(read_fd: int) -> None:
    """In a handler's child: import what every node imports, then wait for one request and
    become that node (never returns)."""
    try:
        # A stop before the request is taken (the node handed over mid-import) is a clean
        # exit 0, as it is for a node in its start-up imports.
        signal.signal(signal.SIGINT, _boot._stop)
        signal.signal(signal.SIGTERM, _boot._stop)
        _zygote.set_parent_death_signal(signal.SIGTERM)
        warm_node_imports()
        if _boot.stopping():
            # The stop's SystemExit landed in an import that reported it as an ImportError
            # and fell back (``except ImportError``): the stop still stands.
            raise SystemExit(0)
        data = b""
        while not data.endswith(b"\n"):
            chunk = os.read(read_fd, 65536)
            if not chunk:
                os._exit(0)             # not needed: the handler is done
            data += chunk
        os.close(read_fd)
    except SystemExit:
        _boot.end_process(0)
    except BaseException:
        if _boot.stopping():            # the stop's SystemExit, made an ImportError by the C
            _boot.end_process(0)        # extension whose import it landed in (rclpy's)
        import traceback
        traceback.print_exc()           # into the server's log
        _boot.end_process(1)
    _zygote.child(json.loads(data))


class _Handler:
    """A forked graph handler as the server sees it: its pid and the control socket through
    which it gets its connection."""

    def __init__(self, listener: socket.socket, conn: socket.socket | None = None):
        ours, theirs = socket.socketpair()
        pid = _zygote.fork()
        if pid == 0:
            # Neither the listener nor the connection being handed over (it comes through
            # ``theirs``): a node process holding either would outlive its meaning.
            for s in (ours, listener, conn):
                if s is not None:
                    s.close()
            _handler_main(theirs)       # never returns
        theirs.close()
        self.pid, self.ctrl = pid, ours

    def hand_over(self, conn: socket.socket) -> None:
        try:
            socket.send_fds(self.ctrl, [b"go"], [conn.fileno()])
        finally:
            self.ctrl.close()

    def dismiss(self) -> None:
        self.ctrl.close()               # end of file: the handler leaves, its children too


def _handler_main(ctrl: socket.socket) -> None:
    """In a handler: fork the waiting nodes, wait for a connection, run its graph."""
    code = 0
    try:
        os.setpgid(0, 0)                # the graph's process group
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        _zygote.set_parent_death_signal(signal.SIGTERM)   # while idle, leave with the server
        waiting: list[tuple[int, int]] = []
        for _ in range(WARM_NODES):
            r, w = os.pipe()
            pid = _zygote.fork()
            if pid == 0:
                # Only its own end: a write end held elsewhere would keep another waiting
                # process from seeing the end of its pipe.
                for fd in [w, *(w2 for _, w2 in waiting)]:
                    os.close(fd)
                ctrl.close()
                _waiting_node(r)
            os.close(r)
            waiting.append((pid, w))
        try:
            _, fds, _, _ = socket.recv_fds(ctrl, 16, 1)
        except OSError:
            fds = []
        ctrl.close()
        if fds:
            _zygote.set_parent_death_signal(0)     # a running graph outlives the server
            _run_connection(socket.socket(fileno=fds[0]), waiting)
        for _, w in waiting:
            os.close(w)                      # the unused ones leave
        for pid, _ in waiting:
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass
    except BaseException:
        code = 1
    os._exit(code)


def _run_connection(conn: socket.socket, waiting: list[tuple[int, int]]) -> None:
    conn.setblocking(True)

    def emit(event: dict) -> None:
        try:
            serverlink.send_line(conn, event)
        except OSError:
            pass                        # the launcher is gone; its nodes get SIGTERM

    def fork(request: dict) -> int:
        while waiting:
            pid, w = waiting.pop(0)
            try:
                os.write(w, (json.dumps(request) + "\n").encode())
                return pid
            except OSError:             # it died waiting (its traceback is in the log)
                continue
            finally:
                os.close(w)
        # More nodes than were waiting: forked here, as a graph's zygote does.
        return _zygote.fork_child(request, close=(conn,))

    emit({"ready": True, "pgid": os.getpid()})
    _zygote.Requests(conn.fileno(), emit, fork, eof_ends_nodes=True).serve()
    # The unused waiting processes leave before the connection closes: its end of file tells
    # the launcher that this graph's processes are all gone.
    for pid, w in waiting:
        os.close(w)
        try:
            if os.waitpid(pid, os.WNOHANG) == (0, 0):   # still there (not reaped already)
                os.kill(pid, signal.SIGTERM)
                os.waitpid(pid, 0)
        except (ChildProcessError, ProcessLookupError):
            pass
    waiting.clear()
    conn.close()


def warm_commands() -> None:
    """Load what ``uw-manipulator simulate`` runs: the compiled closed loop of every
    controller (from numba's cache) and the modules around it."""
    from uw_manipulator import cli, config, metrics, schema  # noqa: F401
    from uw_manipulator.simulator import simulate_compiled

    plant_p = schema.node_params({}, "plant")
    for kind, node in names.CONTROLLERS.items():
        simulate_compiled(config.build_plant(plant_p),
                          config.build_controller(kind, schema.node_params({}, node)),
                          config.build_trajectory(schema.node_params({}, "trajectory")),
                          dt=plant_p["dt"], duration=2 * plant_p["dt"])
    _zygote.warm_inspect_cache()


def _interrupt_when_gone(conn: socket.socket, done: threading.Event) -> None:
    """SIGINT to this process once the launcher at the other end of ``conn`` has gone (end of
    file: it sends nothing after its request) while the command still runs."""
    try:
        while conn.recv(64):
            pass
    except OSError:
        pass
    if not done.is_set():
        os.kill(os.getpid(), signal.SIGINT)


def _command(conn: socket.socket, close=()) -> int:
    """Fork a process that runs one command for the launcher at the other end of ``conn``
    (:func:`uw_manipulator.serverlink.run_command`): with its standard streams, environment,
    directory and arguments; it sends the exit code back.  The pid, to the server."""
    pid = _zygote.fork()
    if pid:
        return pid
    code = 1
    done = threading.Event()
    try:
        try:
            for s in close:
                s.close()
            os.setpgid(0, 0)                # not the server's: a Ctrl-C there is not for it
            signal.signal(signal.SIGINT, signal.default_int_handler)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            _zygote.set_parent_death_signal(0)
            conn.settimeout(None)
            serverlink.send_line(conn, {"ready": True, "pid": os.getpid()})
            data, fds, _, _ = socket.recv_fds(conn, 1 << 16, 3)
            request, _ = serverlink.read_line(conn, data)
            print(f"uw-manipulator serve: running `{' '.join(request['argv'])}` (pid "
                  f"{os.getpid()})", file=sys.stderr, flush=True)
            sys.stdout.flush()
            for i, fd in enumerate(fds):
                os.dup2(fd, i)
                os.close(fd)
            _zygote.adopt(request)
            sys.argv = ["uw-manipulator", *request["argv"]]
            # Served commands fork nothing (SERVED: simulate), so a thread here is safe.
            threading.Thread(target=_interrupt_when_gone, args=(conn, done),
                             daemon=True).start()
            from uw_manipulator import cli
            code = cli.main(request["argv"])
        except SystemExit as exc:
            code = _boot.exit_code(exc)
        except BaseException:
            import traceback
            traceback.print_exc()
        # The command is over: a late Ctrl-C (forwarded, or from the watcher) changes nothing.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        done.set()
        _boot.flush_streams()           # the output before the exit code that ends the client
        try:
            serverlink.send_line(conn, {"exit": code})
        except OSError:
            pass
    finally:
        # Whatever happened, this process never returns into the server's loop (it would run
        # the server's clean-up: remove its socket).
        os._exit(0)


def _read_hello(conn: socket.socket) -> dict | None:
    conn.settimeout(HELLO_TIMEOUT_S)
    try:
        return serverlink.read_line(conn)[0]
    except (OSError, ValueError):
        return None


def _listen(path: str) -> socket.socket:
    """Bind the socket at ``path`` (a stale one from a server that died is replaced; a live
    server there is an error)."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except FileNotFoundError:
        pass
    except OSError:
        os.unlink(path)                 # nobody listens: left by a server that died
    else:
        probe.close()
        raise RuntimeError(f"a server already listens on {path}")
    finally:
        probe.close()
    os.makedirs(os.path.dirname(path) or ".", mode=0o700, exist_ok=True)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)
    try:
        listener.bind(path)
    finally:
        os.umask(old)
    listener.listen(16)
    return listener


def serve(path: str, log=sys.stderr) -> int:
    """Run the server on the socket ``path`` until SIGINT or SIGTERM; the exit code."""
    stop = []

    def on_signal(signum, frame):
        stop.append(signum)
    for sig in (*STOP_SIGNALS, signal.SIGHUP):   # HUP: its terminal closed
        signal.signal(sig, on_signal)
    try:
        _zygote.preload()
        warm_commands()
        listener = _listen(path)
    except (RuntimeError, OSError) as exc:
        print(f"uw-manipulator serve: error: {exc}", file=log)
        return 1
    signature = paths.code_signature()
    print(f"uw-manipulator serve: ready on {path} (pid {os.getpid()}); graphs started with "
          f"{paths.SERVER_ENV}={path} or this default path use it", file=log, flush=True)
    ready: _Handler | None = None
    busy: set[int] = set()              # handlers running a graph
    idle_since = time.monotonic()
    served = 0
    try:
        while not stop:
            if ready is None and not busy and time.monotonic() - idle_since >= REPLENISH_S:
                ready = _Handler(listener)
            try:
                readable, _, _ = select.select([listener], [], [], 0.1)
            except InterruptedError:
                continue
            for pid in _reap():
                if pid in busy:
                    busy.discard(pid)
                    idle_since = time.monotonic()
            if not readable or stop:
                continue
            conn, _ = listener.accept()
            hello = _read_hello(conn)
            if hello is None or hello.get("hello") != signature:
                why = ("no hello" if hello is None else
                       "its code differs from this command's (the package changed since it "
                       "started, or another interpreter): restart it")
                try:
                    serverlink.send_line(conn, {"error": f"server at {path}: {why}"})
                except OSError:
                    pass
                conn.close()
                continue
            if hello.get("want") == "command":
                _command(conn, close=[listener] + ([ready.ctrl] if ready else []))
                conn.close()
                continue
            handler, ready = (ready or _Handler(listener, conn)), None
            try:
                handler.hand_over(conn)
            except OSError:                 # it died while waiting: one made on the spot
                handler = _Handler(listener, conn)
                handler.hand_over(conn)
            conn.close()
            busy.add(handler.pid)
            served += 1
    finally:
        listener.close()
        try:
            os.unlink(path)
        except OSError:
            pass
        if ready is not None:
            ready.dismiss()
        print(f"uw-manipulator serve: stopped after {served} graph(s)", file=log, flush=True)
    return 0


def _reap() -> list[int]:
    """The handlers that have exited."""
    out = []
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return out
        if pid == 0:
            return out
        out.append(pid)
