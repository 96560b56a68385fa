"""The ROS 2 graph with real node processes (launch_testing style, pytest)."""

import signal

import numpy as np
import pytest

from uw_manipulator import config
from uw_manipulator.bag import read_run
from conftest import REPO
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


@pytest.mark.parametrize("kind,files,duration", [("fsmc", [PAPER], 2.0),
                                                 ("smc", [PAPER, FAST], 0.2)])
def test_lockstep_equals_offline_bit_for_bit(graph, tmp_path, kind, files, duration):
    bag = tmp_path / "bag"
    args = ["run", "--controller", kind, "--bag", str(bag), "--duration", str(duration)]
    for f in files:
        args += ["--params", f]
    r = graph.cli(*args)
    assert r.returncode == 0, r.stdout + r.stderr
    got, want = read_run(bag), offline(kind, files, duration)
    assert len(got.t) == len(want.t) == round(duration / want.meta["dt"])
    for name in ("t", "q", "dq", "qd", "dqd", "ddqd", "tau"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    for name in ("s", "sdot", "tau_eq", "tau_sw"):
        np.testing.assert_array_equal(got.internals[name], want.internals[name], err_msg=name)


@pytest.mark.parametrize("kind", ["smc", "fsmc", "bsmc", "ctpd"])
def test_each_controller_swaps_in(graph, tmp_path, kind):
    """Every run leaves a bag: by default under runs/ of the working directory."""
    r = graph.cli("run", "--controller", kind, "--params", PAPER, "--duration", "0.3",
                  cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "finished" in r.stdout
    bags = list((tmp_path / "runs").glob(f"{kind}_*/metadata.yaml"))
    assert len(bags) == 1
    assert len(read_run(bags[0].parent).t) == 300


@pytest.mark.parametrize("exe,arg,words", [
    ("plant", "dt:=-1.0", "'dt' = -1.0"),
    ("plant", "mode:=fast", "'mode' = 'fast'"),
    ("fsmc_controller", "kp:=[1.0]", "'kp' = [1.0]"),
    ("smc_controller", "epsilon:=[1.0,nan]", "'epsilon'"),
    ("trajectory", "preset:=circle", "'preset' = 'circle'"),
    ("recorder", "compression:=rar", "'compression' = 'rar'"),
])
def test_bad_parameter_exits_1_with_message(graph, exe, arg, words):
    p = graph.node(exe, "-p", arg)
    assert p.wait(60) == 1
    text = p.text()
    assert words in text and "expected" in text, text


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
    assert plant.wait_for("graph complete", 60)
    ctrl.signal(signal.SIGKILL)
    assert plant.wait(30) == 1
    assert "within command_timeout=1.0 s" in plant.text()


def test_second_controller_ends_plant_with_error(graph):
    graph.node("trajectory")
    graph.node("smc_controller")
    graph.node("fsmc_controller")
    plant = graph.node("plant", "-p", "duration:=0.0", "-p", "startup_timeout:=30.0")
    assert plant.wait(60) == 1
    assert "2 publishers on /effort_controller/commands" in plant.text()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_end_every_node_with_0(graph, tmp_path, sig):
    procs = [graph.node("trajectory"), graph.node("fsmc_controller"),
             graph.node("recorder", "-p", f"bag:={tmp_path / 'b'}"),
             graph.node("plant", "-p", "duration:=0.0")]
    assert procs[-1].wait_for("graph complete", 60)
    for p in procs:
        p.signal(sig)
    for p in procs:
        assert p.wait(30) == 0, p.text()
    assert (tmp_path / "b" / "metadata.yaml").exists()


@pytest.mark.parametrize("entry", ["launcher", "cli"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_start_up_imports_is_a_clean_exit(graph, sig, entry):
    """The nodes' entry point makes a stop that lands before the node runs exit 0 too, both
    as the launcher (and lib/uw_manipulator/<exe>) start a node and as `uw-manipulator node`."""
    import sys
    import time
    from pathlib import Path

    cmd = [sys.executable, "-m", "uw_manipulator.cli", "node", "fsmc_controller"] \
        if entry == "cli" else None
    p = graph.node("fsmc_controller", cmd=cmd)
    status = Path(f"/proc/{p.popen.pid}/status")

    def caught(signum):
        line = [ln for ln in status.read_text().splitlines() if ln.startswith("SigCgt:")][0]
        return bool(int(line.split()[1], 16) & (1 << (signum - 1)))
    # Python catches SIGINT once the interpreter is up; 0.1 s later the bootstrap has long set
    # its handlers while the node's imports (numba, scipy, rclpy: about a second) still run.
    end = time.monotonic() + 30
    while not caught(signal.SIGINT) and time.monotonic() < end:
        time.sleep(0.002)
    time.sleep(0.1)
    assert "controller" not in p.text()          # it has not started its node
    p.signal(sig)
    assert p.wait(30) == 0, p.text()


def test_realtime_mode_runs_and_reports(graph, tmp_path):
    r = graph.cli("run", "--controller", "fsmc", "--params", PAPER, "--no-bag", "--mode",
                  "realtime",
                  "--duration", "2", "--log-dir", str(tmp_path / "logs"))
    assert r.returncode == 0, r.stdout + r.stderr
    log = (tmp_path / "logs" / "plant.log").read_text()
    assert "steps without a fresh command" in log and "latency mean" in log
    assert "mode=realtime, steps=2000" in log


def test_run_reports_failing_node(graph, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("fsmc_controller:\n  ros__parameters:\n    kd: [0.0, 5.0]\n")
    r = graph.cli("run", "--controller", "fsmc", "--no-bag", "--params", PAPER, "--params",
                  str(bad),
                  "--duration", "1")
    assert r.returncode == 1
    assert "fsmc_controller failed (exit 1)" in r.stderr and "'kd' = [0.0, 5.0]" in r.stderr


def _graph_pids(marker: str) -> list[int]:
    """Live processes of the graph run in ``marker`` (its log directory): the launcher puts it in
    every node's environment as UW_GRAPH_RUN_DIR."""
    import os
    tag = f"UW_GRAPH_RUN_DIR={os.path.realpath(marker)}".encode()
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/environ", "rb") as fh:
                    env = fh.read().split(b"\0")
                with open(f"/proc/{d}/stat") as fh:
                    zombie = fh.read().rsplit(")", 1)[1].split()[0] == "Z"
            except OSError:
                continue
            if tag in env and not zombie:
                pids.append(int(d))
    return pids


def _start_run(graph, tmp_path):
    import subprocess
    import sys
    logs = tmp_path / "logs"
    p = subprocess.Popen([sys.executable, "-m", "uw_manipulator.cli", "run", "--controller",
                          "smc", "--no-bag", "--params", PAPER, "--duration", "0", "--log-dir",
                          str(logs)],
                         env=graph.env, start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    from graphutil import Proc
    graph.procs.append(Proc(p, tmp_path / "unused.log"))
    (tmp_path / "unused.log").write_text("")
    import time
    end = time.monotonic() + 60
    while time.monotonic() < end and not (
            (logs / "plant.log").exists() and "graph complete" in (logs / "plant.log").read_text()):
        time.sleep(0.1)
    assert "graph complete" in (logs / "plant.log").read_text()
    return p, str(logs)


def test_sigterm_stops_run_and_its_graph(graph, tmp_path):
    p, marker = _start_run(graph, tmp_path)
    assert len(_graph_pids(marker)) == 3          # plant, trajectory, controller
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert _graph_pids(marker) == []


def test_killed_run_leaves_no_graph_behind(graph, tmp_path):
    import time
    p, marker = _start_run(graph, tmp_path)
    p.kill()
    p.wait(10)
    end = time.monotonic() + 20
    while _graph_pids(marker) and time.monotonic() < end:
        time.sleep(0.2)
    assert _graph_pids(marker) == []


def test_node_clocks_follow_sim_time_without_a_timesource_subscription():
    """Plant, trajectory and controller drive their ROS clock from the /clock they make
    (plant), already take (trajectory) or the stamps of the states (controller): no rclpy
    TimeSource subscription, so each tick is delivered once, to the trajectory."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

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
        traj.on_clock(Clock(clock=Time(sec=3, nanosec=250)))
        assert traj.get_clock().now().nanoseconds == 3_000_000_250
        plant.stepper.step(np.zeros(2))
        plant.publish_state()
        assert plant.get_clock().now().nanoseconds == plant.stepper.t_ns == 1_000_000
        state = JointState(name=["joint1", "joint2"], position=[0.0, 0.0], velocity=[0.0, 0.0])
        state.header.stamp = Time(sec=7, nanosec=5)
        ctrl.on_state(state)
        assert ctrl.get_clock().now().nanoseconds == 7_000_000_005
        for n in nodes:
            n.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_recorder_clock_follows_the_clock_it_records(tmp_path):
    """The recorder's own /clock subscription also drives its ROS clock: no second one."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from graphutil import next_domain
    from uw_manipulator.nodes.recorder import RecorderNode

    rclpy.init(args=["--ros-args", "-p", "use_sim_time:=true", "-p", f"bag:={tmp_path / 'b'}",
                     "-p", "subscribe_at_start:=['/clock=rosgraph_msgs/msg/Clock']",
                     "-p", "discovery_period:=0.0"], domain_id=next_domain())
    try:
        rec = RecorderNode()
        clock_subs = [s for s in rec.subscriptions if s.topic_name == "/clock"]
        assert clock_subs == [rec.subs["/clock"]]
        rec.subs["/clock"].callback(serialize_message(Clock(clock=Time(sec=2, nanosec=9))),
                                    {"source_timestamp": 1})
        assert rec.get_clock().now().nanoseconds == 2_000_000_009
        rec.on_shutdown()
        rec.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_recorder_on_a_full_disk_ends_with_one_error_line(tmp_path):
    """A full disk ends the recorder with exit 1 and a line naming the bag, not a traceback."""
    import rclpy
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from graphutil import next_domain
    from test_bag import fill_disk
    from uw_manipulator.bag import BagError
    from uw_manipulator.nodes._common import NodeFinished
    from uw_manipulator.nodes.recorder import RecorderNode

    rclpy.init(args=["--ros-args", "-p", f"bag:={tmp_path / 'b'}", "-p", "chunk_size:=4096",
                     "-p", "compression:=none",
                     "-p", "subscribe_at_start:=['/clock=rosgraph_msgs/msg/Clock']",
                     "-p", "discovery_period:=0.0"], domain_id=next_domain())
    try:
        rec = RecorderNode()
        fill_disk(rec.writer)
        with pytest.raises(NodeFinished) as fin:
            for k in range(10_000):
                rec.subs["/clock"].callback(serialize_message(Clock()), {"source_timestamp": k})
        assert fin.value.code == 1
        assert str(fin.value).startswith(f"error: cannot write bag {tmp_path / 'b'}: No space")
        with pytest.raises(BagError, match="bag-repair"):   # run_node prints it as one line
            rec.on_shutdown()
        rec.destroy_node()
    finally:
        rclpy.try_shutdown()
