"""``uw-manipulator serve``: graphs started from a warm server are the same runs, end the same
way, and leave nothing behind; a server whose code differs is not used."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest
from sensor_msgs.msg import JointState

from conftest import REPO
from graphutil import CLI, Proc, catches, wait_until
from uw_manipulator import paths
from uw_manipulator.bag import read_metadata, read_run
from uw_manipulator.launcher import graph_processes

PAPER = str(REPO / "config" / "paper.yaml")


def children_of(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except OSError:
                pass
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


class Server:
    """A server of the test's own (a short socket path: Unix sockets allow 107 bytes), in a
    process group of its own; :meth:`close` ends it and anything it forked, by their ids."""

    def __init__(self, env: dict, cwd=None):
        self.dir = tempfile.mkdtemp(prefix="uws", dir="/tmp")
        self.socket = os.path.join(self.dir, "s.sock")
        self.log = Path(self.dir) / "serve.log"
        # ``cwd``: where its commands start from (``-m`` imports the package found there
        # first, and a server with another copy than the command's is refused).
        with open(self.log, "w") as fh:
            self.popen = subprocess.Popen([*CLI, "serve",
                                           "--socket", self.socket], env=env, stdout=fh,
                                          stderr=subprocess.STDOUT, start_new_session=True,
                                          cwd=cwd)
        assert wait_until(lambda: os.path.exists(self.socket), 120), self.log.read_text()
        # Its first handler and the processes waiting in it: ready when all are forked.
        assert wait_until(lambda: any(len(children_of(h)) == 4
                                      for h in children_of(self.popen.pid)), 60)

    def family(self) -> list[int]:
        out, todo = [], [self.popen.pid]
        while todo:
            kids = children_of(todo.pop())
            out += kids
            todo += kids
        return out

    def close(self) -> None:
        left = self.family()
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, signal.SIGKILL)
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.popen.wait()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def server(graph):
    s = Server(graph.env)
    graph.env["UW_MANIPULATOR_SERVER"] = s.socket
    try:
        yield s
    finally:
        s.close()


def test_a_run_from_the_server_equals_simulate_and_the_server_serves_the_next(graph, server,
                                                                            tmp_path):
    from test_graph import assert_equal_runs, offline

    for k in range(2):
        bag, logs = tmp_path / f"bag{k}", tmp_path / f"logs{k}"
        r = graph.cli("run", "--controller", "fsmc", "--params", PAPER, "--duration", "0.3",
                      "--bag", str(bag), "--log-dir", str(logs))
        assert r.returncode == 0, r.stdout + r.stderr
        assert "start without it" not in r.stderr
        # Forked by the server's handler (the launcher notes those processes) ...
        assert len((logs / "processes").read_text().split("\n")) >= 5
        assert read_metadata(bag)["custom_data"]["lost_messages_total"] == "0"
        # ... the same run, to the bit, and nothing of it left.
        assert_equal_runs(read_run(bag), offline("fsmc", [PAPER], 0.3))
        assert wait_until(lambda: not graph_processes(logs), 10), graph_processes(logs)
    assert server.popen.poll() is None


def test_the_server_ends_with_sigterm_and_takes_its_waiting_processes(server):
    waiting = server.family()
    assert len(waiting) == 5                  # a handler and its four waiting processes
    os.killpg(server.popen.pid, signal.SIGTERM)
    assert server.popen.wait(30) == 0
    assert not os.path.exists(server.socket)
    assert wait_until(lambda: not any(alive(p) for p in waiting), 20), \
        [p for p in waiting if alive(p)]


def test_a_killed_command_takes_its_graph_with_it(graph, server, tmp_path):
    logs = tmp_path / "logs"
    p = subprocess.Popen([*CLI, "run", "--controller",
                          "smc", "--no-bag", "--params", PAPER, "--duration", "0", "--log-dir",
                          str(logs)], env=graph.env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    (tmp_path / "cli.log").write_text("")
    graph.procs.append(Proc(p, tmp_path / "cli.log"))
    graph.probe().wait_for_messages("/joint_states", JointState)
    nodes = graph_processes(logs)
    assert len(nodes) == 4, nodes             # handler, plant, trajectory, controller
    p.kill()
    p.wait(10)
    assert wait_until(lambda: not graph_processes(logs), 30), graph_processes(logs)
    assert server.popen.poll() is None        # the server goes on


def test_a_server_with_other_code_is_refused_and_not_used(graph, server, tmp_path):
    """The real server refuses a hello with another signature; a launcher refused runs the
    graph from a zygote of its own (a fake server here, answering as a stale one does)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.connect(server.socket)
        s.sendall(json.dumps({"hello": "another build"}).encode() + b"\n")
        reply = json.loads(s.makefile().readline())
    assert "code differs" in reply["error"]

    fake = os.path.join(server.dir, "fake.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(fake)
    listener.listen(1)

    def answer():
        conn, _ = listener.accept()
        conn.makefile().readline()
        conn.sendall(b'{"error": "server at fake: its code differs"}\n')
        conn.close()
    t = threading.Thread(target=answer, daemon=True)
    t.start()
    graph.env["UW_MANIPULATOR_SERVER"] = fake
    logs = tmp_path / "logs"
    r = graph.cli("run", "--controller", "smc", "--no-bag", "--params", PAPER, "--duration",
                  "0.05", "--log-dir", str(logs))
    listener.close()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "its code differs; the nodes start without it" in r.stderr
    assert not (logs / "processes").exists()


def test_which_socket_a_command_tries(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert paths.default_server_socket() == str(tmp_path / "uw_manipulator" / "server.sock")
    env = {"XDG_RUNTIME_DIR": str(tmp_path)}
    assert paths.server_socket({**env, "UW_MANIPULATOR_SERVER": ""}) is None
    assert paths.server_socket({**env, "UW_MANIPULATOR_SERVER": "/x.sock"}) == "/x.sock"
    assert paths.server_socket(env) is None              # nothing listens at the default
    (tmp_path / "uw_manipulator").mkdir()
    (tmp_path / "uw_manipulator" / "server.sock").write_text("")
    assert paths.server_socket(env) == paths.default_server_socket()


def test_the_signature_follows_the_code_and_the_rmw(monkeypatch):
    a = paths.code_signature()
    assert a == paths.code_signature()
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    assert paths.code_signature() != a


def test_two_graphs_at_once_from_the_server(graph, server, tmp_path):
    """Two commands at once (two terminals; ``paper --jobs 2`` does the same): the first graph
    takes the ready handler, the second one made on the spot; both are the same run as
    offline, recorded whole, each on its own domain."""
    from graphutil import next_domains
    from test_graph import assert_equal_runs, offline

    first = next_domains(2)
    procs = []
    for k in range(2):
        (tmp_path / f"cli{k}.log").write_text("")
        p = subprocess.Popen([*CLI, "run", "--controller",
                              "fsmc", "--params", PAPER, "--duration", "0.3", "--bag",
                              str(tmp_path / f"bag{k}"), "--log-dir", str(tmp_path / f"logs{k}")],
                             env=dict(graph.env, ROS_DOMAIN_ID=str(first + k)),
                             start_new_session=True, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        graph.procs.append(Proc(p, tmp_path / f"cli{k}.log"))
        procs.append(p)
    want = offline("fsmc", [PAPER], 0.3)
    for k, p in enumerate(procs):
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, out + err
        assert "start without it" not in err
        # Forked by a handler of the server (the launcher notes those processes).
        assert len((tmp_path / f"logs{k}" / "processes").read_text().split("\n")) >= 5
        assert read_metadata(tmp_path / f"bag{k}")["custom_data"]["lost_messages_total"] == "0"
        assert_equal_runs(read_run(tmp_path / f"bag{k}"), want)
    assert server.popen.poll() is None


def test_simulate_runs_in_the_server_with_the_same_output_and_exit_codes(graph, tmp_path):
    """`simulate` is run by a process of the server: the same file to the byte, the same
    printout, errors and exit codes on the command's own streams, relative paths from the
    command's directory (the server started elsewhere)."""
    (tmp_path / "elsewhere").mkdir()
    server = Server(graph.env, cwd=tmp_path / "elsewhere")
    try:
        check_simulate(graph, server, tmp_path)
    finally:
        server.close()


def check_simulate(graph, server, tmp_path):
    outs = {}
    for where in (server.socket, ""):
        graph.env["UW_MANIPULATOR_SERVER"] = where
        out = tmp_path / f"run{bool(where)}.csv"
        r = graph.cli("simulate", "--controller", "smc", "--params", PAPER, "--duration", "0.5",
                      "--out", out.name, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "running without it" not in r.stderr
        outs[bool(where)] = (r.stdout.split(" in ")[0], out.read_bytes())
        bad = graph.cli("simulate", "--controller", "smc", "--duration", "-1", cwd=tmp_path)
        assert bad.returncode == 1 and "--duration must be > 0 s" in bad.stderr, bad.stderr
    assert "running `simulate --controller smc" in server.log.read_text()
    assert outs[True][1] == outs[False][1]
    assert outs[True][0] == outs[False][0]          # "smc: 500 steps of 1 ms"
    assert server.popen.poll() is None


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_a_killed_simulate_client_interrupts_its_command(graph, tmp_path):
    """A `simulate` whose launcher is killed (kill -9: no Ctrl-C to forward) is interrupted
    in the server as by a Ctrl-C, inside its compiled loop, instead of running to its end (a
    run of 10,000 s here: a minute or more)."""
    (tmp_path / "elsewhere").mkdir()
    # Started outside the checkout: it then imports the installed copy, as the command does.
    server = Server(graph.env, cwd=tmp_path / "elsewhere")
    graph.env["UW_MANIPULATOR_SERVER"] = server.socket
    try:
        check_killed_simulate(graph, server, tmp_path)
    finally:
        server.close()


def check_killed_simulate(graph, server, tmp_path):
    p = subprocess.Popen([*CLI, "simulate", "--controller",
                          "smc", "--params", PAPER, "--duration", "10000"], env=graph.env,
                         cwd=tmp_path, start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    (tmp_path / "cli.log").write_text("")
    graph.procs.append(Proc(p, tmp_path / "cli.log"))

    def computing():
        for pid in children_of(server.popen.pid):
            try:
                if os.readlink(f"/proc/{pid}/cwd") == str(tmp_path) and cpu_seconds(pid) > 0.5:
                    return pid
            except OSError:
                pass
        return None
    assert wait_until(computing, 60), server.log.read_text()
    command = computing()
    p.kill()
    p.wait(10)
    assert wait_until(lambda: not alive(command), 30), \
        f"the command ran on: {cpu_seconds(command):.1f} s of CPU"
    assert server.popen.poll() is None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("delay", [0.3, 3.0])
def test_a_waiting_process_stopped_before_its_request_exits_0(sig, delay):
    """A graph's process handed over while it is still importing (or stopped while it waits):
    a stop is a clean exit 0, as in a node's own start-up imports."""
    code = ("import os\nfrom uw_manipulator.nodes import _server\nr, w = os.pipe()\n"
            "_server._waiting_node(r)\n")
    p = subprocess.Popen([sys.executable, "-P", "-c", code], start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        import time
        # Once our entry point has taken the signals (SIGTERM caught: Python's own start-up
        # before that is out of our hands), in its imports (0.3 s) or waiting on its pipe (3 s).
        assert wait_until(lambda: p.poll() is not None or catches(p.pid, signal.SIGTERM), 30)
        time.sleep(delay)
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 0, err.decode(errors="replace")
