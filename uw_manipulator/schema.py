"""The parameter schema shared by the ROS nodes and the offline command line.

Each node's parameters are declared once, in :data:`SCHEMAS`, with default, description, unit,
range and whether a change at runtime is safe.  The nodes declare ROS parameters from these
entries (``--help`` prints them); ``uw-manipulator simulate``, ``sweep`` and ``tune`` read the same
ROS parameter YAML through :func:`load_yaml` and :func:`node_params`.  No numba, rclpy or
scikit-fuzzy here: the command line validates parameters without loading the numerical core.
The core objects are built from validated values by :mod:`uw_manipulator.config`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import yaml

from uw_manipulator import names, rosyaml
from uw_manipulator.fuzzy import HALF_HEIGHT_SIGMA, PAPER_TABLE, SET_NAMES
from uw_manipulator.params import PAPER_AREA, ArmParams


class ParameterError(ValueError):
    """A parameter value outside what is allowed; the message names parameter, value, range."""


def _a(kind: str) -> str:
    """``kind`` with its indefinite article: "a double", "an int"."""
    return f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    ``default`` fixes the type (bool, int, float, str, list of float, list of str).  ``lo``/``hi``
    bound numbers (each element for arrays); ``length`` or ``multiple_of`` constrain arrays;
    ``choices`` constrain strings; ``runtime`` marks changes that are safe while running.
    """

    name: str
    default: object
    description: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    length: int | None = None
    multiple_of: int | None = None
    runtime: bool = False

    @property
    def kind(self) -> str:
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "int"
        if isinstance(d, float):
            return "double"
        if isinstance(d, str):
            return "string"
        if isinstance(d, (list, tuple)) and d and isinstance(d[0], str):
            return "string_array"
        return "double_array"

    def allowed(self) -> str:
        """Human-readable statement of what is allowed."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        if self.lo is not None or self.hi is not None:
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            parts.append(f"{'(' if self.lo_open else '['}{lo}, {hi}]")
        if self.length is not None:
            parts.append(f"exactly {self.length} values")
        if self.multiple_of is not None:
            parts.append(f"a multiple of {self.multiple_of} values")
        if not parts:
            parts.append(_a(self.kind))
        return "; ".join(parts) + (f" ({self.unit})" if self.unit else "")

    def check(self, value):
        """Return the value normalised to the declared type, or raise :class:`ParameterError`."""
        kind = self.kind

        def fail(wrong_type: bool = False):
            allowed = self.allowed()
            if wrong_type and not allowed.startswith(_a(kind)):
                allowed = f"{_a(kind)}, {allowed}"   # '1e3' in quotes is in range, not a double
            raise ParameterError(f"parameter '{self.name}' = {value!r} is not allowed: "
                                 f"expected {allowed}")
        if kind == "bool":
            if not isinstance(value, bool):
                fail(True)
            return value
        if kind == "string":
            if not isinstance(value, str):
                fail(True)
            if self.choices and value not in self.choices:
                fail()
            return value
        if kind == "string_array":
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                fail(True)
            self._check_len(value, fail)
            if self.choices and any(v not in self.choices for v in value):
                fail()
            return list(value)
        if kind in ("int", "double"):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                fail(True)
            if kind == "int" and not float(value).is_integer():
                fail(True)
            self._check_num(value, fail)
            return int(value) if kind == "int" else float(value)
        if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or
                                                       not isinstance(v, (int, float))
                                                       for v in value):
            fail(True)
        self._check_len(value, fail)
        for v in value:
            self._check_num(v, fail)
        return [float(v) for v in value]

    def _check_len(self, value, fail):
        if self.length is not None and len(value) != self.length:
            fail()
        if self.multiple_of is not None and len(value) % self.multiple_of:
            fail()

    def _check_num(self, v, fail):
        if math.isnan(v) or math.isinf(v):
            fail()
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            fail()
        if self.hi is not None and v > self.hi:
            fail()


def _arm_params(prefix: str, runtime: bool = False) -> list[Param]:
    """Physical parameters of an arm (the plant's, or a controller's nominal model)."""
    a = ArmParams()
    p = prefix
    return [
        Param(p + "m1", a.m1, "point mass at the end of link 1", "kg", 0, 1e4, True),
        Param(p + "m2", a.m2, "point mass at the end of link 2", "kg", 0, 1e4, True),
        Param(p + "l1", a.l1, "length of link 1", "m", 0, 100, True),
        Param(p + "l2", a.l2, "length of link 2", "m", 0, 100, True),
        Param(p + "diameter1", a.diameter1, "diameter of link 1 (drag, added mass)", "m", 0, 10,
              True),
        Param(p + "diameter2", a.diameter2, "diameter of link 2 (drag, added mass)", "m", 0, 10,
              True),
        Param(p + "area1", PAPER_AREA, "cross-section of link 1 for its displaced volume; "
              "0 means pi*diameter1^2/4", "m^2", 0, 100),
        Param(p + "area2", PAPER_AREA, "cross-section of link 2 for its displaced volume; "
              "0 means pi*diameter2^2/4", "m^2", 0, 100),
        Param(p + "rho", a.rho, "water density", "kg/m^3", 0, 1e5),
        Param(p + "cd", a.cd, "Morison drag coefficient", "", 0, 100),
        Param(p + "cm", a.cm, "added-mass coefficient", "", 0, 100),
        Param(p + "g", a.g, "gravitational acceleration", "m/s^2", 0, 100),
        Param(p + "drag", True, "include Morison drag"),
        Param(p + "added_mass", True, "include added mass"),
        Param(p + "buoyancy", True, "include buoyancy (net weight m - rho V)"),
        Param(p + "gravity", True, "include gravity"),
        Param(p + "current", [0.0, 0.0], "uniform water velocity (w_x, w_y)", "m/s", -100, 100,
              length=2),
    ]


_DT = Param("dt", 1e-3, "control period and plant step T_s", "s", 0, 1.0, True)

PLANT = [
    _DT,
    Param("substeps", 0, "RK4 substeps per step; 0 picks the fewest with substep <= 0.25 ms",
          "", 0, 100000),
    Param("duration", 10.0, "simulated time after which the plant stops; 0 runs forever", "s",
          0, 1e7),
    Param("mode", "lockstep", "lockstep: wait for one command per state; realtime: step on a "
          "wall timer with the last command held", choices=("lockstep", "realtime")),
    Param("command_timeout", 5.0, "lockstep: wall time to wait for a command before failing",
          "s", 0, 3600, True),
    Param("controller_grace", 2.0, "lockstep: wall time a second publisher of the command "
          "topic is borne (another graph's controller, leaving) before the plant fails; its "
          "commands are dropped meanwhile", "s", 0, 3600),
    Param("startup_timeout", 60.0, "wall time to wait for controller and subscribers at start",
          "s", 0, 3600, True),
    Param("startup_subscribers", 1, "lockstep: number of /joint_states subscriptions to wait "
          "for before the first step (controller, plus recorder when recording)", "", 1, 100),
    Param("stats_subscribers", 0, "number of ~/stats subscriptions to wait for before the "
          "first step (uw-manipulator run's progress monitor, which shows the final statistics "
          "only if it is matched before the plant leaves)", "", 0, 100),
    Param("wait_for", [""], "lockstep: latched std_msgs/Bool ready topics (published by the "
          "trajectory, controller and recorder nodes as ~/ready) to wait for before the "
          "first step; [''] waits only for the graph to look complete"),
    Param("max_recorder_lag", 200, "lockstep, with a recorder in wait_for: hold the next state "
          "while it is more than this many steps ahead of the last tick the recorder has taken "
          "(its ~/recorded), so that a recorder short of CPU never loses a message to a full "
          "history (depth 1000); 0: never hold", "", 0, 900),
    Param("initial_position", [0.0, 0.0], "initial joint angles", "rad", -100, 100, length=2),
    Param("initial_velocity", [0.0, 0.0], "initial joint rates", "rad/s", -1e4, 1e4, length=2),
    *_arm_params(""),
    Param("disturbance", [], "external torque terms, 4 numbers each: joint (1|2), amplitude "
          "N·m, omega rad/s, phase rad; tau_d = sum a*sin(omega t + phase)", "", -1e9, 1e9,
          multiple_of=4),
    Param("max_command", 1e6, "commands with any |tau| above this are rejected", "N·m", 0, 1e12,
          True, runtime=True),
    Param("on_bad_command", "hold", "torque after a rejected command: hold the last valid one "
          "or apply zero", choices=("hold", "zero"), runtime=True),
    Param("publish_breakdown", True, "publish drag, added-mass and net-weight torques on ~/"),
    Param("breakdown_period", 0.001, "sim time between two ~/torque_breakdown messages (every "
          "step at T_s = 1 ms, every 10th at 0.1 ms); 0: every step", "s", 0, 3600),
    Param("publish_markers", True, "publish a visualization_msgs/MarkerArray of the arm"),
    Param("marker_period", 0.02, "sim time between two marker publications; 0: every step",
          "s", 0, 3600),
    Param("stats_period", 1.0, "wall time between two ~/stats publications and progress "
          "lines; 0: only at the end", "s", 0, 3600),
]

_STOP_WITH_PLANT = Param("stop_with_plant", True, "exit 0 once the plant announces the end of its "
                         "run on plant/finished; false: keep running, a plant started again "
                         "begins a new run")

_READY_SUBSCRIBERS = Param(
    "ready_subscribers", 1, "lockstep: subscriptions the node's output (the trajectory's "
    "reference, the controller's command) must have matched before the node reports ~/ready: "
    "the controller or the plant, plus a recorder when recording (a recorder's reader sees our "
    "writer before our writer sees it; what we sent meanwhile would never reach the bag)",
    "", 1, 100)


def _nice(default: int) -> Param:
    return Param("nice", default, "niceness added to every thread of the node's process once "
                 "it is up (Linux; a lower CPU priority): a node off a lockstep step's critical "
                 "path then leaves the CPU to plant and controller when all wake at once", "",
                 0, 19)


TRAJECTORY = [
    _DT,
    _STOP_WITH_PLANT,
    _READY_SUBSCRIBERS,
    _nice(10),
    Param("lookahead", 4, "also publish the references of this many following steps "
          "(t_k + j·dt) on each /clock tick, so the controller has its reference before the "
          "state arrives and the trajectory is off the lockstep critical path; 0: only t_k",
          "", 0, 100),
    Param("preset", "section42", "section41 / section42 (the paper's), or sinusoid, constant, "
          "quintic built from the parameters below",
          choices=("section41", "section42", "sinusoid", "constant", "quintic")),
    Param("joint1_terms", [1.0, 1.0, 0.0], "sinusoid: (amplitude rad, omega rad/s, phase rad) "
          "triples for joint 1", "", -1e6, 1e6, multiple_of=3),
    Param("joint2_terms", [1.0, 1.0, 0.0], "sinusoid: triples for joint 2", "", -1e6, 1e6,
          multiple_of=3),
    Param("offset", [0.0, 0.0], "sinusoid: constant part per joint", "rad", -100, 100, length=2),
    Param("hold_position", [0.0, 0.0], "constant: pose to hold", "rad", -100, 100, length=2),
    Param("start", [0.0, 0.0], "quintic: start pose", "rad", -100, 100, length=2),
    Param("goal", [1.0, 1.0], "quintic: goal pose", "rad", -100, 100, length=2),
    Param("t_start", 0.0, "quintic: start time of the move", "s", 0, 1e7),
    Param("move_duration", 2.0, "quintic: duration of the move", "s", 0, 1e7, True),
]

_GAINS = [
    _DT,
    Param("kp", [50.0, 50.0], "sliding surface proportional gain per joint", "1/s", 0, 1e9,
          True, length=2, runtime=True),
    Param("ki", [20.0, 20.0], "sliding surface integral gain per joint", "1/s^2", 0, 1e9,
          length=2, runtime=True),
    Param("kd", [5.0, 5.0], "sliding surface derivative gain per joint", "", 0, 1e9, True,
          length=2, runtime=True),
]
_COMMON = [
    _STOP_WITH_PLANT,
    _READY_SUBSCRIBERS,
    Param("tau_max", [0.0, 0.0], "torque limit per joint; 0 means none", "N·m", 0, 1e12,
          length=2, runtime=True),
    Param("use_nominal_model", True, "include the model term (tau_eq) from the nominal model"),
    *_arm_params("nominal."),
]

SMC_CONTROLLER = [*_GAINS, Param("epsilon", [3500.0, 2500.0], "switching gain eps_sw per joint",
                                 "N·m", 0, 1e12, length=2, runtime=True), *_COMMON]
BSMC_CONTROLLER = [*_GAINS, Param("epsilon", [3500.0, 2500.0], "switching gain per joint",
                                  "N·m", 0, 1e12, length=2, runtime=True),
                   Param("boundary_layer", [200.0, 200.0], "boundary-layer width phi per "
                         "joint", "", 0, 1e12, True, length=2, runtime=True), *_COMMON]
FSMC_CONTROLLER = [
    *_GAINS,
    Param("epsilon", [1000.0, 750.0], "fuzzy output gain eps_f per joint", "N·m", 0, 1e12,
          length=2, runtime=True),
    Param("s_scale", [30.0, 30.0], "normalisation S_s of s per joint", "", 0, 1e12, True,
          length=2, runtime=True),
    Param("sdot_scale", [1e5, 1e5], "normalisation S_sdot of ds/dt per joint", "1/s", 0, 1e15,
          True, length=2, runtime=True),
    Param("fuzzy.universe_points", 201, "samples of the universe [-1, 1]", "", 3, 100001),
    Param("fuzzy.sigma_input", HALF_HEIGHT_SIGMA, "width of the input Gaussian sets", "", 0,
          100, True),
    Param("fuzzy.sigma_output", HALF_HEIGHT_SIGMA, "width of the output Gaussian sets", "", 0,
          100, True),
    Param("fuzzy.rules", [c for row in PAPER_TABLE for c in row], "25 output sets, rows s = "
          "NB..PB, columns sdot = NB..PB", choices=SET_NAMES, length=25),
    Param("fuzzy.lookup_points", 0, "0: exact inference; n > 2: bilinear lookup surface of n x n",
          "", 0, 5001),
    *_COMMON,
]
CTPD_CONTROLLER = [
    _DT,
    Param("kp", [100.0, 100.0], "position gain per joint", "1/s^2", 0, 1e9, length=2,
          runtime=True),
    Param("kv", [20.0, 20.0], "velocity gain per joint", "1/s", 0, 1e9, length=2, runtime=True),
    *_COMMON,
]

RECORDER = [
    Param("bag", "", "bag directory to create; empty: uw_bag_<date>_<time> in the working "
          "directory"),
    Param("topics", [""], "topics to record; [''] records every topic"),
    Param("regex", "", "record topics whose name matches this regular expression"),
    Param("exclude", "^/(rosout|parameter_events)$", "do not record topics matching this"),
    Param("subscribe_at_start", [""], "topic=type pairs to subscribe to before they are "
          "discovered, so that no early message is lost"),
    Param("compression", "zstd", "MCAP chunk compression", choices=("zstd", "lz4", "none")),
    Param("chunk_size", 262144, "bytes per MCAP chunk", "B", 1024, 2**30),
    Param("flush_period", 1.0, "wall time between chunk flushes (data safe after kill -9); "
          "0: only when a chunk is full", "s", 0, 3600),
    Param("discovery_period", 0.2, "wall time between looks for new topics; 0: only the "
          "topics subscribed at start", "s", 0, 3600),
    Param("min_free_mb", 64, "refuse to start with less free disk space", "MiB", 0, 2**20),
    Param("max_stamp_lead", 1.0, "a message whose header stamp is at most this far after its "
          "sim time of sending is logged at its stamp (references sent ahead); 0: never",
          "s", 0, 3600),
    Param("max_hold", 0.5, "longest wall time a message waits for the /clock tick that follows "
          "it (which fixes its log time) before it is logged at the latest tick", "s", 0, 3600),
    Param("depth", 1000, "history depth of each recording subscription (messages the DDS "
          "layer holds for us between two takes)", "", 1, 1000000),
    Param("batch_period", 0.002, "shortest wall time between two takes: messages arriving "
          "meanwhile are taken and written together (fewer wake-ups); 0: take at every arrival",
          "s", 0, 1),
    Param("stats_period", 1.0, "wall time between two ~/stats publications (messages and "
          "losses per topic); 0: only at the end", "s", 0, 3600),
    Param("progress_period", 0.01, "shortest wall time between two ~/recorded publications "
          "(the latest /clock tick taken, which a lockstep plant keeps within max_recorder_lag "
          "steps of); 0: after every take that brought a tick", "s", 0, 1),
    _nice(19),
    _STOP_WITH_PLANT,
    Param("finish_timeout", 5.0, "after plant/finished, longest wait for the other publishers "
          "of recorded topics to leave (they leave once we have acknowledged everything)",
          "s", 0, 3600),
]

PLAYER = [
    Param("bag", "", "bag directory (or .mcap file) to replay"),
    Param("rate", 1.0, "playback speed factor", "", 0, 1e6, True),
    Param("loop", False, "start again at the end, without the bag's plant/finished (a loop "
          "does not end: the nodes that stop with the plant keep running)"),
    Param("topics", [""], "topics to replay; [''] replays all"),
    Param("start", 0.0, "skip this much of the bag", "s", 0, 1e9),
    Param("publish_clock", True, "publish /clock from the bag's /clock messages (or log "
          "times)"),
    Param("startup_delay", 0.5, "wall time to let subscribers connect before playing", "s", 0,
          3600),
    Param("wait_for_subscribers", 0, "before playing, wait until every topic has this many "
          "subscribers (at most startup_timeout)", "", 0, 1000),
    Param("startup_timeout", 30.0, "longest wait for subscribers", "s", 0, 3600),
]

SCHEMAS = {
    "plant": PLANT,
    "trajectory": TRAJECTORY,
    "smc_controller": SMC_CONTROLLER,
    "fsmc_controller": FSMC_CONTROLLER,
    "bsmc_controller": BSMC_CONTROLLER,
    "ctpd_controller": CTPD_CONTROLLER,
    "recorder": RECORDER,
    "player": PLAYER,
}
#: Controller kind -> node name (spelled once, in :mod:`uw_manipulator.names`).
CONTROLLER_NODES = names.CONTROLLERS


def schema(node: str) -> dict[str, Param]:
    return {p.name: p for p in SCHEMAS[node]}


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + str(k)] = v
    return out


def fully_qualified(node: str, namespace: str = "/") -> str:
    """``/namespace/node`` as rcl spells a node's fully qualified name."""
    ns = namespace.strip("/")
    return f"/{ns}/{node}" if ns else f"/{node}"


