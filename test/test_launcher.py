"""The launcher: node processes forked from a warm zygote, their exit codes, the stop order."""

import signal
import time

from uw_manipulator import names
from graphutil import next_domain
from uw_manipulator.launcher import Graph, Zygote, node_env


def test_forked_nodes_are_processes_of_their_own_with_their_exit_codes(tmp_path):
    """Each child runs the node's entry point in a process of its own: --help exits 0 there,
    an unknown executable 1; the zygote reports both and leaves after its last child."""
    z = Zygote(tmp_path, node_env(None), None)
    try:
        ok = z.request("plant", "plant", ["--help"], tmp_path / "plant.log")
        bad = z.request("bogus", "no_such_node", [], tmp_path / "bogus.log")
        z.close_requests()
        assert ok.wait(120) == 0 and bad.wait(120) == 1
        assert ok.pid not in (None, bad.pid, z.popen.pid)
        assert z.popen.wait(30) == 0
    finally:
        if z.popen.poll() is None:
            z.popen.kill()
    assert "usage: ros2 run uw_manipulator plant" in (tmp_path / "plant.log").read_text()
    assert "No module named 'uw_manipulator.nodes.no_such_node'" in (
        tmp_path / "bogus.log").read_text()


def test_a_forked_run_gives_every_node_its_log_and_exit_code(tmp_path):
    """A whole run through the zygote: every node ends by itself with 0."""
    from conftest import REPO
    from uw_manipulator.launcher import run_graph

    out = run_graph("smc", [str(REPO / "config" / "paper.yaml")], tmp_path / "run",
                    duration=0.05, domain_id=next_domain())
    assert out.code == 0, out.message
    assert set(out.codes) == {"plant", "trajectory", "smc_controller"}
    assert all(c == 0 for c in out.codes.values())
    assert "finished: mode=lockstep, steps=50" in (tmp_path / "run" / "plant.log").read_text()


def test_a_stop_signals_the_nodes_in_stop_order(tmp_path, monkeypatch):
    """SIGINT to one node at a time, plant first, recorder last."""
    sent = []

    class Fake:
        def __init__(self, name):
            self.name, self.returncode, self.pid = name, None, 1

        def poll(self):
            return self.returncode

        def send_signal(self, sig):
            sent.append((self.name, sig))
            self.returncode = 0

        def wait(self, timeout=None):
            return self.returncode

    from uw_manipulator.launcher import NodeProcess
    g = Graph(tmp_path, {})
    for n in ("recorder", "trajectory", "fsmc_controller", "plant"):
        g.procs.append(NodeProcess(n, Fake(n), tmp_path / f"{n}.log"))
    g.stop(5)
    assert [n for n, _ in sent] == ["plant", "trajectory", "fsmc_controller", "recorder"]
    assert {s for _, s in sent} == {signal.SIGINT}
    assert [names.stop_rank(n) for n, _ in sent] == sorted(names.stop_rank(n) for n, _ in sent)


def test_nodes_run_the_package_the_command_runs_not_one_in_the_working_directory(tmp_path,
                                                                               monkeypatch):
    """A graph started from a directory that holds another ``uw_manipulator`` (a checkout of
    this repository, say) runs the nodes of the package the launcher itself imported: ``-m``
    alone would put the working directory first on the nodes' sys.path."""
    from conftest import REPO
    from uw_manipulator.launcher import run_graph

    decoy = tmp_path / "decoy" / "uw_manipulator"
    (decoy / "nodes").mkdir(parents=True)
    (decoy / "__init__.py").write_text("raise SystemExit('the decoy package was imported')\n")
    (decoy / "nodes" / "__init__.py").write_text("")
    monkeypatch.chdir(decoy.parent)
    out = run_graph("smc", [str(REPO / "config" / "paper.yaml")], tmp_path / "run",
                    duration=0.05, domain_id=next_domain())
    assert out.code == 0, out.message
    assert all(c == 0 for c in out.codes.values()), out.codes


def test_an_interrupted_run_stops_its_nodes_before_its_watcher_leaves(tmp_path):
    """Ctrl-C while the graph steps: the nodes get their SIGINT first, the watcher closes once
    they are gone (its close waits up to 2 s for that; in the other order every interrupted
    run stepped on through that wait)."""
    import threading

    from conftest import REPO
    from uw_manipulator.launcher import run_graph

    stop = threading.Event()
    seen = {}

    class Watcher:
        def __init__(self, graph):
            self.graph = graph

        def spin_once(self, dt):
            if (self.graph.run_dir / "plant.log").read_text().count("stepping"):
                stop.set()                  # the plant steps: interrupt, as Ctrl-C does
            time.sleep(dt)

        def close(self):
            seen["running at close"] = [p.name for p in self.graph.running()]

    out = run_graph("smc", [str(REPO / "config" / "paper.yaml")], tmp_path / "run",
                    duration=0.0, domain_id=next_domain(), monitor=Watcher, stop=stop)
    assert out.code == 130, out.message
    assert seen == {"running at close": []}
    assert all(c == 0 for c in out.codes.values()), out.codes


def test_a_ctrl_c_as_the_zygote_starts_leaves_no_process_behind(tmp_path, monkeypatch):
    """A SIGINT that arrives the moment the zygote's process exists (the soak found one at
    0.29 s) is taken once the launcher knows the zygote: the run ends with 130 and the zygote
    has been reaped.  Before, the KeyboardInterrupt landed inside Zygote() and nobody reaped
    the process it had just started."""
    import subprocess
    import threading

    from conftest import REPO
    from uw_manipulator import launcher

    made = []
    real_popen = subprocess.Popen

    def popen_then_interrupt(*args, **kwargs):
        made.append(real_popen(*args, **kwargs))
        # As a Ctrl-C right after the fork would; to the main thread, as the CLI's one thread
        # takes it (a signal to the process could go to pytest-xdist's receiving thread,
        # which does not hold it).
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
        return made[-1]

    assert threading.current_thread() is threading.main_thread()
    monkeypatch.setenv("UW_MANIPULATOR_SERVER", "")     # a zygote of our own, not a server's
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    monkeypatch.setattr(launcher.subprocess, "Popen", popen_then_interrupt)
    try:
        out = launcher.run_graph("smc", [str(REPO / "config" / "paper.yaml")],
                                 tmp_path / "run", duration=0.05, domain_id=next_domain())
        assert out.code == 130, out.message
        assert len(made) == 1
        assert made[0].poll() is not None, "the zygote was left running"
        # Held until every node was asked for: each is known, and ends without failing.
        assert set(out.codes) == {"plant", "trajectory", "smc_controller"}, out.codes
        assert all(c == 0 for c in out.codes.values()), out.codes
    finally:
        signal.signal(signal.SIGINT, old)
        for p in made:
            if p.poll() is None:
                p.kill()
                p.wait()


def test_reaping_a_zygote_never_told_the_requests_had_ended_does_not_kill_it(tmp_path):
    """A graph interrupted before it told its zygote there were no more requests: reaping
    it says so, and the zygote leaves by itself (exit 0) instead of being killed after the
    reaping's timeout."""
    graph = Graph(tmp_path, node_env(None))
    graph.zygote = Zygote(tmp_path, graph.env, None)
    try:
        graph.reap_zygote(timeout=60.0)
        assert graph.zygote.popen.returncode == 0
    finally:
        if graph.zygote.popen.poll() is None:
            graph.zygote.popen.kill()
