"""Bad messages on the wire and runtime parameter changes, against real node processes."""

import math
import re
import signal
import time

import pytest
import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from graphutil import CLI
from uw_manipulator.nodes._common import DATA_QOS


@pytest.fixture
def ros(graph):
    """An rclpy node in the test process, on the test's own domain."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=graph.domain)
    node = rclpy.create_node("tester", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def spin_until(ex, cond, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        ex.spin_once(timeout_sec=0.05)
    return cond()


def test_plant_rejects_bad_commands_and_keeps_going(graph, ros):
    node, ex = ros
    # ... and bytes that are no Float64MultiArray (cut inside the data): the plant reads the
    # serialized command itself.
    cut = serialize_message(Float64MultiArray(data=[1.0, 2.0]))[:-4]
    bad = [[math.nan, 0.0], [1.0], cut, [1e9, 0.0], [math.inf, 1.0]]
    pub = node.create_publisher(Float64MultiArray, "/effort_controller/commands", DATA_QOS)
    efforts = []

    def on_state(msg):
        efforts.append(list(msg.effort))
        k = len(efforts) - 1
        data = bad[k // 2 % len(bad)] if k % 2 else [float(k), -float(k)]  # every other is bad
        pub.publish(data if isinstance(data, bytes) else Float64MultiArray(data=data))
    node.create_subscription(JointState, "/joint_states", on_state, DATA_QOS)
    graph.node("trajectory")
    plant = graph.node("plant", "-p", "duration:=0.02", "-p", "max_command:=1e6",
                       "-p", "stats_period:=0.0")
    assert spin_until(ex, lambda: plant.popen.poll() is not None, 60)
    assert plant.wait() == 0, plant.text()
    text = plant.text()
    assert "rejected_commands=10" in text
    assert text.count("rejected command on /effort_controller/commands") <= 2  # throttled
    # a rejected command holds the last valid torque: effort after step 2k+1 equals command 2k
    for k in range(1, 19, 2):
        assert efforts[k + 1] == [float(k - 1), -float(k - 1)], efforts[:k + 2]


def test_plant_applies_zero_after_bad_command_when_configured(graph, ros):
    node, ex = ros
    pub = node.create_publisher(Float64MultiArray, "/effort_controller/commands", DATA_QOS)
    efforts = []

    def on_state(msg):
        efforts.append(list(msg.effort))
        pub.publish(Float64MultiArray(data=[5.0, 5.0] if len(efforts) == 1 else [math.nan] * 2))
    node.create_subscription(JointState, "/joint_states", on_state, DATA_QOS)
    graph.node("trajectory")
    plant = graph.node("plant", "-p", "duration:=0.005", "-p", "on_bad_command:=zero")
    assert spin_until(ex, lambda: plant.popen.poll() is not None, 60)
    assert plant.wait() == 0
    assert efforts[1] == [5.0, 5.0] and efforts[2:] == [[0.0, 0.0]] * 3


def test_controller_rejects_bad_joint_states(graph, ros):
    node, ex = ros
    pub = node.create_publisher(JointState, "/joint_states", DATA_QOS)
    cmds = []
    node.create_subscription(Float64MultiArray, "/effort_controller/commands",
                             lambda m: cmds.append(list(m.data)), DATA_QOS)
    graph.node("trajectory")
    ctrl = graph.node("fsmc_controller")
    # Ready once its readers have publishers (ours, the trajectory's) and its writers match.
    graph.probe().wait_ready("/fsmc_controller/ready")
    from diagnostic_msgs.msg import DiagnosticArray
    said = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: said.extend(s.message for s in m.status), 10)
    assert spin_until(ex, lambda: pub.get_subscription_count() >= 1
                      and node.count_publishers("/diagnostics") >= 1, 30)
    good = JointState(name=["joint1", "joint2"], position=[0.0, 0.0], velocity=[0.0, 0.0])
    pub.publish(serialize_message(good)[:-12])      # bytes cut inside the velocities: first,
    for name, pos in ((["a", "b"], [0.0, 0.0]), (["joint1", "joint2"], [0.0]),  # as the
                      (["joint1", "joint2"], [math.nan, 0.0])):                # log is throttled
        msg = JointState(name=name, position=pos, velocity=[0.0, 0.0])
        pub.publish(msg)
    good.header.stamp.sec = -1                      # ROS time is never negative (rclpy
    pub.publish(good)                               # raised on it, out of the callback)
    # Then a valid state: held (no reference comes), reported on /diagnostics, which shows
    # the controller took every message before it (one writer: in order) and lives on.
    good.header.stamp.sec = 42
    pub.publish(good)
    assert spin_until(ex, lambda: any("t=42.000000" in m for m in said), 30), (said, ctrl.text())
    assert ctrl.popen.poll() is None and not cmds
    assert "rejected joint state: message of" in ctrl.text(), ctrl.text()


def test_a_reply_waits_until_the_controller_knows_a_command_subscriber(graph, ros):
    """A controller that answers a state before its writer has matched any command subscriber
    (a plant that sees the controller before the controller sees it, in a graph started by
    hand) holds the command and sends it once one matches: sent into the void, the plant
    would wait for it until command_timeout."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    node, ex = ros
    ctrl = graph.node("smc_controller")
    states = node.create_publisher(JointState, "/joint_states", DATA_QOS)
    refs = node.create_publisher(JointTrajectory, "/reference_trajectory", DATA_QOS)
    internals = []
    node.create_subscription(Float64MultiArray, "/smc_controller/internals",
                             internals.append, DATA_QOS)
    assert spin_until(ex, lambda: states.get_subscription_count() >= 1
                      and refs.get_subscription_count() >= 1, 30), ctrl.text()
    ref = JointTrajectory(joint_names=["joint1", "joint2"], points=[JointTrajectoryPoint(
        positions=[1.0, -1.0], velocities=[0.0, 0.0], accelerations=[0.0, 0.0])])
    refs.publish(ref)
    states.publish(JointState(name=["joint1", "joint2"], position=[0.0, 0.0],
                              velocity=[0.0, 0.0]))
    # The internals go out with the reply, to whoever listens: the state was answered.
    assert spin_until(ex, lambda: internals, 30), ctrl.text()
    cmds = []
    node.create_subscription(Float64MultiArray, "/effort_controller/commands",
                             lambda m: cmds.append(list(m.data)), DATA_QOS)
    assert spin_until(ex, lambda: cmds, 30), ctrl.text()
    assert len(cmds) == 1 and all(math.isfinite(v) and v != 0.0 for v in cmds[0]), cmds


