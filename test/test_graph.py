"""The ROS 2 graph with real node processes (launch_testing style, pytest).

Every test waits on events (messages, latched flags, exit codes), each process is ended by its
id at the end (graphutil.GraphHarness), and each test has its own ROS domain.
"""

import json
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from conftest import REPO
from graphutil import CLI, Proc, catches, wait_until
from uw_manipulator import config, graphspec, names
from uw_manipulator.bag import read_metadata, read_run
from uw_manipulator.launcher import graph_processes
from uw_manipulator.simulator import simulate

PAPER = str(REPO / "config" / "paper.yaml")
FAST = str(REPO / "config" / "fast.yaml")


def offline(kind, files, duration):
    f = config.load_yaml(files)
    pp = config.node_params(f, "plant")
    return simulate(config.build_plant(pp), config.build_controller(
        kind, config.node_params(f, config.CONTROLLER_NODES[kind])),
        config.build_trajectory(config.node_params(f, "trajectory")), dt=pp["dt"],
        duration=duration, substeps=pp["substeps"] or None, x0=config.initial_state(pp))


def assert_equal_runs(got, want):
    assert len(got.t) == len(want.t)
    for name in ("t", "q", "dq", "qd", "dqd", "ddqd", "tau"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    for name in ("s", "sdot", "tau_eq", "tau_sw"):
        np.testing.assert_array_equal(got.internals[name], want.internals[name], err_msg=name)


def hand_made_graph(graph, tmp_path, kind="fsmc", duration=0.3, bag=None, plant_params=None):
    """Trajectory, controller, plant (and recorder) started one by one, as a user would with
    ``ros2 run``, with the per-run overlay ``uw-manipulator run`` writes (``plant_params`` in
    it: rcl gives that node-specific section precedence over ``-p``)."""
    ov = graphspec.overlay(kind, duration=duration, bag=bag, plant=plant_params)
    overlay = graphspec.write_overlay(tmp_path / f"overlay_{len(graph.procs)}.yaml", ov)
    procs = {}
    for name, exe in graphspec.graph_nodes(kind, record=bag is not None):
        own = ["--params-file", str(overlay)] if name in ov else []
        procs[name] = graph.node(exe, "--params-file", PAPER, *own)
    return procs


@pytest.mark.parametrize("kind,files,duration", [("fsmc", [PAPER], 1.0),
                                                 ("smc", [PAPER, FAST], 0.2)])
def test_lockstep_equals_offline_bit_for_bit(graph, tmp_path, kind, files, duration):
    bag = tmp_path / "bag"
    args = ["run", "--controller", kind, "--bag", str(bag), "--duration", str(duration)]
    for f in files:
        args += ["--params", f]
    r = graph.cli(*args)
    assert r.returncode == 0, r.stdout + r.stderr
    got, want = read_run(bag), offline(kind, files, duration)
    assert len(want.t) == round(duration / want.meta["dt"])
    assert_equal_runs(got, want)
    assert read_metadata(bag)["custom_data"]["lost_messages_total"] == "0"


def test_a_finished_run_ends_every_node_by_itself(graph, tmp_path):
    """INTERFACES: a run that reaches the plant's duration ends in order, no signal needed:
    the plant announces it on plant/finished, every node exits 0, the bag is complete."""
    bag = tmp_path / "bag"
    procs = hand_made_graph(graph, tmp_path, duration=0.3, bag=bag)
    for name, p in procs.items():
        assert p.wait(120) == 0, f"{name}: {p.text()}"
    assert "the plant finished its run" in procs["fsmc_controller"].text()
    meta = read_metadata(bag)
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert counts["/joint_states"] == counts["/effort_controller/commands"] == 300
    assert counts["/plant/finished"] == 1
    assert meta["custom_data"]["lost_messages_total"] == "0"


@pytest.mark.parametrize("exe,arg,words", [
    ("plant", "dt:=-1.0", "'dt' = -1.0"),
    ("plant", "mode:=fast", "'mode' = 'fast'"),
    ("fsmc_controller", "kp:=[1.0]", "'kp' = [1.0]"),
    ("smc_controller", "epsilon:=[1.0,nan]", "'epsilon'"),
    ("trajectory", "preset:=circle", "'preset' = 'circle'"),
    ("recorder", "compression:=rar", "'compression' = 'rar'"),
    ("trajectory", "nice:=20", "'nice' = 20"),
])
def test_bad_parameter_exits_1_with_message(graph, exe, arg, words):
    p = graph.node(exe, "-p", arg)
    assert p.wait(60) == 1
    text = p.text()
    assert words in text and "expected" in text, text


@pytest.mark.parametrize("exe", ["trajectory", "recorder"])
def test_a_node_lowers_its_priority_by_nice_once_up(graph, tmp_path, exe):
    """`nice` is added to the process's niceness after start-up (the imports and participant
    at full priority), and stays so while the node runs."""
    import os

    from graphutil import wait_until

    args = ["-p", "nice:=7"] + (["-p", f"bag:={tmp_path / 'bag'}"] if exe == "recorder" else [])
    p = graph.node(exe, *args)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    def threads():
        """Niceness of each thread (Linux: per thread; Fast DDS's as well as the main one)."""
        task = f"/proc/{p.popen.pid}/task"
        out = {}
        for t in (os.listdir(task) if os.path.isdir(task) else []):
            try:
                out[t] = os.getpriority(os.PRIO_PROCESS, int(t))
            except ProcessLookupError:
                pass                      # ended meanwhile
        return out

    def lowered():
        # Thread by thread: the node sets them one after the other (a loaded machine can
        # preempt it in between), so wait for all of them rather than for the main thread.
        seen = threads()
        return len(seen) > 3 and set(seen.values()) == {base + 7}

    assert wait_until(lambda: p.popen.poll() is None and p.popen.pid is not None
                      and lowered(), 60), (threads() if p.popen.pid else None, p.text())
    assert p.popen.poll() is None


@pytest.mark.parametrize("args,words", [
    (["-p", f"bag:={PAPER}/bag"], "is not a directory"),          # parent is a file
    (["-p", "min_free_mb:=1048576"], "MiB free"),                   # disk "full"
])
def test_unusable_bag_location_is_a_startup_error(graph, tmp_path, args, words):
    if "min_free_mb" in args[1]:
        args = args + ["-p", f"bag:={tmp_path / 'bag'}"]
    p = graph.node("recorder", *args)
    assert p.wait(60) == 1
    assert "cannot create bag" in p.text() and words in p.text(), p.text()
    assert not (tmp_path / "bag").exists()


def test_missing_controller_ends_plant_with_error(graph):
    graph.node("trajectory")
    plant = graph.node("plant", "-p", "startup_timeout:=2.0")
    assert plant.wait(60) == 1
    assert "no controller publishes on /effort_controller/commands" in plant.text()


def test_missing_reference_ends_plant_with_error(graph):
    graph.node("fsmc_controller")
    plant = graph.node("plant", "-p", "startup_timeout:=2.0")
    assert plant.wait(60) == 1
    assert "no trajectory publishes on /reference_trajectory" in plant.text()


def test_controller_stops_replying_ends_plant_within_timeout(graph):
    ctrl = graph.node("smc_controller")
    graph.node("trajectory")
    plant = graph.node("plant", "-p", "command_timeout:=1.0", "-p", "duration:=0.0",
                       "-p", "publish_markers:=false")
    graph.probe().wait_for_messages("/joint_states", JointState)
    # Frozen, not killed: its process lives, so the plant waits for its acknowledgement (8 s)
    # unless asked to stop, as a user would with Ctrl-C (a killed one's: test_peers).
    ctrl.signal(signal.SIGSTOP)
    assert plant.wait_for(r"within command_timeout=1\.0 s", 30), plant.text()
    plant.signal(signal.SIGINT)
    assert plant.wait(30) == 1
    ctrl.signal(signal.SIGKILL)
    # The frozen controller's state reader is among them (a live one, the trajectory's /clock
    # reader under load, may miss the 0.2 s the plant still gives once asked to stop).
    m = re.search(r"not acknowledged by every subscriber \(asked to stop meanwhile\): (.*)",
                  plant.text())
    assert m and "/joint_states" in m.group(1).split(", "), plant.text()


def test_a_plant_asked_for_a_stats_reader_steps_only_once_one_is_matched(graph):
    """``stats_subscribers`` (what ``run`` sets for its progress monitor): no reader of
    ``/plant/stats``, no step and a start-up error naming the topic; with one, the run goes
    ahead (the same trajectory and controller: they serve a restarted plant) and that reader
    gets the final statistics (every step), the line ``run`` prints."""
    from diagnostic_msgs.msg import DiagnosticStatus

    graph.node("trajectory")
    graph.node("smc_controller")
    plant = graph.node("plant", "-p", "stats_subscribers:=1", "-p", "startup_timeout:=3.0",
                       "-p", "duration:=0.05")
    assert plant.wait(60) == 1
    assert "0 of 1 expected subscribers on /plant/stats" in plant.text(), plant.text()
    assert "stepping" not in plant.text()

    probe = graph.probe()
    probe.subscribe("/plant/stats", DiagnosticStatus, latched=True)
    plant = graph.node("plant", "-p", "stats_subscribers:=1", "-p", "duration:=0.05")
    assert plant.wait(60) == 0, plant.text()
    probe.drain()
    last = {kv.key: kv.value for kv in probe.received["/plant/stats"][-1].values}
    assert last["steps"] == "50", last


def test_second_controller_ends_plant_with_error(graph):
    graph.node("trajectory")
    graph.node("smc_controller")
    graph.node("fsmc_controller")
    plant = graph.node("plant", "-p", "duration:=0.0", "-p", "startup_timeout:=30.0")
    assert plant.wait(60) == 1
    assert ("2 publishers on /effort_controller/commands (/fsmc_controller, /smc_controller); "
            "lockstep needs exactly one controller (another graph may share ROS_DOMAIN_ID "
            f"{graph.domain}" in plant.text()), plant.text()
    assert "graph complete, stepping" not in plant.text()      # it never started


def test_a_stepping_plant_takes_only_its_own_controllers_commands(graph, tmp_path):
    """Another graph's trajectory and controller, started by hand beside a stepping graph (its
    plant would refuse itself), answer our states for a moment: the plant drops their
    commands (they do not continue its controller's sequence numbers), steps on, and every
    state equals ``simulate``'s to the bit; gone again within the grace, they end nothing.
    It had died at once of "2 publishers on /effort_controller/commands", and in between
    stepped once per command, from both."""
    from diagnostic_msgs.msg import DiagnosticStatus

    probe = graph.probe()
    probe.subscribe("/joint_states", JointState)
    probe.subscribe("/plant/stats", DiagnosticStatus, latched=True)
    # The plant waits for the probe (controller, recorder, probe): it sees every state.
    # A grace (for a second controller) longer than the 2 s default: the other graph's nodes
    # must start, answer and leave within it, which a loaded machine may stretch.
    bag = tmp_path / "bag"
    procs = hand_made_graph(graph, tmp_path, duration=0.0, bag=bag,
                            plant_params={"startup_subscribers": 3, "controller_grace": 30.0})
    probe.wait_for_messages("/joint_states", JointState)
    others = [graph.node(exe, "--params-file", PAPER, "-r", f"__node:={exe}_b")
              for exe in ("trajectory", "smc_controller")]
    # Once the other controller has answered one of our states (the plant says it dropped it:
    # this probe, an older participant, discovers the newcomers' writers only seconds later),
    # it leaves.  Spun all along: the probe's history (1,000) holds one second of states.
    got = probe.received
    assert probe.spin_until(lambda: "dropped a command" in procs["plant"].text(), 60), \
        graph.logs()
    for p in others:
        p.signal(signal.SIGINT)
    assert probe.spin_until(lambda: all(p.popen.poll() is not None for p in others), 60)
    assert [p.popen.returncode for p in others] == [0, 0], [p.text() for p in others]
    n = len(got["/joint_states"])
    probe.wait_for_messages("/joint_states", JointState, n + 200)
    assert procs["plant"].popen.poll() is None, procs["plant"].text()

    def dropped():
        last = {kv.key: kv.value for kv in got["/plant/stats"][-1].values} \
            if got["/plant/stats"] else {}
        return int(last.get("dropped_commands", 0))
    assert probe.spin_until(lambda: dropped() > 0, 30), procs["plant"].text()
    for p in procs.values():
        p.signal(signal.SIGINT)
    for name, p in procs.items():
        assert p.wait(60) == 0, f"{name}: {p.text()}"
    probe.drain()
    got = probe.received["/joint_states"]
    want = offline("fsmc", [PAPER], len(got) * 1e-3)
    np.testing.assert_array_equal([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                                   for m in got], np.round(want.t * 1e9).astype(int))
    np.testing.assert_array_equal([m.position for m in got], want.q)
    np.testing.assert_array_equal([m.velocity for m in got], want.dq)
    # The bag holds the other controller's commands too: it is marked so (two writers; the
    # other's name only if discovery told it before that node left).
    mixed = json.loads(read_metadata(bag)["custom_data"]["mixed_sources"])
    assert list(mixed) == ["/effort_controller/commands"], mixed
    writers = mixed["/effort_controller/commands"]
    assert len(writers) == 2 and "/fsmc_controller" in writers, mixed


def steps_on_then_stops_cleanly(probe, procs):
    """The graph that was there first still steps (100 more states), and a SIGINT ends every
    node of it with 0."""
    n = len(probe.received["/joint_states"])
    probe.wait_for_messages("/joint_states", JointState, n + 100)
    for p in procs.values():
        p.signal(signal.SIGINT)
    for name, p in procs.items():
        assert p.wait(60) == 0, f"{name}: {p.text()}"


def test_a_second_graph_on_the_domain_is_refused_not_mixed_in(graph, tmp_path):
    """A plant started by hand beside a running graph ends with exit 1 naming the other
    plant; the graph that was there first goes on, and its recorder marks the bag."""
    bag = tmp_path / "bag"
    procs = hand_made_graph(graph, tmp_path, duration=0.0, bag=bag)
    probe = graph.probe()
    probe.wait_for_messages("/joint_states", JointState)
    intruder = graph.node("plant", "-p", "duration:=0.0")
    assert intruder.wait(60) == 1
    text = intruder.text()
    assert ("/plant also publishes /clock" in text or "/plant also publishes /joint_states"
            in text) and "another graph shares ROS_DOMAIN_ID" in text, text
    steps_on_then_stops_cleanly(probe, procs)


def test_a_second_run_on_the_domain_is_refused_before_any_node_starts(graph, tmp_path):
    """Two ``uw-manipulator run`` on one ROS domain: the second stops at once (exit 1, the
    first's pid named) without starting a node or making its bag, and the first run is not
    touched: it steps on, and what it recorded equals ``simulate`` to the bit.  Before the
    domain was claimed, the second's plant could step before discovery showed it the first
    plant, and the first plant died of the second's controller ("2 publishers on
    /effort_controller/commands")."""
    first_bag, second_bag = tmp_path / "first", tmp_path / "second"
    log = tmp_path / "first.log"
    with open(log, "w") as fh:
        first = Proc(subprocess.Popen(
            [*CLI, "run", "--controller", "fsmc", "--params", PAPER, "--duration", "0",
             "--bag", str(first_bag)], stdout=fh, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=graph.env, start_new_session=True), log)
    graph.procs.append(first)
    probe = graph.probe()
    probe.wait_for_messages("/joint_states", JointState)
    second = graph.cli("run", "--controller", "smc", "--params", PAPER, "--duration", "1",
                       "--bag", str(second_bag))
    assert second.returncode == 1, second.stdout + second.stderr
    assert (f"another uw-manipulator graph (pid {first.popen.pid}: uw-manipulator run "
            f"--controller fsmc) runs on ROS_DOMAIN_ID {graph.env['ROS_DOMAIN_ID']}"
            in second.stderr), second.stderr
    assert not second_bag.exists()
    n = len(probe.received["/joint_states"])
    probe.wait_for_messages("/joint_states", JointState, n + 100)
    first.signal(signal.SIGINT)
    assert first.wait(60) == 130, first.text()
    got = read_run(first_bag)
    rows = len(got.t) - 1            # the last state's command may not have been recorded
    assert rows > 100
    want = offline("fsmc", [PAPER], len(got.t) * 1e-3)
    for name in ("t", "q", "dq", "qd", "dqd", "ddqd", "tau"):
        np.testing.assert_array_equal(getattr(got, name)[:rows], getattr(want, name)[:rows],
                                      err_msg=name)


def test_a_graph_held_for_its_recorder_is_not_taken_for_the_newcomer(graph, tmp_path):
    """The first graph's plant is held for its frozen recorder (its ticks stop at about
    max_recorder_lag steps) when a second plant starts: ticks alone would make the held one
    look younger.  The second plant is refused; the first survives and steps on once its
    recorder is thawed."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock

    bag = tmp_path / "bag"
    procs = hand_made_graph(graph, tmp_path, duration=0.0, bag=bag,
                            plant_params={"command_timeout": 120.0})
    probe = graph.probe()
    probe.subscribe("/diagnostics", DiagnosticArray)
    probe.wait_for_messages("/joint_states", JointState)
    probe.wait_for_messages("/recorder/recorded", Clock, latched=True)
    procs["recorder"].signal(signal.SIGSTOP)
    try:
        assert probe.spin_until(lambda: any(
            st.name == "plant: recorder" and "waits for the recorder" in st.message
            for arr in probe.received["/diagnostics"] for st in arr.status), 60)
        intruder = graph.node("plant", "-p", "duration:=0.0")
        assert intruder.wait(60) == 1, intruder.text()
        assert "another graph shares ROS_DOMAIN_ID" in intruder.text(), intruder.text()
        assert procs["plant"].popen.poll() is None, procs["plant"].text()
    finally:
        procs["recorder"].signal(signal.SIGCONT)
    steps_on_then_stops_cleanly(probe, procs)


def test_a_second_plants_first_tick_and_state_do_not_restart_the_graph(graph):
    """While the graph's plant is there, a tick and a state of t=0 from a second publisher
    (another graph's plant, before it refuses itself) are ignored, not taken for our plant
    started again: a 1-in-25 failure of the test above, whose first graph never stepped again
    after the newcomer's first step had reset its trajectory and controller."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from uw_manipulator.nodes._common import DATA_QOS

    traj = graph.node("trajectory", "--params-file", PAPER)
    ctrl = graph.node("smc_controller", "--params-file", PAPER)
    ours, other = graph.probe("ours"), graph.probe("other")
    ours.subscribe("/effort_controller/commands", Float64MultiArray)

    def publishers(probe):
        return (probe.node.create_publisher(Clock, "/clock", DATA_QOS),
                probe.node.create_publisher(JointState, "/joint_states", DATA_QOS))

    def matched(pubs):
        return all(p.get_subscription_count() >= 1 for p in pubs)

    def step(pubs, t_ns: int) -> None:
        stamp = Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        pubs[0].publish(Clock(clock=stamp))
        js = JointState(name=["joint1", "joint2"], position=[0.1, 0.2], velocity=[0.0, 0.0])
        js.header.stamp = stamp
        pubs[1].publish(js)

    mine = publishers(ours)
    assert ours.spin_until(lambda: matched(mine), 60)
    ours.wait_ready("/trajectory/ready")
    ours.wait_ready("/smc_controller/ready")
    step(mine, 200_000_000)         # our plant's step at t = 0.2 s: answered
    ours.wait_for_messages("/effort_controller/commands", Float64MultiArray, 1)
    # The other plant appears, sends its first step and refuses itself, all within the 2 s
    # for which the nodes bear a second publisher (SOLE_SOURCE_GRACE_S).
    theirs = publishers(other)
    assert other.spin_until(lambda: matched(theirs), 60)
    step(theirs, 0)
    assert wait_until(lambda: "ignored a tick" in traj.text()
                      and "ignored a state" in ctrl.text(), 30), traj.text() + ctrl.text()
    for pub in theirs:
        other.node.destroy_publisher(pub)
    step(mine, 201_000_000)         # ours goes on, and is answered
    ours.wait_for_messages("/effort_controller/commands", Float64MultiArray, 2)
    assert "went back" not in traj.text() + ctrl.text(), traj.text() + ctrl.text()
    assert traj.popen.poll() is None and ctrl.popen.poll() is None, traj.text() + ctrl.text()


def test_the_recorder_marks_a_bag_with_two_sources_of_clock(graph, tmp_path):
    from rosgraph_msgs.msg import Clock

    from uw_manipulator.nodes._common import DATA_QOS

    bag = tmp_path / "mixed"
    rec = graph.node("recorder", "-p", f"bag:={bag}", "-p", "discovery_period:=0.05",
                     "-p", "stats_period:=0.1",
                     "-p", "subscribe_at_start:=['/clock=rosgraph_msgs/msg/Clock']")
    probes = [graph.probe("one"), graph.probe("two")]
    pubs = [p.node.create_publisher(Clock, "/clock", DATA_QOS) for p in probes]
    assert probes[0].spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 60)
    for k, pub in enumerate(pubs):
        pub.publish(Clock(clock=Time(sec=k)))
    probes[0].wait_ready("/recorder/ready")
    # The recorder looks at the graph every 50 ms; its stats name a topic's sources once
    # discovery has told it both (a node's name may come after its writer).
    from diagnostic_msgs.msg import DiagnosticStatus
    stats = probes[0].received.setdefault("/recorder/stats", [])
    probes[0].subscribe("/recorder/stats", DiagnosticStatus, latched=True)
    assert probes[0].spin_until(lambda: any(
        (kv.key, kv.value) == ("/clock sources", "/one, /two")
        for st in stats for kv in st.values), 60), [list(st.values) for st in stats[-1:]]
    rec.signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.text()
    assert "WARNING: several publishers on /clock" in rec.text(), rec.text()
    assert json.loads(read_metadata(bag)["custom_data"]["mixed_sources"])["/clock"] == [
        "/one", "/two"]


def test_a_controller_fed_by_two_plants_stops(graph):
    """States from two publishers: the controller says so and ends with exit 1."""
    from uw_manipulator.nodes._common import DATA_QOS

    probe = graph.probe()
    pubs = [rclpy_node.create_publisher(JointState, "/joint_states", DATA_QOS)
            for rclpy_node in (probe.node, graph.probe("second").node)]
    ctrl = graph.node("fsmc_controller")
    assert probe.spin_until(lambda: ctrl.popen.poll() is not None, 60)
    assert ctrl.wait() == 1 and "states from 2 publishers on /joint_states" in ctrl.text()
    del pubs


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_end_every_node_with_0(graph, tmp_path, sig):
    """Every node signalled at once (Ctrl-C on ``ros2 launch``): each exits 0, and they leave
    the graph one after the other in STOP_ORDER (at once, a node deleting its participant
    while a peer leaves could spin in destroy_node: Fast-DDS#6513)."""
    procs = hand_made_graph(graph, tmp_path, duration=0.0, bag=tmp_path / "b")
    probe = graph.probe()
    probe.wait_for_messages("/joint_states", JointState)

    def present() -> set:
        return {n for n, _ in probe.node.get_node_names_and_namespaces()} & set(procs)
    assert wait_until(lambda: present() == set(procs), 30), present()
    for p in procs.values():
        p.signal(sig)
    left = []
    while len(left) < len(procs) and any(p.popen.poll() is None for p in procs.values()):
        left += sorted(set(procs) - present() - set(left), key=names.stop_rank)
        time.sleep(0.002)
    for name, p in procs.items():
        assert p.wait(30) == 0, f"{name}: {p.text()}"
    assert (tmp_path / "b" / "metadata.yaml").exists()
    # (Nodes seen gone in the same look are listed in rank order: 2 ms apart at most.)
    ranks = [names.stop_rank(n) for n in left]
    assert ranks == sorted(ranks), left


@pytest.mark.parametrize("entry", ["launcher", "cli"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_start_up_imports_is_a_clean_exit(graph, sig, entry):
    """The nodes' entry point makes a stop that lands before the node runs exit 0 too, both
    as the launcher (and lib/uw_manipulator/<exe>) start a node and as `uw-manipulator node`."""
    from uw_manipulator.launcher import node_command

    # A fresh process (not one forked from the test run's warm zygote): start-up is the point.
    cmd = [*CLI, "node", "fsmc_controller"] \
        if entry == "cli" else node_command("fsmc_controller")
    p = graph.node("fsmc_controller", cmd=cmd)
    # Python itself catches SIGINT from the start; SIGTERM only once the entry point has taken
    # both over.  From then until the node runs, the imports (numba, rclpy) take a second.
    ready = wait_until(
        lambda: p.popen.poll() is not None or catches(p.popen.pid, signal.SIGTERM),
        timeout=30)
    assert ready and p.popen.poll() is None, p.text()
    assert "controller" not in p.text()          # it has not started its node
    p.signal(sig)
    assert p.wait(30) == 0, p.text()


def test_realtime_mode_runs_and_reports(graph, tmp_path):
    from uw_manipulator.bag import decode_messages

    bag = tmp_path / "rt"
    r = graph.cli("run", "--controller", "fsmc", "--params", PAPER, "--bag", str(bag),
                  "--mode", "realtime", "--duration", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    stats = [m for _, _, m in decode_messages(bag, ["/plant/stats"])]
    last = {kv.key: kv.value for kv in stats[-1].values}
    assert last["mode"] == "realtime" and last["steps"] == "1000"
    assert int(last["steps_without_fresh_command"]) >= 0
    assert float(last["latency_mean_ms"]) > 0
    assert len(read_run(bag).t) == 1000


def test_run_reports_failing_node(graph, tmp_path):
    """A node that fails at start ends the run naming it, with its error line.  (A value the
    schema refuses no longer gets that far: `run` checks every node's parameters first, so
    this one passes the schema and is refused by the controller's own construction.)"""
    bad = tmp_path / "bad.yaml"
    bad.write_text("fsmc_controller:\n  ros__parameters:\n    fuzzy:\n      lookup_points: 2\n")
    r = graph.cli("run", "--controller", "fsmc", "--no-bag", "--params", PAPER, "--params",
                  str(bad), "--duration", "1")
    assert r.returncode == 1
    assert "fsmc_controller failed (exit 1)" in r.stderr, r.stderr
    assert "'fuzzy.lookup_points' = 2 is not allowed" in r.stderr, r.stderr
    bad.write_text("fsmc_controller:\n  ros__parameters:\n    kd: [0.0, 5.0]\n")
    r = graph.cli("run", "--controller", "fsmc", "--no-bag", "--params", PAPER, "--params",
                  str(bad), "--duration", "1")
    assert r.returncode == 1 and r.stderr == (
        "uw-manipulator run: error: parameter 'kd' = [0.0, 5.0] is not allowed: expected "
        "(0, 1e+09]; exactly 2 values\n"), r.stderr


def test_a_crashed_node_ends_its_run_without_waiting_for_its_readers(graph, tmp_path):
    """A controller killed mid-run (a crash): `run` fails naming it, the bag is closed with
    nothing lost, and the nodes that published to it do not wait for the acknowledgements it
    will never send (its readers stay matched 20 s): they find its process gone, or are told
    so (SIGTERM after their SIGINT), whichever comes first.

    The controller is frozen (SIGSTOP) before the kill while states and references go on
    (realtime mode), so messages it has not acknowledged exist for certain; killed while
    stepping in lockstep it has often acknowledged the last state already, and its
    publishers then have nothing to wait for."""
    bag, logs = tmp_path / "bag", tmp_path / "logs"
    p = subprocess.Popen([*CLI, "run", "--controller",
                          "smc", "--params", PAPER, "--mode", "realtime", "--duration", "0",
                          "--bag", str(bag), "--log-dir", str(logs)],
                         env=graph.env, start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    (tmp_path / "cli.log").write_text("")
    graph.procs.append(Proc(p, tmp_path / "cli.log"))
    graph.probe().wait_for_messages("/joint_states", JointState, 50)

    def controller():
        for pid in graph_processes(logs):
            try:
                if os.readlink(f"/proc/{pid}/fd/1") == str(logs / "smc_controller.log"):
                    return pid
            except OSError:
                pass
        return None
    assert wait_until(controller, 30)
    pid = controller()
    os.kill(pid, signal.SIGSTOP)
    try:
        # A reader made after the freeze gets only states sent after it (volatile durability).
        # Well within the ~20 s for which the frozen controller's readers stay matched.
        graph.probe("after_freeze").wait_for_messages("/joint_states", JointState, 20,
                                                      timeout=15)
    finally:
        os.kill(pid, signal.SIGKILL)        # never a stopped process left behind
    out, err = p.communicate(timeout=60)
    assert p.returncode == 1 and "smc_controller failed (exit -9)" in err, out + err
    for name, topic in (("plant", "/joint_states"), ("trajectory", "/reference_trajectory")):
        text = (logs / f"{name}.log").read_text()
        assert re.search(r"\((asked to stop meanwhile|a subscriber's process has gone)\): "
                         + re.escape(topic), text), text
    # The recorder, last to leave, does not wait for the dead controller's name to go (it
    # stays until its lease ends): its process has ended.
    text = (logs / "recorder.log").read_text()
    assert "[recorder] /smc_controller: its process has ended: not waited for" in text, text
    assert read_metadata(bag)["custom_data"]["lost_messages_total"] == "0"
    assert not graph_processes(logs)


def test_consecutive_short_runs_never_fail_and_each_controller_swaps_in(graph, tmp_path):
    """A small soak in CI (bench/soak.py runs the long one): recorded runs back to back, each of
    the four controllers swapped in by ``--controller``; every one exits 0 by itself, loses
    nothing, and leaves its bag where a user finds it: under runs/ of the working directory."""
    for k, kind in enumerate(["fsmc", "smc", "bsmc", "ctpd", "fsmc"]):
        cwd = tmp_path / f"run{k}"
        cwd.mkdir()
        r = graph.cli("run", "--controller", kind, "--params", PAPER, "--duration", "0.2",
                      cwd=cwd)
        assert r.returncode == 0, f"run {k} ({kind}): {r.stdout}{r.stderr}"
        assert "finished: 200 steps" in r.stdout
        bags = [m.parent for m in (cwd / "runs").glob(f"{kind}_*/metadata.yaml")]
        assert len(bags) == 1, list((cwd / "runs").iterdir())
        assert len(read_run(bags[0]).t) == 200
        assert read_metadata(bags[0])["custom_data"]["lost_messages_total"] == "0"


def _start_run(graph, tmp_path):
    logs = tmp_path / "logs"
    p = subprocess.Popen([*CLI, "run", "--controller",
                          "smc", "--no-bag", "--params", PAPER, "--duration", "0", "--log-dir",
                          str(logs)],
                         env=graph.env, start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    (tmp_path / "unused.log").write_text("")
    graph.procs.append(Proc(p, tmp_path / "unused.log"))
    graph.probe().wait_for_messages("/joint_states", JointState)
    return p, str(logs)


def test_sigterm_stops_run_and_its_graph(graph, tmp_path):
    p, marker = _start_run(graph, tmp_path)
    # plant, trajectory, controller, and the zygote they were forked from
    assert len(graph_processes(marker)) == 4
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert graph_processes(marker) == []
    # Said as an interruption, with where the logs are, not as a failure.
    assert "interrupted after" in out and f"logs in {marker}" in out, out
    assert "failed" not in out and "error" not in err, out + err


def test_a_run_without_bag_or_log_dir_leaves_no_logs_behind_unless_it_fails(graph, tmp_path):
    """Its node logs go to a temporary directory, removed once the run has ended well (each
    such run had left a /tmp/uw-run-* behind)."""
    r = graph.cli("run", "--controller", "smc", "--no-bag", "--params", PAPER, "--duration",
                  "0.1", env={"TMPDIR": str(tmp_path)})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "finished: 100 steps" in r.stdout and "logs in" not in r.stdout, r.stdout
    assert not list(tmp_path.glob("uw-run-*")), list(tmp_path.iterdir())


def test_killed_run_leaves_no_graph_behind(graph, tmp_path):
    """Killed (SIGKILL), the command takes its graph with it (the zygote, whose parent it was,
    gets SIGTERM and passes it on).  Its progress monitor dies with it, frozen first so that
    statistics it has not acknowledged exist for certain: the plant does not wait the 20 s
    for which the dead reader stays matched, it names the topic and leaves."""
    from diagnostic_msgs.msg import DiagnosticStatus

    p, marker = _start_run(graph, tmp_path)
    os.kill(p.pid, signal.SIGSTOP)
    # Volatile: a statistics message published after the freeze.
    graph.probe("after_freeze").wait_for_messages("/plant/stats", DiagnosticStatus)
    p.kill()
    p.wait(10)
    assert wait_until(lambda: not graph_processes(marker), timeout=20), graph_processes(marker)
    with open(os.path.join(marker, "plant.log")) as fh:
        text = fh.read()
    assert "not acknowledged by every subscriber (a subscriber's process has gone): " \
           "/plant/stats" in text, text


def test_node_clocks_follow_sim_time_without_a_timesource_subscription():
    """Plant, trajectory and controller drive their ROS clock from the /clock they make
    (plant), already take (trajectory) or the stamps of the states (controller): no rclpy
    TimeSource subscription, so each tick is delivered once, to the trajectory."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from graphutil import next_domain
    from uw_manipulator.nodes.controller import ControllerNode
    from uw_manipulator.nodes.plant import PlantNode
    from uw_manipulator.nodes.trajectory import TrajectoryNode

    rclpy.init(args=["--ros-args", "-p", "use_sim_time:=true"], domain_id=next_domain())
    try:
        traj, plant, ctrl = TrajectoryNode(), PlantNode(), ControllerNode("smc")
        nodes = (traj, plant, ctrl)
        clock_subs = [s for n in nodes for s in n.subscriptions if s.topic_name == "/clock"]
        assert [s.callback for s in clock_subs] == [traj.on_clock]
        # The nodes take these topics serialized (raw=True).
        traj.on_clock(serialize_message(Clock(clock=Time(sec=3, nanosec=250))))
        assert traj.get_clock().now().nanoseconds == 3_000_000_250
        plant.stepper.step(np.zeros(2))
        plant.publish_state()
        assert plant.get_clock().now().nanoseconds == plant.stepper.t_ns == 1_000_000
        state = JointState(name=["joint1", "joint2"], position=[0.0, 0.0], velocity=[0.0, 0.0])
        state.header.stamp = Time(sec=7, nanosec=5)
        ctrl.on_state(serialize_message(state))
        assert ctrl.get_clock().now().nanoseconds == 7_000_000_005
        for n in nodes:
            n.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_a_plant_started_again_begins_a_new_run_equal_to_simulate(graph, tmp_path):
    """Restart only the plant while trajectory and controller run on: they see sim time jump
    back, reset (controller memory, pairing buffers, the trajectory's sent stamps), and the
    second run equals the offline simulation to the bit."""
    from std_msgs.msg import Float64MultiArray

    traj = graph.node("trajectory", "--params-file", PAPER)
    ctrl = graph.node("fsmc_controller", "--params-file", PAPER)
    probe = graph.probe()
    probe.subscribe("/joint_states", JointState)
    commands = probe.subscribe("/effort_controller/commands", Float64MultiArray)
    # The probe must know the controller's writer before the runs: once, under load, it had
    # not discovered it in the whole test (0 of 350 commands, every state received).
    assert probe.spin_until(lambda: commands.get_publisher_count() >= 1, 60)
    # `-p` loses against paper.yaml's plant section: per-run settings go in an overlay file.
    # Two /joint_states subscribers, the controller and the probe: with one, the probe alone
    # could start the plant before the controller matched, which then missed the first state
    # (seen once under load: 1 of 150 states, the plant waiting for a command).
    # And the ready flags of trajectory and controller (the handshake `run` uses): on a loaded
    # machine the first reference once went out before the trajectory's writer had matched
    # the controller, which then never answered state 0 (1 of 150 states).
    ready = ["trajectory/ready", "fsmc_controller/ready"]
    first = graph.node("plant", "--params-file", PAPER, "--params-file",
                       str(graphspec.write_overlay(tmp_path / "p1.yaml", {"plant": {
                           "duration": 0.0, "startup_subscribers": 2, "wait_for": ready}})))
    probe.wait_for_messages("/joint_states", JointState, 150)
    first.signal(signal.SIGINT)                 # stopped, not finished: the others stay
    # The probe keeps taking while it waits: a reader history left to fill up (the first run
    # goes on until its SIGINT is handled) cost the second run's last states once (191/200).
    assert probe.spin_until(lambda: first.popen.poll() is not None, 60), first.text()
    assert first.wait(1) == 0, first.text()
    second = graph.node("plant", "--params-file", PAPER, "--params-file",
                        str(graphspec.write_overlay(tmp_path / "p2.yaml", {"plant": {
                            "duration": 0.2, "startup_subscribers": 2, "wait_for": ready}})))
    procs = (("plant", second), ("trajectory", traj), ("fsmc_controller", ctrl))
    assert probe.spin_until(lambda: all(p.popen.poll() is not None for _, p in procs), 120)
    for name, p in procs:
        assert p.wait(1) == 0, f"{name}: {p.text()}"
    assert "a new run, controller reset" in ctrl.text()
    assert "a new run, starting over" in traj.text()
    # Everything both runs sent is in our queues: take it all, then cut at the time jump.
    got = probe.received
    probe.drain()          # every publisher waited for our acknowledgements before it left
    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec
              for s in got["/joint_states"]]
    jump = max(k for k in range(len(stamps)) if stamps[k] == 0)
    assert jump > 0, "the first run's states are missing"
    states = got["/joint_states"][jump:]
    want = offline("fsmc", [PAPER], 0.2)
    assert len(states) == 200
    np.testing.assert_array_equal([s.position for s in states], want.q)
    np.testing.assert_array_equal([s.velocity for s in states], want.dq)
    # One command per state of each run: the second run's are the last 200.
    np.testing.assert_array_equal([c.data for c in got["/effort_controller/commands"][-200:]],
                                  want.tau)


def test_a_plant_waiting_for_a_recorder_steps_once_its_outputs_have_matched_it(graph, tmp_path):
    """The recorder's ready flag proves only its readers' side of each match.  Until the
    plant's own writers have matched the recorder as well as the trajectory, the plant does
    not step: counting the recorder for the trajectory, it once sent tick 0 before its /clock
    had matched the trajectory, which never answered (CI: 'latest reference: none')."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Bool, Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory
    from visualization_msgs.msg import MarkerArray

    from uw_manipulator.nodes._common import DATA_QOS, LATCHED_QOS

    probe = graph.probe()
    node = probe.node
    flags = [node.create_publisher(Bool, f"/{n}/ready", LATCHED_QOS)
             for n in ("trajectory", "recorder")]
    for f in flags:
        f.publish(Bool(data=True))
    node.create_publisher(JointTrajectory, "/reference_trajectory", DATA_QOS)
    node.create_publisher(Float64MultiArray, "/effort_controller/commands", DATA_QOS)
    states = probe.subscribe("/joint_states", JointState)
    clock = probe.subscribe("/clock", Clock)            # the trajectory's reader
    plant = graph.node("plant", "--params-file", PAPER, "--params-file",
                       str(graphspec.write_overlay(tmp_path / "p.yaml", {"plant": {
                           "duration": 0.0, "wait_for": ["trajectory/ready", "recorder/ready"],
                           "startup_subscribers": 1}})))
    assert probe.spin_until(lambda: clock.get_publisher_count() >= 1
                            and states.get_publisher_count() >= 1, 120), plant.text()
    # Everything but the recorder's readers is there: the plant must hold still.
    probe.spin_until(lambda: bool(probe.received["/joint_states"]), 2.0)
    assert probe.received["/joint_states"] == [], "stepped before /clock reached the recorder"
    assert plant.popen.poll() is None, plant.text()
    for topic, kind in (("/clock", Clock), ("/plant/torque_breakdown", Float64MultiArray),
                        ("/plant/markers", MarkerArray)):
        node.create_subscription(kind, topic, lambda m: None, DATA_QOS)
    # Nor before it hears the recorder's ~/recorded (the back-pressure's source): a recorder
    # frozen early was otherwise never waited for (a 1-in-4 failure of the lag test).
    probe.spin_until(lambda: bool(probe.received["/joint_states"]), 2.0)
    assert probe.received["/joint_states"] == [], "stepped before hearing the recorder"
    node.create_publisher(Clock, "/recorder/recorded", LATCHED_QOS)
    probe.wait_for_messages("/joint_states", JointState, 1)
    plant.signal(signal.SIGINT)
    assert plant.wait(60) == 0, plant.text()


def test_the_plant_names_a_missing_reference_when_no_command_comes(graph):
    """A trajectory that publishes nothing for the plant's ticks: the controller holds the
    state and says so on diagnostics; the plant's timeout names it."""
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from uw_manipulator.nodes._common import DATA_QOS

    probe = graph.probe()
    probe.node.create_publisher(JointTrajectory, "/reference_trajectory", DATA_QOS)
    probe.subscribe("/clock", Clock)
    graph.node("fsmc_controller", "--params-file", PAPER)
    plant = graph.node("plant", "--params-file", PAPER, "-p", "command_timeout:=2.0")
    assert probe.spin_until(lambda: plant.popen.poll() is not None, 120)
    assert plant.wait() == 1
    text = plant.text()
    assert "no command for the state at t=0.000000 s (step 0)" in text, text
    assert "fsmc_controller reports: holding the state at t=0.000000 s without a reference " \
           "of that stamp on /reference_trajectory" in text, text


def test_a_graph_in_a_namespace_keeps_its_topics_apart(graph, tmp_path):
    """`run --namespace /arm1`: the contract topics move under /arm1, /clock stays global, and
    the lockstep run still equals simulate."""
    from uw_manipulator.bag import channel_info

    bag = tmp_path / "arm1"
    r = graph.cli("run", "--controller", "fsmc", "--params", PAPER, "--duration", "0.3",
                  "--bag", str(bag), "--namespace", "/arm1")
    assert r.returncode == 0, r.stdout + r.stderr
    topics = {t for t, _, _ in channel_info(bag)}
    assert {"/clock", "/arm1/joint_states", "/arm1/reference_trajectory",
            "/arm1/effort_controller/commands", "/arm1/fsmc_controller/internals",
            "/arm1/plant/finished"} <= topics
    assert "/joint_states" not in topics
    assert_equal_runs(read_run(bag), offline("fsmc", [PAPER], 0.3))
