"""The names every layer shares: executables, controllers, topics and their types.

Standard library only, so that ``setup.py``, the command line, the launcher, the launch file,
the nodes and the tests can all read it without pulling in numba, rclpy or matplotlib.

Topic names are written as the nodes use them.  The four contract topics other than ``/clock``
are *relative*: at the root namespace they resolve to ``/joint_states``,
``/reference_trajectory`` and ``/effort_controller/commands`` as INTERFACES.md fixes, and under a
pushed namespace (``-r __ns:=/arm1``) they move with it.  ``/clock`` stays global, as sim time is.
``~/`` names are private to the node that publishes them.
"""

from __future__ import annotations

PACKAGE = "uw_manipulator"

#: Controller kind (``--controller``) -> node and executable name.
CONTROLLERS = {"smc": "smc_controller", "fsmc": "fsmc_controller",
               "bsmc": "bsmc_controller", "ctpd": "ctpd_controller"}

PLANT = "plant"
TRAJECTORY = "trajectory"
RECORDER = "recorder"
PLAYER = "player"

#: Every node executable (``ros2 run uw_manipulator <exe>``); the node has the same name.
EXECUTABLES = (PLANT, TRAJECTORY, *CONTROLLERS.values(), RECORDER, PLAYER)

#: What each executable does (INTERFACES.md's table; ``<exe> --help`` prints it).
ROLES = {
    PLANT: "integrates the arm dynamics (MODEL.md); publishes joint_states and /clock",
    TRAJECTORY: "publishes the desired joint trajectory on reference_trajectory",
    "smc_controller": "PID-surface sliding mode controller (sign switching)",
    "fsmc_controller": "fuzzy-logic sliding mode controller",
    "bsmc_controller": "boundary-layer sliding mode controller",
    "ctpd_controller": "computed-torque PD controller (Section 4.1's hydro-blind controller)",
    RECORDER: "records topics to a rosbag2-layout MCAP bag",
    PLAYER: "replays a bag onto the graph",
}

JOINT_NAMES = ("joint1", "joint2")

#: The order in which the nodes of a graph leave it: a node deletes its DDS participant only once
#: the nodes before it have gone (see ``SchemaNode.wait_for_predecessors``).
STOP_ORDER = (PLANT, TRAJECTORY, *CONTROLLERS.values(), PLAYER, RECORDER)


def stop_rank(node: str) -> int | None:
    """Place of ``node`` in :data:`STOP_ORDER` (controllers share one), None for other nodes."""
    if node in CONTROLLERS.values():
        return STOP_ORDER.index(next(iter(CONTROLLERS.values())))
    return STOP_ORDER.index(node) if node in STOP_ORDER else None

# -- topics -----------------------------------------------------------------------------------
CLOCK = "/clock"
JOINT_STATES = "joint_states"
REFERENCE = "reference_trajectory"
COMMANDS = "effort_controller/commands"
#: The plant's private topics.
TORQUE_BREAKDOWN = "~/torque_breakdown"
MARKERS = "~/markers"
STATS = "~/stats"
#: Latched std_msgs/Bool: the plant reached its ``duration`` (the orderly end of a run).
FINISHED = "~/finished"
#: A controller's private topic.
INTERNALS = "~/internals"
#: Latched std_msgs/Bool of every node taking part in the start-up handshake.
READY = "~/ready"
#: Latched rosgraph_msgs/Clock of the recorder: the latest /clock tick it has taken (what was sent
#: before it is out of the DDS histories, written or held for its log time).  A lockstep plant
#: that waits for a recorder keeps within ``max_recorder_lag`` steps of it.
RECORDED = "~/recorded"
#: diagnostic_msgs/DiagnosticArray, the ROS convention (relative: it follows a namespace):
#: a controller reports there when it holds a state without a reference.
DIAGNOSTICS = "diagnostics"

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
TRAJECTORY_TYPE = "trajectory_msgs/msg/JointTrajectory"
ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
DIAGNOSTIC_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"
BOOL_TYPE = "std_msgs/msg/Bool"


def resolve(name: str, namespace: str = "/", node: str | None = None) -> str:
    """The fully qualified topic ``name`` as a node ``node`` in ``namespace`` resolves it.

    >>> resolve(JOINT_STATES, "/arm1")
    '/arm1/joint_states'
    >>> resolve(FINISHED, "/arm1", PLANT)
    '/arm1/plant/finished'
    >>> resolve(CLOCK, "/arm1")
    '/clock'
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    if name.startswith("/"):
        return name
    if name.startswith("~/"):
        if node is None:
            raise ValueError(f"private name {name!r} needs the node it belongs to")
        return f"{ns}/{node}/{name[2:]}"
    return f"{ns}/{name}"


def plant_finished(namespace: str = "/") -> str:
    """The topic on which the plant of ``namespace`` announces the end of its run."""
    return resolve(FINISHED, namespace, PLANT)


def plant_finished_relative() -> str:
    """The plant's end-of-run topic as the other nodes subscribe to it: relative, so that it
    follows a pushed namespace (and can be remapped like any topic)."""
    return f"{PLANT}/{FINISHED[2:]}"


def ready_topic(node: str, namespace: str = "/") -> str:
    """The latched readiness flag of ``node``."""
    return resolve(READY, namespace, node)


def beside(topic: str, private: str) -> str:
    """The private topic ``private`` (``~/name``) of the node whose private topic ``topic`` is:
    ``beside('/arm1/recorder/ready', RECORDED) == '/arm1/recorder/recorded'``."""
    return topic.rstrip("/").rsplit("/", 1)[0] + "/" + private[2:]


def graph_topics(controller: str, namespace: str = "/") -> list[tuple[str, str]]:
    """Every topic a graph with ``controller`` publishes, as ``(topic, type)``: what
    ``uw-manipulator run`` and the launch file record."""
    node = CONTROLLERS[controller]
    return [(CLOCK, CLOCK_TYPE),
            (resolve(JOINT_STATES, namespace), JOINT_STATE_TYPE),
            (resolve(REFERENCE, namespace), TRAJECTORY_TYPE),
            (resolve(COMMANDS, namespace), ARRAY_TYPE),
            (resolve(INTERNALS, namespace, node), ARRAY_TYPE),
            (resolve(TORQUE_BREAKDOWN, namespace, PLANT), ARRAY_TYPE),
            (resolve(MARKERS, namespace, PLANT), MARKERS_TYPE),
            (resolve(STATS, namespace, PLANT), DIAGNOSTIC_TYPE),
            (resolve(FINISHED, namespace, PLANT), BOOL_TYPE)]


def topic_type_list(pairs) -> list[str]:
    """``(topic, type)`` pairs as the recorder's ``subscribe_at_start`` entries ``topic=type``."""
    return [f"{t}={ty}" for t, ty in pairs]
