"""Recorded against unrecorded lockstep speed, in alternating pairs, with every thread's CPU.

Run: ``python bench/ratio.py [--pairs 8] [--duration 5] [--fast] [--controller fsmc]``
(a few minutes; prints Markdown).

A single pair says little on a VM whose speed drifts from minute to minute, so each pair runs
one unrecorded and one recorded graph back to back, the order swapped from pair to pair, and
the summary gives the median and the mean of the pairs' ratios.  The CPU time of every thread
of the graph is read from ``/proc`` when the plant reports its progress (``~/stats``, once a
wall second, and at its last step); the table gives it per step between the first report
after the first step and the last one (start-up and teardown left out), per node (the node's
log file names it) and kind of thread (Python's main thread, Fast DDS's shared-memory receive
thread ``dds.shm``, its event thread ``dds.ev``, ...), averaged over the runs, with the
recorded graph's surplus.  A run too short for two reports during stepping counts in the
speed figures only.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import statistics
import tempfile
from pathlib import Path

from bench_graph import lockstep

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def read_stat(path: str) -> tuple[str, list[str]]:
    """A ``/proc/.../stat`` file: the command name and the fields after it (state first)."""
    with open(path) as fh:
        stat = fh.read()
    return stat[stat.index("(") + 1:stat.rindex(")")], stat.rsplit(")", 1)[1].split()


def descendants(root: int) -> list[int]:
    """``root`` and every process below it."""
    children = collections.defaultdict(list)
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(read_stat(f"/proc/{entry}/stat")[1][1])
            except (OSError, IndexError, ValueError):
                continue
            children[ppid].append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children[pid]
    return out


class ThreadCPU:
    """The CPU time of every thread below this process, read from ``/proc``."""

    def __init__(self):
        self.names: dict[int, str] = {}

    def node_name(self, pid: int) -> str:
        """The node a process runs (its stdout is the node's log file), else ``launcher``;
        looked up again until it is known (a forked node opens its log after the fork)."""
        if pid not in self.names:
            try:
                out = os.readlink(f"/proc/{pid}/fd/1")
            except OSError:
                return "launcher"
            if not out.endswith(".log"):
                return "launcher"
            self.names[pid] = Path(out).stem
        return self.names[pid]

    def snapshot(self) -> dict[tuple[str, str], float]:
        """CPU seconds so far per (node, thread kind)."""
        totals: dict[tuple[str, str], float] = collections.defaultdict(float)
        for pid in descendants(os.getpid())[1:]:
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            node = self.node_name(pid)
            for tid in tids:
                try:
                    comm, fields = read_stat(f"/proc/{pid}/task/{tid}/stat")
                except OSError:
                    continue
                kind = re.sub(r"\.\d+$", "", comm)
                totals[(node, kind)] += (int(fields[11]) + int(fields[12])) * TICK_S
        return dict(totals)


def one_run(controller: str, record: bool, fast: bool, duration: float) -> dict:
    """One graph; its speed, and its CPU per step per (node, thread kind) while stepping."""
    cpu = ThreadCPU()
    marks: list[tuple[int, dict]] = []          # (steps, CPU so far) at each progress report

    def on_stats(values):
        steps = int(values.get("steps", 0))
        if steps > 0:
            marks.append((steps, cpu.snapshot()))
    with tempfile.TemporaryDirectory() as d:
        out = lockstep(controller, Path(d), duration=duration, record=record, fast=fast,
                       on_stats=on_stats)
    out["per_step"] = None
    if len(marks) >= 2 and marks[-1][0] > marks[0][0]:
        (n0, c0), (n1, c1) = marks[0], marks[-1]
        out["per_step"] = {key: (c1.get(key, 0.0) - c0.get(key, 0.0)) / (n1 - n0)
                           for key in c1}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=5.0, help="sim seconds per run")
    ap.add_argument("--fast", action="store_true", help="T_s = 0.1 ms (config/fast.yaml)")
    ap.add_argument("--controller", default="fsmc")
    args = ap.parse_args(argv)
    runs: dict[bool, list[dict]] = {False: [], True: []}
    label = "0.1 ms" if args.fast else "1 ms"
    print(f"{args.pairs} pairs of {args.controller.upper()} lockstep runs at T_s = {label}, "
          f"{args.duration:g} s each\n", flush=True)
    print("| pair | unrecorded RTF | recorded RTF | ratio |\n|---|---|---|---|", flush=True)
    ratios = []
    for k in range(args.pairs):
        order = (False, True) if k % 2 == 0 else (True, False)
        got = {rec: one_run(args.controller, rec, args.fast, args.duration) for rec in order}
        for rec in order:
            runs[rec].append(got[rec])
        ratios.append(got[True]["rtf"] / got[False]["rtf"])
        print(f"| {k + 1} | {got[False]['rtf']:.3f} | {got[True]['rtf']:.3f} | "
              f"{ratios[-1]:.3f} |", flush=True)
    free, rec = ([r["rtf"] for r in runs[x]] for x in (False, True))
    at_target = sum(r >= 0.9 for r in ratios)
    print(f"\nrecorded / unrecorded: median {statistics.median(ratios):.3f}, mean "
          f"{statistics.mean(ratios):.3f}, ratio of the mean RTFs "
          f"{statistics.mean(rec) / statistics.mean(free):.3f}; {at_target} of {len(ratios)} "
          "pairs at 0.9 or more\n")
    usable = {x: [r["per_step"] for r in runs[x] if r["per_step"]] for x in (False, True)}
    if not (usable[False] and usable[True]):
        print("(runs too short for CPU figures: two progress reports while stepping needed)")
        return 0
    keys = sorted({key for x in (False, True) for r in usable[x] for key in r})
    print(f"CPU per step while stepping, mean of {len(usable[False])} unrecorded and "
          f"{len(usable[True])} recorded runs\n")
    print("| node, thread | unrecorded (µs) | recorded (µs) | surplus (µs) |\n|---|---|---|---|")
    totals = [0.0, 0.0]
    for key in keys:
        mean = [statistics.mean(r.get(key, 0.0) for r in usable[x]) * 1e6
                for x in (False, True)]
        totals = [t + m for t, m in zip(totals, mean)]
        if max(mean) >= 2:
            print(f"| {key[0]}, {key[1]} | {mean[0]:.0f} | {mean[1]:.0f} | "
                  f"{mean[1] - mean[0]:+.0f} |")
    print(f"| all | {totals[0]:.0f} | {totals[1]:.0f} | {totals[1] - totals[0]:+.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
