"""What one graph is made of: its nodes, the per-run parameter overlay, the topics it records.

``uw-manipulator run`` (:mod:`uw_manipulator.launcher`) and the launch file both build their graph
from here, so that they start the same nodes with the same settings.  Standard library and yaml
only: no numba, rclpy or launch.

Per-run settings go in an *overlay* parameter file keyed by node name: rcl gives a node's own
section of a parameter file precedence over ``-p`` and ``/**`` values, so a ``duration`` given on
the command line must be written there to win over the ``plant:`` section of ``paper.yaml``.
"""

from __future__ import annotations

from pathlib import Path

from uw_manipulator import names, rosyaml


def graph_nodes(controller: str, record: bool) -> list[tuple[str, str]]:
    """``(node name, executable)`` of the graph, in the order they are started."""
    if controller not in names.CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; expected one of "
                         f"{', '.join(names.CONTROLLERS)}")
    ctrl = names.CONTROLLERS[controller]
    nodes = [(names.TRAJECTORY, names.TRAJECTORY), (ctrl, ctrl), (names.PLANT, names.PLANT)]
    if record:
        nodes.insert(0, (names.RECORDER, names.RECORDER))
    return nodes


def _counts_asked_for(params, namespace: str):
    """``(node, name) -> value`` in the parameter files ``params``, read once (0 where they
    cannot be read: the node itself then reports the bad file or value, with exit 1)."""
    from uw_manipulator import schema

    try:
        files = schema.load_yaml(params) if params else None
    except (OSError, AttributeError, ValueError):    # ValueError: ParameterError, bad YAML
        files = None

    def asked(node: str, name: str) -> int:
        if files is None:
            return 0
        try:
            return int(schema.node_params(files, node, strict=False,
                                          namespace=namespace)[name])
        except (ValueError, TypeError):
            return 0
    return asked


def overlay(controller: str, *, mode: str | None = None, duration: float | None = None,
            bag: str | Path | None = None, plant: dict | None = None,
            namespace: str = "/", params=(), stats_readers: int = 0) -> dict[str, dict]:
    """Per-run parameters ``{node: {name: value}}`` of a graph with ``controller`` that runs
    with the parameter files ``params``.

    The plant waits for the ready flags of the other nodes (the lockstep start-up handshake)
    and, when recording (``bag`` given), for a second ``joint_states`` subscriber, and the
    trajectory and controller for a second subscriber of their outputs; the recorder
    subscribes at once to every topic the graph publishes.  With ``stats_readers``, the plant
    also waits for that many subscribers of its ``~/stats`` (a progress monitor's: one that
    matched only after a short run had ended would see no statistics at all), besides the
    recorder's.  The overlay is read last, so a larger count that ``plant`` or ``params`` ask
    for (a user's Foxglove bridge or probe) is kept.
    """
    ctrl = names.CONTROLLERS[controller]
    waited = [names.TRAJECTORY, ctrl] + ([names.RECORDER] if bag is not None else [])
    plant_p = dict(plant or {})
    asked = _counts_asked_for(params, namespace)

    def at_least(node: str, name: str, n: int, given: dict) -> int:
        return max(n, int(given.get(name, 0)) or asked(node, name))
    # Relative ready topics, so that they follow a pushed namespace.
    plant_p["wait_for"] = [f"{n}/{names.READY[2:]}" for n in waited]
    plant_p["startup_subscribers"] = at_least(names.PLANT, "startup_subscribers",
                                              2 if bag is not None else 1, plant_p)
    if stats_readers:
        # The recorder subscribes to ~/stats too: on top of it, as for the states.
        plant_p["stats_subscribers"] = at_least(names.PLANT, "stats_subscribers",
                                                stats_readers + (bag is not None), plant_p)
    if mode:
        plant_p["mode"] = mode
    if duration is not None:
        plant_p["duration"] = float(duration)
    out = {names.PLANT: plant_p}
    if bag is not None:
        # The trajectory's reference and the controller's command reach the recorder too
        # before they report ready.
        for node in (names.TRAJECTORY, ctrl):
            out[node] = {"ready_subscribers": at_least(node, "ready_subscribers", 2, {})}
        out[names.RECORDER] = {
            "bag": str(bag),
            "subscribe_at_start": names.topic_type_list(names.graph_topics(controller,
                                                                           namespace))}
    return out


def section_key(node: str) -> str:
    """The parameter-file key of ``node`` in any namespace (rcl's ``/**/node``)."""
    return f"/**/{node}"


def overlay_yaml(values: dict[str, dict]) -> str:
    """An overlay as the text of a ROS 2 parameter file, keyed ``/**/<node>`` so that it applies
    in a pushed namespace too."""
    return rosyaml.dump({section_key(node): {"ros__parameters": params}
                         for node, params in values.items()}, sort_keys=False)


def write_overlay(path: Path, values: dict[str, dict]) -> Path:
    """Write an overlay parameter file; its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(overlay_yaml(values))
    return path