@pytest.mark.parametrize("flags", [False, True], ids=["by_hand", "with_ready_flags"])
def test_a_plant_waits_for_its_controllers_state_reader(graph, ros, flags):
    """Another subscriber of the states (an echo) must not stand in for the controller: a
    plant that sees the controller's command writer but not its state reader waits and says so
    on /diagnostics, also when the controller's ready flag is up (as `run` starts graphs: the
    flag proves only the controller's reader side); once the reader comes, the controller's
    first state is the run's first (t = 0) and the warning is cleared."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.time import Time
    from std_msgs.msg import Bool

    from uw_manipulator.nodes._common import LATCHED_QOS

    node, ex = ros
    extra = []
    if flags:
        node.create_publisher(Bool, "/tester/ready", LATCHED_QOS).publish(Bool(data=True))
        extra = ["-p", "wait_for:=['/tester/ready']"]
    echo = graph.probe("echo")
    echo.subscribe("/joint_states", JointState)
    reports = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: reports.extend(m.status), 10)
    pub = node.create_publisher(Float64MultiArray, "/effort_controller/commands", DATA_QOS)
    graph.node("trajectory")
    plant = graph.node("plant", "-p", "duration:=0.0", *extra)
    deaf = "/tester publishes /effort_controller/commands but does not subscribe /joint_states"

    def said(level, text):
        return any(r.name == "plant: start-up" and r.level == level and text in r.message
                   for r in reports)
    assert spin_until(ex, lambda: said(DiagnosticStatus.WARN, deaf), 60), plant.text()
    assert plant.wait_for(re.escape(deaf), 10), plant.text()    # its log says it too
    echo.drain()
    assert echo.received["/joint_states"] == []

    states = []
    node.create_subscription(JointState, "/joint_states", states.append, DATA_QOS)
    assert spin_until(ex, lambda: states and said(DiagnosticStatus.OK, "stepping"), 60), \
        plant.text()
    assert Time.from_msg(states[0].header.stamp).nanoseconds == 0
    assert pub.get_subscription_count() == 1
    plant.signal(signal.SIGINT)
    assert plant.wait(30) == 0, plant.text()


def _set(node, ex, target, name, value: ParameterValue):
    cli = node.create_client(SetParameters, f"/{target}/set_parameters")
    assert cli.wait_for_service(timeout_sec=30)
    fut = cli.call_async(SetParameters.Request(parameters=[ParameterMsg(name=name,
                                                                        value=value)]))
    assert spin_until(ex, fut.done, 30)
    return fut.result().results[0]


def test_runtime_parameter_changes(graph, ros):
    node, ex = ros
    graph.node("fsmc_controller")
    arr = ParameterType.PARAMETER_DOUBLE_ARRAY
    ok = _set(node, ex, "fsmc_controller", "epsilon",
              ParameterValue(type=arr, double_array_value=[900.0, 700.0]))
    assert ok.successful, ok.reason
    bad = _set(node, ex, "fsmc_controller", "epsilon",
               ParameterValue(type=arr, double_array_value=[-1.0, 700.0]))
    assert not bad.successful and "'epsilon'" in bad.reason and "[0, 1e+12]" in bad.reason
    unsafe = _set(node, ex, "fsmc_controller", "dt",
                  ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1e-4))
    assert not unsafe.successful and "read-only" in unsafe.reason, unsafe.reason
    # What `ros2 param describe` and rqt_reconfigure show: a parameter fixed at start is
    # read-only, and its description says how to change it.
    desc = node.create_client(DescribeParameters, "/fsmc_controller/describe_parameters")
    assert desc.wait_for_service(timeout_sec=30)
    fut = desc.call_async(DescribeParameters.Request(names=["dt", "epsilon"]))
    assert spin_until(ex, fut.done, 30)
    dt, eps = fut.result().descriptors
    assert dt.read_only and "restart" in dt.description, dt
    assert dt.floating_point_range[0].to_value == 1.0
    assert not eps.read_only and "restart" not in eps.description, eps
    cli = node.create_client(GetParameters, "/fsmc_controller/get_parameters")
    assert cli.wait_for_service(timeout_sec=30)
    fut = cli.call_async(GetParameters.Request(names=["epsilon"]))
    assert spin_until(ex, fut.done, 30)
    assert list(fut.result().values[0].double_array_value) == [900.0, 700.0]


def test_plant_waits_until_its_clock_reaches_a_subscriber(graph, ros):
    """A graph with a reference and a command publisher but nobody on /clock is not complete:
    the first tick would reach no trajectory (the plant names what is missing)."""
    from trajectory_msgs.msg import JointTrajectory

    node, ex = ros
    node.create_publisher(JointTrajectory, "/reference_trajectory", DATA_QOS)
    node.create_publisher(Float64MultiArray, "/effort_controller/commands", DATA_QOS)
    node.create_subscription(JointState, "/joint_states", lambda m: None, DATA_QOS)
    plant = graph.node("plant", "-p", "startup_timeout:=3.0")
    assert spin_until(ex, lambda: plant.popen.poll() is not None, 60)
    assert plant.wait() == 1
    assert "/clock reaches 0 of 1 subscribers" in plant.text(), plant.text()
    assert "graph complete" not in plant.text()


def test_parameter_calls_are_answered_until_the_node_is_gone(graph, ros):
    """A client polling the plant's parameters through the end of a run gets a reply every
    time, or finds the service gone: never a request left without an answer."""
    import subprocess

    from conftest import REPO

    from sensor_msgs.msg import JointState

    from uw_manipulator import graphspec
    from uw_manipulator.nodes._common import DATA_QOS

    node, ex = ros
    # The plant steps only once our node is matched (one more /joint_states subscriber), and we
    # subscribe only once our client sees the plant's service: on a loaded machine a 1 s run
    # once ended before the client had seen it at all (twice: the subscriber alone did not do).
    wait = graphspec.write_overlay(graph.tmp / "wait.yaml",
                                   {"plant": {"startup_subscribers": 2}})
    run = subprocess.Popen([*CLI, "run", "--controller",
                            "smc", "--no-bag", "--params", str(REPO / "config" / "paper.yaml"),
                            "--params", str(wait), "--duration", "1.0"], env=graph.env,
                           start_new_session=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    from graphutil import Proc
    graph.procs.append(Proc(run, graph.tmp / "unused.log"))
    cli = node.create_client(GetParameters, "/plant/get_parameters")
    assert spin_until(ex, cli.service_is_ready, 60)

    def answered() -> bool:
        fut = cli.call_async(GetParameters.Request(names=["dt"]))
        spin_until(ex, fut.done, 2.0)
        return fut.done()
    # One answer before the plant steps (it waits for our subscriber below): a client sees the
    # service before the service has seen the client's response reader, and a reply sent
    # meanwhile is lost (a DDS discovery race, not the node's doing). After one answer both
    # sides are matched, so from here on an unanswered call is the node's fault.
    assert any(answered() for _ in range(30)), "the plant never answered before stepping"
    node.create_subscription(JointState, "/joint_states", lambda m: None, DATA_QOS)
    replies = silent = 0
    while run.poll() is None:
        if not cli.service_is_ready():
            ex.spin_once(timeout_sec=0.01)
            continue
        fut = cli.call_async(GetParameters.Request(names=["dt"]))
        spin_until(ex, lambda: fut.done() or not cli.service_is_ready(), 5.0)
        if fut.done():
            assert fut.result().values[0].double_value == 1e-3
            replies += 1
        elif cli.service_is_ready():
            silent += 1                 # the service is there and did not answer in 5 s
    assert run.wait(60) == 0
    assert replies > 0 and silent == 0, (replies, silent)


@pytest.mark.parametrize("where", ["file", "-p"])
def test_a_misspelled_parameter_given_to_the_node_stops_it(graph, tmp_path, where):
    """A name the node does not have, in its own section or by ``-p``: exit 1 naming it, as
    ``simulate`` refuses the same file (it had been a warning, and the run went on with the
    default duration).  A shared '/**' section may hold other nodes' names: the node runs."""
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**:\n  ros__parameters:\n    robot_description: arm\n"
                    "/**/plant:\n  ros__parameters:\n    durtion: 1.0\n")
    args = ["--params-file", str(typo)] if where == "file" else ["-p", "plant:durtion:=1.0"]
    p = graph.node("plant", *args)
    assert p.wait(60) == 1, p.text()
    section = "section '/**/plant'" if where == "file" else "-p"
    assert f"parameter 'durtion' is not a parameter of plant ({section}); did you mean " \
           "'duration'?" in p.text(), p.text()
    shared = tmp_path / "shared.yaml"
    shared.write_text("/**:\n  ros__parameters:\n    robot_description: arm\n")
    p = graph.node("plant", "--params-file", str(shared), "-p", "trajectory:durtion:=1.0")
    # Its start-up line, not its name in the graph: the name shows while the node is still
    # being built, and a SIGINT then ended it before the warning (a CI failure).
    assert p.wait_for("waiting for a controller", 60), p.text()
    assert "ignoring parameters this node does not have: robot_description" in p.text()
    p.signal(signal.SIGINT)
    assert p.wait(30) == 0, p.text()


