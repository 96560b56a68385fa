"""A warm parent for the node processes of one graph (``uw-manipulator run``, ``paper``).

Every node process spends most of its start-up importing rclpy, numpy and numba and loading
the compiled kernels from numba's cache: about 1.5 s of CPU each, and the three or four
processes of a graph start together on two cores.  The zygote does that work once and then forks
one child per node; each child is a process of its own (its own pid, DDS participant, log file
and exit code) that runs exactly what ``python -m uw_manipulator.nodes._boot EXE`` runs.

It talks to the launcher (:mod:`uw_manipulator.launcher`) over its standard streams, one JSON
object per line.  In, per node, forked as it comes: ``{"name": ..., "exe": ..., "argv": [...],
"log": ...}``, optionally with ``"env"`` (variables set in the child) and ``"session": true``
(a process group of its own); end of file when there are no more.  Out: ``{"started": name,
"pid": pid}``, ``{"exited": name, "code": code}`` (code as ``subprocess.Popen.returncode``:
negative for a signal), and ``{"error": text}`` if preloading failed.  It ignores SIGINT (a stop
is for the nodes; it leaves once they all have, after end of file) and ends with SIGTERM, which
its children then get too.

Nothing here may start a thread or load Fast DDS before the forks: rclpy is left to the
children, and BLAS threads are kept off (``OPENBLAS_NUM_THREADS=1``, set by the launcher).
"""

from __future__ import annotations

import json
import os
import select
import signal
import sys
import time


def _die_with_parent() -> None:
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def preload() -> None:
    """Import the numerical core and load every kernel the nodes call, once.

    Not rclpy: loading it loads Fast DDS, whose static state (among it the process id its
    participants' GUIDs are made from) would then be the zygote's in every child, and peers
    would take the children for one participant.  Each child imports rclpy itself (a tenth of
    the start-up); numpy, numba and the kernels, the bulk, come from here."""
    import yaml  # noqa: F401

    from uw_manipulator import config, schema
    from uw_manipulator.bag import logtime, loss, writer  # noqa: F401  (the recorder's)
    from uw_manipulator.simulator import PlantStepper

    model = config.build_plant(schema.node_params({}, "plant"))
    PlantStepper(model, 1e-3).warm_up()
    model.torque_breakdown((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    config.build_controller("fsmc", schema.node_params({}, "fsmc_controller")).warm_up()
    config.build_trajectory(schema.node_params({}, "trajectory")).evaluate(0.0)
    if any("fastrtps" in line for line in open("/proc/self/maps")):
        raise RuntimeError("Fast DDS was loaded before the fork")


def emit(event: dict) -> None:
    sys.stdout.write(json.dumps(event) + "\n")
    sys.stdout.flush()


def child(request: dict) -> None:
    """In the forked child: become the node process (never returns)."""
    from uw_manipulator.nodes import _boot

    try:
        # A stop from now on ends the child with exit 0, as one in the node's imports does.
        signal.signal(signal.SIGINT, _boot._stop)
        signal.signal(signal.SIGTERM, _boot._stop)
        _die_with_parent()
        if request.get("session"):
            os.setsid()                 # a process group of its own, to be ended by its id
        os.environ.update(request.get("env") or {})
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


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    try:
        preload()
    except Exception as exc:
        emit({"error": f"preloading the nodes failed: {exc!r}"})
        return 1
    running: dict[int, str] = {}
    pending = b""
    stdin = sys.stdin.buffer.raw if hasattr(sys.stdin.buffer, "raw") else sys.stdin.buffer
    open_ = True
    while open_ or running:
        if open_:
            ready, _, _ = select.select([stdin], [], [], 0.02)
            if ready:
                chunk = os.read(stdin.fileno(), 65536)
                if not chunk:
                    open_ = False
                pending += chunk
                *lines, pending = pending.split(b"\n")
                for line in lines:
                    if line.strip():
                        req = json.loads(line)
                        sys.stdout.flush()
                        sys.stderr.flush()
                        pid = os.fork()
                        if pid == 0:
                            child(req)
                        running[pid] = req["name"]
                        emit({"started": req["name"], "pid": pid})
        else:
            time.sleep(0.02)
        while running:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                running.clear()
                break
            if pid == 0:
                break
            name = running.pop(pid, None)
            if name is not None:
                emit({"exited": name, "code": os.waitstatus_to_exitcode(status)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
