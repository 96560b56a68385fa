"""Figures, metrics tables and an HTML page from recorded runs (no rclpy here).

Runs are grouped by their bag names: ``s41_<variant>`` (Section 4.1), ``s42_<controller>_<T>``
(Section 4.2, one group per control period); anything else goes into one group.  The figures,
most of a report's time, are drawn by worker processes, one part (a group, the fuzzy system,
the animation) each.
"""

from __future__ import annotations

import html
import json
import math
import multiprocessing
import os
import signal
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from uw_manipulator import plotting
from uw_manipulator.bag import read_run
from uw_manipulator.metrics import METRIC_LABELS, summarize

S41_LABELS = {"no_water": "no water terms", "drag_added_mass": "drag + added mass",
              "buoyancy": "buoyancy only", "all_water": "drag + added mass + buoyancy"}


def group_runs(runs: dict) -> dict[str, dict]:
    """``{bag name: SimResult}`` → ``{group title: {label: bag name}}`` (see module doc)."""
    groups: dict[str, dict] = {}
    for name, res in runs.items():
        if name.startswith("s41_"):
            key = name[4:]
            groups.setdefault("Section 4.1: hydrodynamic effects (CT-PD designed in air)",
                              {})[S41_LABELS.get(key, key)] = name
        elif name.startswith("s42_"):
            dt = res.meta.get("dt") or float(np.median(np.diff(res.t)))
            title = f"Section 4.2: SMC vs FSMC, T_s = {dt * 1e3:g} ms"
            groups.setdefault(title, {})[name[4:].split("_")[0].upper()] = name
        else:
            groups.setdefault("Runs", {})[name] = name
    return groups


def _save(fig_axes, path: Path) -> str:
    fig, _ = fig_axes
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path.name


def _slug(title: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in title.lower()).strip("_")[:40]


def metrics_table(metrics: dict) -> tuple[list[str], list[list[str]]]:
    """``{run: summarize(...)}`` as a header (run, then a column per metric with both joints)
    and one row of cells per run (plain text, values ``j1 / j2`` to 4 significant digits)."""
    keys = list(METRIC_LABELS)
    head = ["run"] + [f"{METRIC_LABELS[k][0]} ({METRIC_LABELS[k][1]}) j1 / j2" for k in keys]
    rows = [[name] + [" / ".join(f"{v:.4g}" for v in m[k]) for k in keys]
            for name, m in metrics.items()]
    return head, rows


def metrics_markdown(metrics: dict) -> str:
    """:func:`metrics_table` as a Markdown table (``|`` in a cell escaped, as in "max |error|")."""
    head, rows = metrics_table(metrics)

    def line(cells):
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return "\n".join([line(head), "|" + "---|" * len(head)] + [line(r) for r in rows]) + "\n"


def metrics_html(metrics: dict) -> str:
    """:func:`metrics_table` as an HTML table (every cell escaped)."""
    head, rows = metrics_table(metrics)
    th = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>\n"
                   for r in rows)
    return f"<table>\n<thead><tr>{th}</tr></thead>\n<tbody>\n{body}</tbody>\n</table>"


#: Title of the section of the fuzzy system's figures.
FUZZY = "Fuzzy system (Table 1 rules, Gaussian sets)"


def _group_figures(title: str, res: dict, out: Path) -> list[str]:
    """The figures of one group of runs ``{label: SimResult}``, written to ``out``; their
    file names."""
    slug = _slug(title)
    figs = [_save(plotting.plot_tracking(res, "position", f"{title}: joint angles"),
                  out / f"{slug}_angles.png"),
            _save(plotting.plot_tracking(res, "velocity", f"{title}: joint velocities"),
                  out / f"{slug}_velocities.png"),
            _save(plotting.plot_errors(res, f"{title}: tracking error"),
                  out / f"{slug}_errors.png"),
            _save(plotting.plot_torques(res, f"{title}: torque inputs"),
                  out / f"{slug}_torques.png")]
    sliding = {k: r for k, r in res.items()
               if "s" in r.internals and r.meta.get("controller") != "ctpd"}
    if sliding:
        figs.append(_save(plotting.plot_sliding_surface(sliding, f"{title}: sliding surface"),
                          out / f"{slug}_surface.png"))
    return figs


def _fuzzy_figures(out: Path) -> list[str]:
    """Membership functions and control surface of the fuzzy system, written to ``out``."""
    return [_save(plotting.plot_membership(), out / "fuzzy_membership.png"),
            _save(plotting.plot_control_surface(), out / "fuzzy_surface.png")]


def _part(job) -> tuple[list[str], float]:
    """Draw one part of the report: ``(kind, title, {label: SimResult}, out, extra)``; returns
    its file names and its wall time (s)."""
    kind, title, res, out, extra = job
    t0 = time.perf_counter()
    if kind == "group":
        files = _group_figures(title, res, out)
    elif kind == "fuzzy":
        files = _fuzzy_figures(out)
    else:
        gif, arm = extra
        files = [gif, plotting.animate_arms(res, arm[0], arm[1], out / gif, FPS)]
    return files, time.perf_counter() - t0


#: Frame rate of the arms animation (frames/s).
FPS = 12