def test_a_reloaded_parameter_dump_raises_no_warning(graph, tmp_path):
    """`ros2 param dump /plant` also writes rclpy's own parameters: not foreign ones."""
    dump = tmp_path / "plant.yaml"
    dump.write_text("/plant:\n  ros__parameters:\n    duration: 0.0\n"
                    "    start_type_description_service: true\n    use_sim_time: false\n")
    p = graph.node("plant", "--params-file", str(dump))
    probe = graph.probe()
    assert probe.spin_until(lambda: "plant" in probe.node.get_node_names(), 60), p.text()
    p.signal(signal.SIGINT)
    assert p.wait(30) == 0
    assert "ignoring parameters" not in p.text(), p.text()


def test_a_node_whose_predecessor_never_leaves_names_it_and_exits_0(graph):
    """The end of a run: a trajectory leaves after the plant has gone from the graph, waiting
    at most 3 s; a plant that stays (here a probe of that name, which announced the end)
    does not keep it, and its log says whose departure never showed."""
    from std_msgs.msg import Bool

    from uw_manipulator.nodes._common import LATCHED_QOS

    plant = graph.probe(name="plant")
    finished = plant.node.create_publisher(Bool, "/plant/finished", LATCHED_QOS)
    traj = graph.node("trajectory")
    assert traj.wait_for("trajectory section", 60), traj.text()
    finished.publish(Bool(data=True))
    assert plant.spin_until(lambda: traj.popen.poll() is not None, 60), traj.text()
    assert traj.wait() == 0, traj.text()
    assert "[trajectory] still in the graph 3 s after the end: /plant" in traj.text(), \
        traj.text()