def applies_to(pattern: str, node_fqn: str) -> bool:
    """Whether the parameter-file key ``pattern`` applies to the node ``node_fqn``, as rcl
    decides: a key without a leading '/' is absolute all the same; ``*`` stands for one name
    token, ``**`` for any number (``/**`` matches every node, ``/**/plant`` every node named
    plant in any namespace)."""
    tokens = [t for t in pattern.strip().strip("/").split("/") if t]
    rx = ""
    for tok in tokens:
        if tok == "**":
            rx += "(/[^/]+)*"
        elif tok == "*":
            rx += "/[^/]+"
        else:
            rx += "/" + re.escape(tok)
    return re.fullmatch(rx or "/", node_fqn) is not None


class ParamFiles(list):
    """The sections of ROS 2 parameter files, ``(key, {param: value})`` in the order rcl applies
    them: file by file, key by key (a later section overrides an earlier one)."""

    def items(self):
        return iter(self)

    def keys(self):
        return [k for k, _ in self]

    def get(self, key: str, default=None) -> dict | None:
        """Every value of the sections keyed ``key``, later ones winning."""
        out, found = {}, False
        for k, body in self:
            if k == key:
                out.update(body)
                found = True
        return out if found else default

    def __contains__(self, key) -> bool:
        return any(k == key for k, _ in self)