def _figure_worker() -> None:
    """Start of a forked figure process.  SIGTERM ends it, whatever handler the forking process
    had (a test runner's or a node's would keep it alive through the pool's terminate, and the
    join waiting); Ctrl-C is for the parent, which then terminates the pool (a worker killed by
    it would lose its part, and the parent would wait for that result)."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def worker_count(workers: int | None = None) -> int:
    """Processes that draw the figures: ``workers``, or one per core when None."""
    return (os.cpu_count() or 1) if workers is None else workers


def prepare_workers(workers: int | None = None):
    """Start the fork server of the figure workers now (it imports this module, about a
    second), so that it is ready when the figures are: call it before reading the bags.
    Does nothing when the figures are drawn in this process.  Returns the multiprocessing
    context."""
    from multiprocessing import forkserver

    if worker_count(workers) <= 1:
        return None

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([__name__])
    forkserver.ensure_running()
    return ctx


def _draw(jobs: list, workers: int):
    """``_part`` of every job, in order: in ``workers`` processes when more than one.
    Workers end by themselves once every result is in (close, join); on an error or an early
    stop of the caller they are terminated.

    They are forked from a fork server that has imported this module (matplotlib, numpy), not
    from this process: a process with threads (``paper`` has had its graphs' threads, a test
    runner has its own) can be forked while another thread holds a lock, and the child then
    waits for it forever.  The runs go to the workers pickled, each part its own."""
    if workers <= 1 or len(jobs) <= 1:
        yield from map(_part, jobs)
        return
    pool = prepare_workers(workers).Pool(min(workers, len(jobs)), initializer=_figure_worker)
    try:
        yield from pool.imap(_part, jobs)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def _finite_or_null(obj):
    """``obj`` with every NaN or infinity as None: JSON has no NaN (a metric that does not
    exist, such as the convergence time of a run that never converged, is ``null``)."""
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def make_report(runs: dict, out: Path, animate: bool = True, arm=(0.4, 0.4),
                progress=print, workers: int | None = None) -> dict:
    """Write PNG figures, ``metrics.md``, ``metrics.json`` and ``index.html`` into ``out``.

    Parameters
    ----------
    runs : dict
        ``{name: SimResult}`` (names as bag names, see :func:`group_runs`).
    out : Path
        Output directory (created).
    animate : bool
        Also write ``arms.gif`` of the SMC and FSMC runs (or the first two runs).
    arm : tuple
        Link lengths (m) for the animation.
    progress : callable
        Called with one line per part, with its wall time.
    workers : int, optional
        Processes drawing the figures (default: one per core); 1 draws them in this process.
        The files are the same either way.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    groups = group_runs(runs)
    metrics = {name: summarize(r) for name, r in runs.items()}
    (out / "metrics.json").write_text(json.dumps(_finite_or_null(metrics), indent=1,
                                                 allow_nan=False))
    progress(f"report: metrics of {len(runs)} runs ({time.perf_counter() - t0:.1f} s)")
    md = ["# Metrics\n"]
    tables = {}
    for title, members in groups.items():
        group_metrics = {label: metrics[name] for label, name in members.items()}
        md += [f"## {title}\n", metrics_markdown(group_metrics)]
        tables[title] = metrics_html(group_metrics)
    (out / "metrics.md").write_text("\n".join(md))

    # Largest parts first, so that the last one to finish is a small one.
    jobs = [("group", title, {label: runs[n] for label, n in members.items()}, out, None)
            for title, members in sorted(groups.items(),
                                         key=lambda g: -sum(len(runs[n].t) for n in g[1].values()))]
    jobs.append(("fuzzy", FUZZY, {}, out, None))
    if animate:
        first = next((g for g in groups.values() if {"SMC", "FSMC"} <= set(g)), {})
        pick = {k: first[k] for k in ("SMC", "FSMC") if k in first}
        if len(pick) < 2:
            pick = {name: name for name in list(runs)[:2]}
        if pick:
            jobs.append(("gif", "animation", {k: runs[n] for k, n in pick.items()}, out,
                         ("arms.gif", arm)))
    figs, gif = {}, None
    n = worker_count(workers)
    # Every result taken from the generator, so that it finishes (and its pool with it).
    for i, (files, secs) in enumerate(_draw(jobs, n)):
        kind, title = jobs[i][:2]
        if kind == "gif":
            gif, frames = files
            progress(f"report: animation {gif} ({frames} frames, {secs:.1f} s)")
        else:
            figs[title] = files
            progress(f"report: {title} ({len(files)} figures, {secs:.1f} s)")
    # Sections in the page in the groups' order, the fuzzy system last.
    sections = [(t, figs[t], tables.get(t, "")) for t in (*groups, FUZZY)]
    _write_html(out, sections, gif)
    return metrics


def _write_html(out: Path, sections, gif):
    parts = ["<!doctype html>", "<html lang='en'><head><meta charset='utf-8'>",
             "<title>uw_manipulator report</title>",
             "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}"
             "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;"
             "padding:3px}img{max-width:100%}</style></head><body>",
             "<h1>uw_manipulator: Huang &amp; Wang (2023) simulation studies</h1>"]
    if gif:
        parts.append(f"<h2>The arms</h2><p><img src='{html.escape(gif)}' "
                     "alt='arm animation'></p>")
    for title, figs, table in sections:
        parts.append(f"<h2>{html.escape(title)}</h2>")
        if table:
            parts.append(table)
        parts += [f"<p><img src='{html.escape(f)}' alt='{html.escape(f)}'></p>" for f in figs]
    parts.append("</body></html>")
    (out / "index.html").write_text("\n".join(parts) + "\n")


def load_bags(paths, progress=print) -> dict:
    """``{bag name: SimResult}`` for bag directories (names made unique)."""
    t0 = time.perf_counter()
    runs = {}
    for p in paths:
        name = Path(p).name
        while name in runs:
            name += "'"
        runs[name] = read_run(p)
    progress(f"report: read {len(runs)} bags ({time.perf_counter() - t0:.1f} s)")
    return runs
