"""``uw-manipulator tune``: an Optuna search of controller gains, optionally robust over model
mismatch, with the trials' runs spread over the same Dask cluster as sweeps.

A trial's cost is Σ_metric weight · (joint 1 + joint 2) of :func:`~uw_manipulator.metrics.summarize`
for one run on the base files, or, with ``robust_over``, the mean (or a quantile) of that cost
over the first ``samples`` draws of the spec's ``vary`` block, the same draws for every trial
(common random numbers: trials differ only by their gains).  A diverged run costs
:data:`PENALTY`.  The driver alone talks to the storage (ask and tell), so SQLite is safe.
Trial 0 is the base files' gains ("default"), the reference of the before/after comparison.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from uw_manipulator import graphspec
from uw_manipulator.names import CONTROLLERS, PLANT, TRAJECTORY
from uw_manipulator.studies import engine, runner, sampling
from uw_manipulator.studies.report import html_page, pyplot
from uw_manipulator.studies.spec import Spec
from uw_manipulator.studies.sweep import StudyError

#: Cost of a run that diverged (or whose objective is not finite).
PENALTY = 1e6


def run_cost(row: dict, objective: dict) -> float:
    """Weighted sum of the objective's metrics over both joints; :data:`PENALTY` if diverged."""
    if row["status"] != "ok":
        return PENALTY
    c = sum(w * (row[f"{m}_1"] + row[f"{m}_2"]) for m, w in objective.items())
    return c if math.isfinite(c) else PENALTY


def trial_cost(costs: list[float], quantile: float | None) -> float:
    return float(np.mean(costs) if quantile is None else np.quantile(costs, quantile))


def suggest(trial, spec: Spec) -> dict:
    """The trial's gains as ``{parameter: value}`` of the controller node."""
    out = {}
    for s in spec.search:
        vals = [trial.suggest_float(n, lo, hi, log=s.log)
                for n, lo, hi in zip(s.names(), s.low, s.high)]
        out[s.param.name] = vals[0] if s.param.kind == "double" else vals
    return out


def default_params(spec: Spec) -> dict:
    """The base files' values of the searched parameters, as Optuna parameters."""
    base = spec.base_values(CONTROLLERS[spec.controllers[0]])
    out = {}
    for s in spec.search:
        v = np.atleast_1d(base[s.param.name]).tolist()
        out.update(zip(s.names(), v))
    return out


def _samples(spec: Spec) -> list[sampling.Sample]:
    if spec.robust_samples:
        return sampling.checked(spec, sampling.draw(spec.vary, spec.seed, spec.robust_samples))
    return [sampling.Sample(0, {})]


def _tasks(spec, samples, gains, trial_number) -> list[runner.Task]:
    kind = spec.controllers[0]
    node = CONTROLLERS[kind]
    out = []
    for s in samples:
        over = {k: dict(v) for k, v in s.overrides().items() if k in (PLANT, TRAJECTORY, node)}
        over.setdefault(node, {}).update(gains)
        out.append(runner.Task(trial_number * len(samples) + s.index, s.index, kind, spec.files,
                               over, spec.duration, spec.max_rate))
    return out


