"""``uw-manipulator sweep``: every (sample, controller) of a spec, on Dask, into a table.

Run ``r = sample · n_controllers + c``.  Finished rows are written to ``DIR/runs.parquet`` and
``DIR/runs.csv`` every few seconds and at the end, also after Ctrl-C, so ``--resume`` picks up
where a run stopped; ``DIR/spec.yaml`` is the spec the rows belong to.
"""

from __future__ import annotations

import time
from pathlib import Path

from uw_manipulator.names import CONTROLLERS, PLANT, TRAJECTORY
from uw_manipulator.studies import engine, runner, sampling, table
from uw_manipulator.studies.spec import Spec

CHECKPOINT_S = 2.0   # wall seconds between two writes of the table while running


class StudyError(Exception):
    """A study that cannot start or continue (one line, exit 1)."""


def prepare_dir(out: Path, spec: Spec, resume: bool) -> list[dict]:
    """Create ``out`` with its ``spec.yaml``; the rows already there when resuming."""
    copy = out / "spec.yaml"
    if resume:
        if not copy.exists():
            raise StudyError(f"--resume: {out} holds no study (no spec.yaml)")
        if copy.read_text() != spec.text:
            raise StudyError(f"--resume: {copy} differs from {spec.path}; resume with the same "
                             "spec or choose a new --out")
        return table.read(out)
    if (out / table.PARQUET).exists() or copy.exists():
        raise StudyError(f"{out} already holds a study; use --resume to continue it or a new "
                         "--out")
    out.mkdir(parents=True, exist_ok=True)
    copy.write_text(spec.text)
    return []


def tasks_for(spec: Spec, samples: list[sampling.Sample]) -> list[runner.Task]:
    """One task per (sample, controller), paired: every controller gets every sample."""
    out = []
    n = len(spec.controllers)
    for s in samples:
        over = s.overrides()
        for c, kind in enumerate(spec.controllers):
            nodes = (PLANT, TRAJECTORY, CONTROLLERS[kind])
            out.append(runner.Task(s.index * n + c, s.index, kind, spec.files,
                                   {k: v for k, v in over.items() if k in nodes},
                                   spec.duration, spec.max_rate))
    return out


def column_names(spec: Spec, samples) -> tuple[list[str], list]:
    varied = sampling.columns(spec.vary, samples)
    return (["run_id", "sample", "controller", *(c for c, _, _ in varied),
             *runner.RESULT_COLUMNS], varied)


def run_sweep(spec: Spec, out: Path, client, resume: bool = False, order=None,
              log=print) -> dict:
    """Run what is missing from ``out`` on ``client``; returns ``{"rows", "ran", "wall_s"}``.

    ``order`` (a permutation of the missing tasks' positions) only changes the order in which
    runs are submitted: the table does not depend on it.
    """
    samples = sampling.checked(spec, sampling.draw(spec.vary, spec.seed, spec.samples))
    names, varied = column_names(spec, samples)
    done = {r["run_id"]: r for r in prepare_dir(out, spec, resume)}
    tasks = tasks_for(spec, samples)
    by_sample = {s.index: s for s in samples}
    todo = [t for t in tasks if t.run_id not in done]
    if order is not None:
        todo = [todo[i] for i in order]
    log(f"sweep: {len(tasks)} runs ({len(samples)} samples x {len(spec.controllers)} "
        f"controllers, {spec.duration:g} s each)" + (f", {len(done)} already in {out}"
                                                     if done else ""))
    rows = dict(done)
    last = [time.monotonic()]

    def take(results):
        for r in results:
            task = tasks[r["run_id"]]
            s = by_sample[task.sample]
            rows[r["run_id"]] = {"run_id": task.run_id, "sample": task.sample,
                                 "controller": task.controller,
                                 **{c: sampling.value_of(s, k, e) for c, k, e in varied}, **r}
        if time.monotonic() - last[0] > CHECKPOINT_S:
            table.write(out, list(rows.values()), names)
            last[0] = time.monotonic()

    t0 = time.perf_counter()
    try:
        if todo:
            engine.run_all(client, runner.run_batch, todo, take, "sweep", total=len(tasks),
                           done=len(done))
    finally:
        table.write(out, list(rows.values()), names)
    return {"rows": len(rows), "total": len(tasks), "ran": len(todo),
            "wall_s": time.perf_counter() - t0}