def load_yaml(paths) -> ParamFiles:
    """Read ROS 2 parameter files: their sections in order, parameter names flattened
    (``nominal: {drag: false}`` -> ``nominal.drag``)."""
    sections = ParamFiles()
    for path in paths:
        try:
            with open(path) as fh:
                doc = rosyaml.load(fh) or {}
        except (yaml.YAMLError, ValueError) as exc:     # ValueError: not UTF-8
            raise ParameterError(f"{path}: {rosyaml.error_line(exc)}") from None
        if not isinstance(doc, dict):
            raise ParameterError(f"{path}: not a ROS parameter file (top level is not a map)")
        _sections(doc, "", path, sections)
    return sections


def _sections(doc: dict, prefix: str, path, out: ParamFiles) -> None:
    """The sections of a parameter file's map, nested namespaces too (rcl's ``arm1: {plant:
    {ros__parameters: ...}}`` is the section ``arm1/plant``)."""
    for key, body in doc.items():
        name = f"{prefix}/{key}" if prefix else str(key)
        if isinstance(body, dict) and "ros__parameters" in body:
            params = body["ros__parameters"] or {}
            if not isinstance(params, dict):
                raise ParameterError(f"{path}: section '{name}': ros__parameters is not a map")
            out.append((name, _flatten(params)))
        elif isinstance(body, dict) and body:
            _sections(body, name, path, out)
        else:
            raise ParameterError(f"{path}: section '{name}' has no ros__parameters")


