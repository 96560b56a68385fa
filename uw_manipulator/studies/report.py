"""``DIR/report/`` of a sweep: distributions, tolerance, sensitivity, heat maps, worst runs.

``summary.json`` and ``summary.md`` hold the numbers, ``index.html`` shows them with the
figures; ``worst/run_<id>.yaml`` are params files that rerun the worst runs with ``simulate``.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from uw_manipulator import rosyaml
from uw_manipulator.metrics import METRIC_LABELS
from uw_manipulator.studies import runner, sampling, table
from uw_manipulator.studies.spec import Spec

KEY_METRICS = ("rms_error_settled", "max_error_settled", "convergence_time", "chatter_rms",
               "peak_torque", "control_energy")
#: Per run, the worse joint's settled RMS error: what "worst" and sensitivity refer to.
HEADLINE = "rms_error_settled"
WORST = 3


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(metric: str) -> str:
    name, unit = METRIC_LABELS[metric]
    return f"{name} ({unit})" if unit else name


def headline(cols: dict) -> np.ndarray:
    """The worse joint's settled RMS error per row (inf for a diverged run), rad."""
    v = np.fmax(np.asarray(cols[f"{HEADLINE}_1"], float), np.asarray(cols[f"{HEADLINE}_2"],
                                                                        float))
    return np.where(np.asarray(cols["status"]) == "ok", v, np.inf)


def _stats(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if not x.size:
        return {"median": math.nan, "p10": math.nan, "p90": math.nan, "max": math.nan}
    return {"median": float(np.median(x)), "p10": float(np.quantile(x, 0.1)),
            "p90": float(np.quantile(x, 0.9)), "max": float(x.max())}


def varied_columns(cols: dict, spec: Spec) -> list[tuple[str, bool]]:
    """Varied numeric columns that take more than one value, with whether each is a grid."""
    grids = {v.key for v in spec.vary if not v.random}
    out = []
    for name in cols:
        key = name.split("[")[0]
        if key not in {v.key for v in spec.vary}:
            continue
        x = np.asarray(cols[name])
        if x.dtype.kind != "f" or len(np.unique(x[np.isfinite(x)])) < 2:
            continue
        out.append((name, key in grids))
    return out


def summarize_table(cols: dict, spec: Spec) -> dict:
    """Per controller: runs, diverged, fraction within tolerance, metric statistics, and the
    linear trend of the headline metric against each varied value."""
    ctrl = np.asarray(cols["controller"])
    head = headline(cols)
    out = {"tolerance_rad": spec.tolerance, "duration_s": spec.duration, "controllers": {}}
    for c in spec.controllers:
        sel = ctrl == c
        ok = sel & (np.asarray(cols["status"]) == "ok")
        entry = {"runs": int(sel.sum()), "diverged": int(sel.sum() - ok.sum()),
                 "within_tolerance": float(np.mean(head[sel] <= spec.tolerance))
                 if sel.any() else math.nan,
                 "metrics": {m: [_stats(np.asarray(cols[f"{m}_{j}"], float)[ok])
                                 for j in (1, 2)] for m in KEY_METRICS},
                 "trend": {}}
        for name, _ in varied_columns(cols, spec):
            x = np.asarray(cols[name], float)[ok]
            y = head[ok]
            if len(x) > 2 and np.ptp(x) > 0 and np.ptp(y) > 0:
                slope = float(np.polyfit(x, y, 1)[0])
                entry["trend"][name] = {"slope_per_unit": slope,
                                        "r": float(np.corrcoef(x, y)[0, 1]),
                                        "change_over_range": slope * float(np.ptp(x))}
        out["controllers"][c] = entry
    return out


def _box_plots(cols, spec, rep: Path) -> str:
    plt = pyplot()
    ctrl = np.asarray(cols["controller"])
    ok = np.asarray(cols["status"]) == "ok"
    fig, axes = plt.subplots(len(KEY_METRICS), 2, figsize=(10, 2.6 * len(KEY_METRICS)),
                             squeeze=False)
    for i, m in enumerate(KEY_METRICS):
        for j in (1, 2):
            ax = axes[i, j - 1]
            data = [np.asarray(cols[f"{m}_{j}"], float)[(ctrl == c) & ok] for c in spec.controllers]
            data = [d[np.isfinite(d)] for d in data]
            ax.boxplot([d if d.size else [np.nan] for d in data], showfliers=True)
            ax.set_xticks(range(1, len(spec.controllers) + 1), spec.controllers)
            ax.set_title(f"joint {j}: {_label(m)}", fontsize=9)
            if all(d.size and d.min() > 0 for d in data) and max(d.max() for d in data) > 20 * \
                    min(d.min() for d in data):
                ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(rep / "distributions.png", dpi=90)
    plt.close(fig)
    return "distributions.png"


def _tolerance_plot(summary, spec, rep: Path) -> str:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3))
    fr = [summary["controllers"][c]["within_tolerance"] for c in spec.controllers]
    ax.bar(spec.controllers, fr, color="tab:blue")
    for i, f in enumerate(fr):
        ax.text(i, f, f"{f:.0%}", ha="center", va="bottom")
    ax.set_ylim(0, 1.1)
    ax.set_ylabel(f"fraction with settled RMS error ≤ {spec.tolerance:g} rad (both joints)",
                  fontsize=8)
    fig.tight_layout()
    fig.savefig(rep / "within_tolerance.png", dpi=90)
    plt.close(fig)
    return "within_tolerance.png"