def test_a_predecessor_whose_departure_was_lost_is_not_waited_for(graph):
    """A node's name can outlive its endpoints in a peer's graph view (its name's removal and
    its participant's departure both lost: the name stays until its lease ends, 20 s): once
    its publishers, subscriptions and services have all been gone for 0.5 s, the successor
    leaves without waiting out its 3 s, and says why."""
    from rclpy.parameter import Parameter
    from std_msgs.msg import Bool

    from uw_manipulator.nodes._common import LATCHED_QOS

    ctx = Context()
    rclpy.init(context=ctx, domain_id=graph.domain)
    try:
        # A "plant" with no endpoint at all: what a peer sees of one whose departure was lost.
        hollow = rclpy.create_node(
            "plant", context=ctx, start_parameter_services=False, enable_rosout=False,
            parameter_overrides=[Parameter("start_type_description_service", value=False)])
        hollow.destroy_publisher(hollow._parameter_event_publisher)
        announcer = graph.probe(name="announcer")
        finished = announcer.node.create_publisher(Bool, "/plant/finished", LATCHED_QOS)
        traj = graph.node("trajectory")
        assert traj.wait_for("trajectory section", 60), traj.text()
        assert announcer.spin_until(
            lambda: ("plant", "/") in announcer.node.get_node_names_and_namespaces(), 60)
        finished.publish(Bool(data=True))
        assert announcer.spin_until(lambda: traj.popen.poll() is not None, 60), traj.text()
        assert traj.wait() == 0, traj.text()
        assert "[trajectory] /plant: it has had no endpoint for 0.5 s but its name stays in " \
               "the graph (its departure was lost): not waited for" in traj.text(), traj.text()
        assert "still in the graph 3 s" not in traj.text(), traj.text()
        hollow.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
