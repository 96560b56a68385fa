"""Start a graph of node processes, watch it, stop it (no rclpy here).

All nodes of a graph share one new process group, so the whole graph can be signalled at once
and nothing outside it is touched.  Each node's output goes to ``<run_dir>/<name>.log``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from uw_manipulator import names

PROGRESS_RE = re.compile(r"progress t=([0-9.]+) s")


def _die_with_parent():
    """In the child: get SIGTERM if the launching process dies (Linux), so a killed
    ``uw-manipulator run`` leaves no graph behind in its separate process group."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def node_command(exe: str, ros_args=()) -> list[str]:
    """The command line that runs node ``exe`` with this interpreter (through
    :mod:`uw_manipulator.nodes._boot`, so a stop during its start-up is a clean exit too)."""
    cmd = [sys.executable, "-u", "-m", "uw_manipulator.nodes._boot", exe]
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

    def tail(self, lines: int = 8) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        errs = [ln for ln in text if "error" in ln.lower() or "Traceback" in ln
                or "Error" in ln]
        return "\n".join((errs or text)[-lines:])


@dataclass
class Graph:
    """Node processes in one process group."""

    run_dir: Path
    env: dict
    procs: list[NodeProcess] = field(default_factory=list)
    pgid: int | None = None

    def start(self, name: str, exe: str, ros_args=()) -> NodeProcess:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log = self.run_dir / f"{name}.log"
        fh = open(log, "w")
        kw = {"process_group": 0} if self.pgid is None else {"process_group": self.pgid}
        p = subprocess.Popen(node_command(exe, ros_args), stdout=fh, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, env=self.env,
                             preexec_fn=_die_with_parent, **kw)
        fh.close()
        if self.pgid is None:
            self.pgid = p.pid
        proc = NodeProcess(name, p, log)
        self.procs.append(proc)
        return proc

    def wait_for_log(self, proc: NodeProcess, pattern: str, timeout: float) -> bool:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if rx.search(proc.log.read_text(errors="replace")):
                return True
            if proc.popen.poll() is not None:
                return False
            time.sleep(0.05)
        return False

    def failed(self) -> NodeProcess | None:
        for p in self.procs:
            rc = p.popen.poll()
            if rc is not None and rc != 0:
                return p
        return None

    def stop(self, timeout: float = 15.0) -> dict[str, int]:
        """SIGINT to the group, then SIGKILL to what is left after ``timeout`` (or at once on a
        second Ctrl-C); exit codes."""
        if self.pgid is not None and any(p.popen.poll() is None for p in self.procs):
            try:
                os.killpg(self.pgid, signal.SIGINT)
            except ProcessLookupError:
                pass
        end = time.monotonic() + timeout
        try:
            for p in self.procs:
                try:
                    p.popen.wait(max(0.1, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        except KeyboardInterrupt:
            pass  # asked again: stop waiting, kill below
        if any(p.popen.poll() is None for p in self.procs):
            try:
                os.killpg(self.pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            for p in self.procs:
                p.popen.wait()
        return {p.name: p.popen.returncode for p in self.procs}


@dataclass
class RunOutcome:
    code: int
    codes: dict
    message: str
    run_dir: Path
    bag: Path | None
    wall: float


def run_graph(controller: str, params: list[str], run_dir: Path, mode: str | None = None,
              duration: float | None = None, bag: Path | None = None,
              domain_id: int | None = None, progress=None, startup_timeout: float = 60.0,
              plant_overrides: dict | None = None, stop_timeout: float = 15.0) -> RunOutcome:
    """Plant, trajectory, controller (and recorder when ``bag``) as processes; wait for the end.

    ``progress(t_sim)`` is called as the plant reports its simulation time.  The outcome's code
    is 0 when the plant finished and every node stopped cleanly.
    """
    if controller not in names.CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; expected one of "
                         f"{', '.join(names.CONTROLLERS)}")
    files = []
    for f in params:
        files += ["--params-file", str(f)]
    env = node_env(domain_id)
    env["UW_GRAPH_RUN_DIR"] = str(Path(run_dir).resolve())   # lets tools find the graph's nodes
    graph = Graph(Path(run_dir), env)
    t0 = time.monotonic()
    # Per-run plant settings go in a node-specific overlay file: `-p` values count as '/**'
    # and would lose against the 'plant:' section of the parameter files.
    overlay = dict(plant_overrides or {})
    if mode:
        overlay["mode"] = mode
    if duration is not None:
        overlay["duration"] = float(duration)
    ready = ["/trajectory/ready", f"/{names.CONTROLLERS[controller]}/ready"]
    if bag is not None:
        overlay["startup_subscribers"] = 2      # the controller and the recorder
        ready.append("/recorder/ready")
    overlay["wait_for"] = ready
    graph.run_dir.mkdir(parents=True, exist_ok=True)
    overlay_file = graph.run_dir / "plant_overrides.yaml"
    overlay_file.write_text(yaml.safe_dump({"plant": {"ros__parameters": overlay}}))
    plant_p = ["--params-file", str(overlay_file)]
    message = ""
    try:
        if bag is not None:
            topics = names.topic_type_list(names.graph_topics(controller))
            rec_args = [*files, "-p", f"bag:={bag}", "-p",
                        "subscribe_at_start:=[" + ",".join(f"'{t}'" for t in topics) + "]"]
            rec = graph.start("recorder", "recorder", rec_args)
            if not graph.wait_for_log(rec, r"recording to", startup_timeout):
                raise _GraphError(rec, "the recorder did not start")
        graph.start("trajectory", "trajectory", files)
        graph.start(names.CONTROLLERS[controller], f"{controller}_controller", files)
        plant = graph.start("plant", "plant", [*files, *plant_p])
        pos = 0
        while plant.popen.poll() is None:
            bad = graph.failed()
            if bad is not None:
                raise _GraphError(bad, f"{bad.name} failed (exit {bad.popen.returncode})")
            if progress is not None:
                text = plant.log.read_text(errors="replace")
                for m in PROGRESS_RE.finditer(text, pos):
                    progress(float(m.group(1)))
                    pos = m.end()
            time.sleep(0.1)
        if plant.popen.returncode != 0:
            raise _GraphError(plant, f"plant failed (exit {plant.popen.returncode})")
        if progress is not None:
            for m in PROGRESS_RE.finditer(plant.log.read_text(errors="replace"), pos):
                progress(float(m.group(1)))
    except _GraphError as err:
        message = f"{err}\n--- last lines of {err.proc.log} ---\n{err.proc.tail()}"
    except KeyboardInterrupt:
        message = "interrupted"
    codes = graph.stop(stop_timeout)
    bad = {n: c for n, c in codes.items() if c != 0}
    if message == "interrupted" and bad:
        message += "; did not stop cleanly: " + ", ".join(f"{n} (exit {c})"
                                                          for n, c in bad.items())
    elif not message:
        if bad:
            name = next(iter(bad))
            proc = next(p for p in graph.procs if p.name == name)
            message = (f"{name} exited with {bad[name]} while stopping\n--- last lines of "
                       f"{proc.log} ---\n{proc.tail()}")
    code = 0 if not message else (130 if message.startswith("interrupted") else 1)
    return RunOutcome(code, codes, message, Path(run_dir), bag, time.monotonic() - t0)


class _GraphError(Exception):
    def __init__(self, proc: NodeProcess, message: str):
        super().__init__(message)
        self.proc = proc