def _sensitivity(cols, spec, rep: Path) -> str | None:
    names = [n for n, _ in varied_columns(cols, spec)]
    if not names:
        return None
    plt = pyplot()
    ctrl = np.asarray(cols["controller"])
    ok = np.asarray(cols["status"]) == "ok"
    head = headline(cols)
    ncol = min(3, len(names))
    nrow = math.ceil(len(names) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    for ax, name in zip(axes.flat, names):
        x = np.asarray(cols[name], float)
        for c in spec.controllers:
            sel = (ctrl == c) & ok
            ax.scatter(x[sel], head[sel], s=6, alpha=0.5, label=c)
            if sel.sum() > 2 and np.ptp(x[sel]) > 0:
                k, b = np.polyfit(x[sel], head[sel], 1)
                xs = np.linspace(x[sel].min(), x[sel].max(), 2)
                ax.plot(xs, k * xs + b, lw=1.5)
        ax.set_xlabel(name, fontsize=8)
        ax.set_ylabel("settled RMS error, worse joint (rad)", fontsize=7)
        if np.any(np.isfinite(head) & (head > 0)):
            ax.set_yscale("log")
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(rep / "sensitivity.png", dpi=90)
    plt.close(fig)
    return "sensitivity.png"


def _heatmaps(cols, spec, rep: Path) -> str | None:
    grid = [n for n, is_grid in varied_columns(cols, spec) if is_grid]
    if len(grid) != 2:
        return None
    plt = pyplot()
    gx, gy = grid
    x, y = np.asarray(cols[gx], float), np.asarray(cols[gy], float)
    xs, ys = np.unique(x), np.unique(y)
    ctrl = np.asarray(cols["controller"])
    head = headline(cols)
    fig, axes = plt.subplots(1, len(spec.controllers), figsize=(4.2 * len(spec.controllers), 3.6),
                             squeeze=False)
    for ax, c in zip(axes[0], spec.controllers):
        Z = np.full((len(ys), len(xs)), np.nan)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                v = head[(ctrl == c) & (x == xv) & (y == yv)]
                Z[i, j] = np.median(v) if v.size else np.nan
        im = ax.imshow(np.where(np.isfinite(Z), Z, np.nan), origin="lower", aspect="auto")
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], fontsize=7)
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
        ax.set_xlabel(gx, fontsize=8)
        ax.set_ylabel(gy, fontsize=8)
        ax.set_title(f"{c}: median settled RMS error (rad)", fontsize=8)
        fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(rep / "heatmaps.png", dpi=90)
    plt.close(fig)
    return "heatmaps.png"


def worst_runs(cols, spec, rep: Path) -> list[dict]:
    """The :data:`WORST` worst runs per controller, each with a params file that reruns it."""

    samples = {s.index: s for s in sampling.draw(spec.vary, spec.seed, spec.samples)}
    head = headline(cols)
    ctrl = np.asarray(cols["controller"])
    (rep / "worst").mkdir(exist_ok=True)
    out = []
    for c in spec.controllers:
        idx = np.nonzero(ctrl == c)[0]
        for i in idx[np.argsort(-head[idx], kind="stable")][:WORST]:
            rid, sample = int(cols["run_id"][i]), int(cols["sample"][i])
            values = runner.node_values(spec.files, samples[sample].overrides(), c)
            path = rep / "worst" / f"run_{rid}.yaml"
            path.write_text(rosyaml.dump(runner.params_document(values, spec.duration),
                                         sort_keys=False))
            out.append({"run_id": rid, "controller": c, "sample": sample,
                        "status": cols["status"][i], "rms_error_settled_worse": float(head[i]),
                        "values": samples[sample].values, "params": f"worst/{path.name}",
                        "command": f"uw-manipulator simulate --controller {c} --params "
                                   f"{path}"})
    return out