def node_params(files, node: str, overrides: dict | None = None, strict: bool = True,
                namespace: str = "/") -> dict:
    """Validated parameters of ``node`` (in ``namespace``): defaults, then the matching file
    sections in order, then ``overrides``.

    Unknown names in a section meant for this node by name (``plant:``, ``/**/plant:``) are an
    error when ``strict``; sections for every node (``/**``) may hold parameters meant for
    others, such as ``use_sim_time``.
    """
    spec = schema(node)
    fqn = fully_qualified(node, namespace)
    if strict:
        check_own_sections(files, node, fqn)
    values = {name: p.default for name, p in spec.items()}
    for key, body in files.items():
        if applies_to(key, fqn):
            values.update((name, v) for name, v in body.items() if name in spec)
    values.update(overrides or {})
    return {name: spec[name].check(v) for name, v in values.items()}


#: Parameters rclpy declares on every node: a reloaded ``ros2 param dump`` holds them (and
#: ``qos_overrides.*`` entries), and they are nobody's typo.
RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def check_own_sections(files, node: str, fqn: str) -> None:
    """Raise :class:`ParameterError` for a name that a section meant for the node ``fqn`` by
    name (``plant:``, ``/**/plant:``, ``/arm1/plant:``) gives but the schema of ``node`` does
    not declare (nor rclpy): a typo such as ``durtion``.  Sections for every node (``/**``)
    may hold parameters of other nodes, even of other packages, and are not checked."""
    name_of = fqn.rsplit("/", 1)[-1]
    for key, body in files.items():
        if not applies_to(key, fqn) or key.strip().rstrip("/").split("/")[-1] != name_of:
            continue
        for name in body:
            if is_foreign(name, node):
                raise ParameterError(unknown_parameter(name, node, f"section '{key}'"))


