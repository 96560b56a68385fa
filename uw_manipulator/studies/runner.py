"""One run of a study: a controller on a sample's parameters, in the compiled closed loop.

This is what a Dask worker executes.  The parameters are the base files' with the sample's
values on top, validated by the schema and built by the same factories as ``uw-manipulator
simulate``; :func:`params_document` writes them as a params file with which ``simulate
--params`` gives the same run to the bit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from uw_manipulator.graphspec import section_key
from uw_manipulator.names import CONTROLLERS, PLANT, TRAJECTORY
from uw_manipulator.studies.spec import METRICS

#: Row columns of a run's outcome, after run_id, sample, controller and the varied values.
RESULT_COLUMNS = (*(f"{m}_{j}" for m in METRICS for j in (1, 2)), "wall_s", "status",
                  "diverged_at")


@dataclass(frozen=True)
class Task:
    """What a worker needs for one run (picklable, small)."""

    run_id: int
    sample: int
    controller: str
    files: dict          # the base files as schema.load_yaml reads them
    overrides: dict      # {node: {parameter: value}}
    duration: float
    max_rate: float


def node_values(files: dict, overrides: dict, controller: str) -> dict:
    """Validated parameters of the plant, the trajectory and the controller's node."""
    from uw_manipulator import schema

    return {node: schema.node_params(files, node, overrides.get(node))
            for node in (PLANT, TRAJECTORY, CONTROLLERS[controller])}


def simulate_values(values: dict, controller: str, duration: float, max_rate=None):
    """The closed loop of ``uw-manipulator simulate`` on validated ``values``."""
    from uw_manipulator import config
    from uw_manipulator.simulator import simulate_compiled

    plant_p = values[PLANT]
    return simulate_compiled(
        config.build_plant(plant_p),
        config.build_controller(controller, values[CONTROLLERS[controller]]),
        config.build_trajectory(values[TRAJECTORY]), dt=plant_p["dt"], duration=duration,
        substeps=plant_p["substeps"] or None, x0=config.initial_state(plant_p),
        max_rate=max_rate)


def metrics_row(res) -> dict:
    """``<metric>_1``, ``<metric>_2`` of :func:`~uw_manipulator.metrics.summarize`."""
    from uw_manipulator.metrics import summarize

    m = summarize(res)
    return {f"{name}_{j + 1}": float(m[name][j]) for name in METRICS for j in range(2)}


def run(task: Task) -> dict:
    """Simulate and summarise one task: the outcome columns of its row."""
    t0 = time.perf_counter()
    values = node_values(task.files, task.overrides, task.controller)
    res = simulate_values(values, task.controller, task.duration, task.max_rate)
    if res.meta["diverged"]:
        row = {f"{m}_{j}": math.nan for m in METRICS for j in (1, 2)}
        row.update(status="diverged", diverged_at=float(res.t[-1]))
    else:
        row = metrics_row(res)
        row.update(status="ok", diverged_at=math.nan)
    row["wall_s"] = time.perf_counter() - t0
    return {"run_id": task.run_id, **{c: row[c] for c in RESULT_COLUMNS}}


def run_batch(tasks: list[Task]) -> list[dict]:
    """Several tasks in one worker call (fewer round trips for short runs)."""
    return [run(t) for t in tasks]


def warm_up() -> bool:
    """Load the compiled kernels in a worker before the clock starts."""
    for kind in CONTROLLERS:
        simulate_values(node_values({}, {}, kind), kind, 0.002, None)
    return True


def params_document(values: dict, duration: float) -> dict:
    """A ROS params file (as a YAML-ready dict) holding every validated value of a run, with
    the plant's ``duration`` set to the study's: ``simulate --params FILE`` reruns it."""
    doc: dict = {"/**": {"ros__parameters": {"use_sim_time": True}}}
    for node, vals in values.items():
        body: dict = {}
        for name, v in vals.items():
            if node == PLANT and name == "duration":
                v = duration
            parts = name.split(".")
            d = body
            for p in parts[:-1]:
                d = d.setdefault(p, {})
            d[parts[-1]] = v
        doc[section_key(node)] = {"ros__parameters": body}    # in any namespace
    return doc