def _open_study(spec: Spec, out: Path, storage: str | None):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    url = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    sampler = optuna.samplers.TPESampler(seed=spec.seed, constant_liar=True,
                                         n_startup_trials=min(10, max(2, spec.trials // 5)))
    return optuna.create_study(study_name=spec.path.stem, storage=url, direction="minimize",
                               sampler=sampler, load_if_exists=True)


def run_tune(spec: Spec, out: Path, client, trials: int | None = None,
             storage: str | None = None) -> dict:
    """Run trials until the study holds ``trials`` (default: the spec's) finished ones; write
    ``best.yaml``, ``trials.csv`` and ``report/``."""
    import optuna
    from distributed import as_completed
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    copy = out / "spec.yaml"
    if copy.exists() and copy.read_text() != spec.text:
        raise StudyError(f"{copy} differs from {spec.path}: a study continues only with its own "
                         "spec; choose a new --out")
    copy.write_text(spec.text)
    study = _open_study(spec, out, storage)
    target = trials or spec.trials
    finished = [t for t in study.trials if t.state.is_finished()]
    if not study.trials:
        study.enqueue_trial(default_params(spec), user_attrs={"default": True})
    samples = _samples(spec)
    parallel = engine.worker_count(client)
    done = len([t for t in finished if t.state == optuna.trial.TrialState.COMPLETE])
    bar = tqdm(total=target, initial=min(done, target), desc="tune", unit="trials",
               dynamic_ncols=True, mininterval=0.5)
    flying: dict = {}     # trial number -> [trial, costs so far]
    ac = as_completed()
    t0 = time.perf_counter()
    ran = 0

    def launch():
        trial = study.ask()
        gains = suggest(trial, spec)
        flying[trial.number] = [trial, []]
        for task in _tasks(spec, samples, gains, trial.number):
            ac.add(client.submit(runner.run, task, pure=False, key=f"trial-{trial.number}-"
                                 f"{task.sample}-{time.monotonic_ns()}"))
    try:
        while done + len(flying) < target and len(flying) < parallel:
            launch()
        for future in ac:
            row = future.result()
            number = row["run_id"] // len(samples)
            entry = flying[number]
            entry[1].append(run_cost(row, spec.objective))
            if len(entry[1]) < len(samples):
                continue
            study.tell(entry[0], trial_cost(entry[1], spec.robust_quantile))
            del flying[number]
            done += 1
            ran += 1
            bar.update(1)
            bar.set_postfix(best=f"{study.best_value:.4g}")
            while done + len(flying) < target and len(flying) < parallel:
                launch()
    except BaseException:
        for trial, _ in flying.values():
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
        client.cancel(list(ac.futures))
        raise
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    return {**write_outputs(spec, out, study), "ran": ran, "wall_s": wall}


def best_overlay(spec: Spec, params: dict) -> dict:
    """The tuned controller's searched parameters, ``{node: {name: value}}`` (``best.yaml``
    holds them keyed ``/**/<node>``, :func:`~uw_manipulator.graphspec.overlay_yaml`)."""
    node = CONTROLLERS[spec.controllers[0]]
    body = {}
    for s in spec.search:
        vals = [float(params[n]) for n in s.names()]
        body[s.param.name] = vals[0] if s.param.kind == "double" else vals
    return {node: body}


def write_outputs(spec: Spec, out: Path, study) -> dict:
    import optuna

    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        raise StudyError("no trial finished")
    best = study.best_trial
    default = next((t for t in complete if t.user_attrs.get("default")), complete[0])
    overlay = best_overlay(spec, best.params)
    (out / "best.yaml").write_text(
        f"# uw-manipulator tune {spec.path.name}: trial {best.number} of {len(complete)}, "
        f"cost {best.value:.6g} (default gains {default.value:.6g}).\n"
        "# Use after the base files: --params paper.yaml --params best.yaml\n"
        + graphspec.overlay_yaml(overlay))       # applies in a pushed namespace too
    names = [n for s in spec.search for n in s.names()]
    lines = ["number,state,cost," + ",".join(names)]
    for t in study.trials:
        lines.append(f"{t.number},{t.state.name},{t.value!r}," +
                     ",".join(repr(t.params.get(n, math.nan)) for n in names))
    (out / "trials.csv").write_text("\n".join(lines) + "\n")
    report = tune_report(spec, out, complete, best, default)
    return {"trials": len(complete), "best_cost": best.value, "default_cost": default.value,
            "best_params": best.params, "report": report}


def tune_report(spec: Spec, out: Path, complete, best, default) -> Path:
    """History plot, before/after comparison on the nominal plant, summary; index page."""
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    num = [t.number for t in complete]
    val = [t.value for t in complete]
    ax.scatter(num, val, s=10, label="trial")
    ax.plot(num, np.minimum.accumulate(val), color="tab:red", label="best so far")
    ax.axhline(default.value, color="gray", ls="--", lw=1, label="default gains")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(rep / "history.png", dpi=90)
    plt.close(fig)

    kind = spec.controllers[0]
    node = CONTROLLERS[kind]
    tuned = best_overlay(spec, best.params)[node]
    runs = {}
    for label, over in (("default", {}), ("tuned", {node: tuned})):
        values = runner.node_values(spec.files, over, kind)
        res = runner.simulate_values(values, kind, spec.duration, spec.max_rate)
        runs[label] = (res, runner.metrics_row(res) if not res.meta["diverged"] else None)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for label, (res, _) in runs.items():
        for j in range(2):
            axes[0, j].plot(res.t, res.error[:, j], lw=0.8, label=label)
            axes[1, j].plot(res.t, res.tau[:, j], lw=0.6, label=label)
            axes[0, j].set_title(f"joint {j + 1}")
    axes[0, 0].set_ylabel("tracking error (rad)")
    axes[1, 0].set_ylabel("torque (N·m)")
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(rep / "before_after.png", dpi=90)
    plt.close(fig)

    metrics = sorted(set(spec.objective) | {"rms_error_settled", "chatter_rms", "peak_torque"})
    summary = {"spec": spec.path.name, "controller": kind, "trials": len(complete),
               "robust_samples": spec.robust_samples, "quantile": spec.robust_quantile,
               "objective": spec.objective,
               "default": {"trial": default.number, "cost": default.value,
                           "params": default.params},
               "best": {"trial": best.number, "cost": best.value, "params": best.params},
               "nominal_plant": {label: m for label, (_, m) in runs.items()}}
    (rep / "summary.json").write_text(json.dumps(summary, indent=1))
    over = ""
    if spec.robust_samples:
        stat = ("mean" if spec.robust_quantile is None
                else f"quantile {spec.robust_quantile:g}")
        over = f", {stat} over {spec.robust_samples} mismatch samples"
    lines = [f"# Tune {spec.path.name}", "",
             f"{kind}, {len(complete)} trials; cost = "
             + " + ".join(f"{w:g}·{m}" for m, w in spec.objective.items())
             + f" (summed over joints){over}.", "",
             "| | cost | " + " | ".join(s.param.name for s in spec.search) + " |",
             "|---|---|" + "---|" * len(spec.search)]
    for label, t in (("default", default), ("tuned", best)):
        vals = best_overlay(spec, t.params)[node]
        lines.append(f"| {label} (trial {t.number}) | {t.value:.4g} | "
                     + " | ".join(str(np.round(vals[s.param.name], 4).tolist())
                                  for s in spec.search) + " |")
    lines += ["", "On the nominal plant (base files), per joint:", "",
              "| metric | default | tuned |", "|---|---|---|"]
    for m in metrics:
        cells = []
        for label in ("default", "tuned"):
            row = runs[label][1]
            cells.append("diverged" if row is None else
                         f"{row[f'{m}_1']:.4g} / {row[f'{m}_2']:.4g}")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    (rep / "summary.md").write_text(md)
    index = rep / "index.html"
    index.write_text(html_page(md, ["history.png", "before_after.png"], f"tune {spec.path.name}"))
    return index