def _markdown(summary, worst, spec) -> str:
    lines = [f"# Sweep {spec.path.name}", "",
             f"{sum(e['runs'] for e in summary['controllers'].values())} runs of "
             f"{spec.duration:g} s; tolerance {spec.tolerance:g} rad on the settled RMS error "
             "of both joints.", "",
             "| controller | runs | diverged | within tolerance | settled RMS error j1 / j2, "
             "median (p90) rad | torque above 20 Hz j1 / j2, median N·m | peak torque j1 / j2, "
             "median N·m |", "|---|---|---|---|---|---|---|"]
    for c, e in summary["controllers"].items():
        m = e["metrics"]
        lines.append(
            f"| {c} | {e['runs']} | {e['diverged']} | {e['within_tolerance']:.0%} | "
            f"{m['rms_error_settled'][0]['median']:.3g} ({m['rms_error_settled'][0]['p90']:.3g})"
            f" / {m['rms_error_settled'][1]['median']:.3g} "
            f"({m['rms_error_settled'][1]['p90']:.3g}) | {m['chatter_rms'][0]['median']:.3g} / "
            f"{m['chatter_rms'][1]['median']:.3g} | {m['peak_torque'][0]['median']:.4g} / "
            f"{m['peak_torque'][1]['median']:.4g} |")
    lines += ["", "Sensitivity: change of the worse joint's settled RMS error (rad) over each "
              "varied range, linear trend (r).", "",
              "| varied | " + " | ".join(summary["controllers"]) + " |",
              "|---|" + "---|" * len(summary["controllers"])]
    names = sorted({n for e in summary["controllers"].values() for n in e["trend"]})
    for n in names:
        cells = []
        for e in summary["controllers"].values():
            t = e["trend"].get(n)
            cells.append(f"{t['change_over_range']:+.3g} ({t['r']:+.2f})" if t else "–")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "Worst runs (rerun with the command shown):", "",
              "| run | controller | status | settled RMS error, worse joint (rad) | rerun |",
              "|---|---|---|---|---|"]
    for w in worst:
        lines.append(f"| {w['run_id']} | {w['controller']} | {w['status']} | "
                     f"{w['rms_error_settled_worse']:.4g} | `{w['command']}` |")
    return "\n".join(lines) + "\n"


def html_page(md_text: str, figures: list[str], title: str) -> str:
    """A page with the summary tables (from the Markdown) and the figures."""
    body, rows = [], []

    def flush():
        if rows:
            cells = [[html.escape(c.strip()) for c in r.strip("|").split("|")] for r in rows
                     if not set(r) <= set("|-")]
            head, *rest = cells
            body.append("<table><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr>"
                        + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>"
                                  for r in rest) + "</table>")
            rows.clear()
    for line in md_text.splitlines():
        if line.startswith("|"):
            rows.append(line)
            continue
        flush()
        if line.startswith("# "):
            body.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line:
            body.append(f"<p>{html.escape(line)}</p>")
    flush()
    body += [f'<p><img src="{f}" alt="{f}"></p>' for f in figures]
    return ("<!doctype html><meta charset='utf-8'><title>" + html.escape(title) + "</title>"
            "<style>body{font-family:sans-serif;max-width:1300px;margin:auto}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px;"
            "font-size:13px}img{max-width:100%}</style>" + "\n".join(body))


def sweep_report(out: Path, spec: Spec) -> Path:
    """Write ``out/report/`` from ``out/runs.parquet``; returns the index page."""
    rep = out / "report"
    rep.mkdir(parents=True, exist_ok=True)
    cols = table.read_columns(out)
    summary = summarize_table(cols, spec)
    figures = [_box_plots(cols, spec, rep), _tolerance_plot(summary, spec, rep),
               _sensitivity(cols, spec, rep), _heatmaps(cols, spec, rep)]
    worst = worst_runs(cols, spec, rep)
    summary["worst"] = worst
    (rep / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    md = _markdown(summary, worst, spec)
    (rep / "summary.md").write_text(md)
    index = rep / "index.html"
    index.write_text(html_page(md, [f for f in figures if f], f"sweep {spec.path.name}"))
    return index
