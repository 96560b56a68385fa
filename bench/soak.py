"""Soak: many recorded runs back to back, and runs stopped by SIGINT at random moments.

Run: ``python bench/soak.py [--runs 50] [--interrupted 20] [--duration 1]`` (a few minutes).
Prints one line per run and a summary: hangs (a run that does not end, or a node that needed the
teardown guard), non-zero exits, lost messages (the recorder's sequence-number count in
metadata.yaml), processes left behind, and the start-up and stop times; a SIGINT that kills
the interpreter in its own start-up (before any code of ours) is counted apart.  The
node logs of a failed run, or of one that took over 1 s from its last step to its exit, are
kept in ``$TMPDIR/uw-soak-kept-PID-runK``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _graphbench import REPO, StateWatch, cli, run_and_watch  # noqa: E402

CONTROLLERS = ("fsmc", "smc", "bsmc", "ctpd")


def lost_and_counts(bag: Path) -> tuple[int | None, dict]:
    from uw_manipulator.bag import BagError, read_metadata

    try:
        meta = read_metadata(bag)
    except BagError:
        return None, {}
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    return int(meta["custom_data"].get("lost_messages_total", -1)), counts


def guard_fired(logs: Path) -> bool:
    """Whether a node's teardown guard (faulthandler) dumped a traceback."""
    return any("Thread 0x" in f.read_text(errors="replace") or "Fatal Python" in
               f.read_text(errors="replace") for f in logs.glob("*.log"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--interrupted", type=int, default=20)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    paper = str(REPO / "config" / "paper.yaml")
    watch = StateWatch()
    rows = []
    with tempfile.TemporaryDirectory(prefix="uw-soak-") as d:
        tmp = Path(d)
        plan = [("run", CONTROLLERS[k % 4], None) for k in range(args.runs)]
        plan += [("sigint", CONTROLLERS[k % 4], rng.uniform(0.0, 3.0))
                 for k in range(args.interrupted)]
        for k, (kind, ctrl, when) in enumerate(plan):
            bag = tmp / f"run{k}"
            logs = tmp / f"run{k}.logs"
            r = run_and_watch(cli("run", "--controller", ctrl, "--params", paper, "--duration",
                                  str(args.duration if kind == "run" else 0.0),
                                  "--bag", str(bag), "--log-dir", str(logs)),
                              watch, timeout=120, interrupt_after=when, run_dir=logs)
            lost, counts = lost_and_counts(bag)
            r.update(kind=kind, controller=ctrl, lost=lost,
                     states_in_bag=counts.get("/joint_states"), guard=guard_fired(logs))
            ok_rc = 0 if kind == "run" else 130
            # A run interrupted before its recorder opened the bag has none, rightly; a bag
            # that exists must have lost nothing.
            no_bag_yet = kind == "sigint" and lost is None
            # A SIGINT in the interpreter's own start-up, before any code of ours (the ROS
            # wheels' .pth re-executes the interpreter): before Python's SIGINT handler is in,
            # it kills the interpreter with nothing said (a shell shows 130); during site's .pth
            # files, Python reports a fatal error in init_import_site (exit 1).  One in our
            # imports would print a KeyboardInterrupt traceback of ours.  Nothing has started.
            # Counted apart, not as a success of ours.
            in_python = (r["rc"] == -signal.SIGINT and not r["stderr"].strip()) or (
                r["rc"] == 1 and "Fatal Python error: init_import_site" in r["stderr"])
            r["killed_in_python_start"] = (kind == "sigint" and in_python and no_bag_yet
                                           and not logs.exists())
            r["ok"] = ((r["rc"] == ok_rc or r["killed_in_python_start"])
                       and not r["left_behind"] and not r["guard"]
                       and (lost == 0 or no_bag_yet))
            if kind == "run":
                r["ok"] = r["ok"] and counts.get("/joint_states") == round(args.duration /
                                                                             1e-3)
            rows.append(r)
            stop = (r["exit"] - r["last_step"]) if r["last_step"] is not None else None
            if not r["ok"] or (stop is not None and stop > 1.0):
                # Keep what the nodes said about a failed or slow run (the rest is deleted).
                # (A run stopped before the launcher made its log directory has none.)
                if logs.is_dir():
                    kept = Path(tempfile.gettempdir()) / f"uw-soak-kept-{os.getpid()}-run{k}"
                    shutil.copytree(logs, kept, dirs_exist_ok=True)
                    r["kept"] = str(kept)
            print(f"{k:3d} {kind:6s} {ctrl:4s} rc={r['rc']:4d} first step "
                  f"{r['first_step'] or float('nan'):5.2f} s, exit {r['exit']:6.2f} s"
                  f" ({stop if stop is not None else float('nan'):4.2f} s after the last "
                  f"step), states {r['states']}, in bag {r['states_in_bag']}, lost {lost}"
                  + (f", SIGINT at {r['interrupted_at']:.2f} s"
                     if r.get("interrupted_at") is not None else "")
                  + ("" if r["ok"] else f"  FAILED {r['stderr'][-300:]!r}")
                  + (f"  (logs kept in {r['kept']})" if "kept" in r else ""), flush=True)
    watch.close()
    runs = [r for r in rows if r["kind"] == "run"]
    ints = [r for r in rows if r["kind"] == "sigint"]

    def med(xs):
        xs = [x for x in xs if x is not None]
        return statistics.median(xs) if xs else float("nan")
    summary = {
        "runs": len(runs), "interrupted": len(ints),
        "failed": sum(not r["ok"] for r in rows),
        "non_zero_exits": sum(r["rc"] != 0 for r in runs)
        + sum(r["rc"] != 130 for r in ints),
        "sigint_killed_in_python_start": sum(r.get("killed_in_python_start", False)
                                             for r in ints),
        "hangs_or_guard": sum(r["guard"] for r in rows),
        "left_behind": sum(bool(r["left_behind"]) for r in rows),
        "lost_messages": sum(r["lost"] or 0 for r in rows),
        "first_step_median_s": med(r["first_step"] for r in rows),
        "first_step_max_s": max((r["first_step"] or 0) for r in rows),
        "stop_after_last_step_median_s": med(r["exit"] - r["last_step"] for r in runs
                                             if r["last_step"] is not None),
        "stop_after_last_step_max_s": max((r["exit"] - r["last_step"] for r in runs
                                           if r["last_step"] is not None), default=None),
        "sigint_to_exit_max_s": max((r["exit"] - r["interrupted_at"]) for r in ints
                                    if r["interrupted_at"] is not None) if ints else None,
        "run_wall_median_s": med(r["exit"] for r in runs),
    }
    print(json.dumps(summary, indent=1))
    return 0 if summary["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