def is_foreign(name: str, node: str) -> bool:
    """Whether ``name`` is neither a parameter of ``node`` nor one rclpy declares itself."""
    return (name not in schema(node) and name not in RCLPY_PARAMETERS
            and not name.startswith("qos_overrides."))


def unknown_parameter(name: str, node: str, where: str) -> str:
    """The one line for a name ``node`` does not have, given ``where`` (a section, ``-p``)."""
    import difflib

    known = sorted(schema(node))
    near = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean '{near[0]}'?" if near else f"; known: {', '.join(known)}"
    return f"parameter '{name}' is not a parameter of {node} ({where}){hint}"


def node_help(node: str) -> str:
    """``<exe> --help``: what the node does and its parameters (default, allowed, runtime)."""
    rows = [(p.name, repr(p.default) if not isinstance(p.default, float) else f"{p.default:g}",
             p.allowed(), "runtime" if p.runtime else "", p.description)
            for p in SCHEMAS[node]]
    width = max(len(r[0]) for r in rows)
    lines = [f"usage: ros2 run {names.PACKAGE} {node} [--ros-args [-p NAME:=VALUE]... "
             "[--params-file FILE] [-r FROM:=TO]...]",
             f"       uw-manipulator node {node} [--ros-args ...]", "",
             f"{node}: {names.ROLES.get(node, '')}.", "",
             "Parameters (node parameters, set with -p or a --params-file section "
             f"'{node}:'; 'runtime' ones also with ros2 param set):"]
    for name, default, allowed, runtime, desc in rows:
        lines.append(f"  {name:<{width}}  {desc}")
        lines.append(f"  {'':<{width}}    default {default}; allowed {allowed}"
                     + (f"; {runtime}" if runtime else ""))
    return "\n".join(lines) + "\n"


def schema_markdown() -> str:
    """Parameter tables of every node (the README's parameter section is made with this)."""
    out = []
    for node, params in SCHEMAS.items():
        out.append(f"#### `{node}`\n\n| parameter | default | allowed | runtime | meaning |\n"
                   "|---|---|---|---|---|")
        for p in params:
            default = p.default
            if isinstance(default, float):
                default = f"{default:g}"
            if node.endswith("controller") and p.name.startswith("nominal."):
                continue
            out.append(f"| `{p.name}` | `{default}` | {p.allowed()} | "
                       f"{'yes' if p.runtime else 'no'} | {p.description} |")
        if node.endswith("controller"):
            out.append("| `nominal.*` | as the plant's | as the plant's | no | the controller's "
                       "nominal model: every arm parameter of the plant, prefixed `nominal.` |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(schema_markdown())
