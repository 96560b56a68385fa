"""Recorded against unrecorded lockstep speed, in alternating pairs, with every thread's CPU.

Run: ``python bench/ratio.py [--pairs 8] [--duration 5] [--fast] [--controller fsmc]``
(a few minutes; prints Markdown).

A single pair says little on a VM whose speed drifts from minute to minute, so each pair runs
one unrecorded and one recorded graph back to back, the order swapped from pair to pair, and
the summary gives the median and the mean of the pairs' ratios.  While a graph runs, the CPU
time of each of its threads is read from ``/proc`` every 0.1 s; the table gives it per node
(the node's log file names it) and kind of thread (Python's main thread, Fast DDS's
shared-memory receive thread ``dds.shm``, its event thread ``dds.ev``, ...), averaged over
the runs, with the recorded graph's surplus per step.  The figures include each process's
start-up, which is about the same in both arms, so the surplus is the recording's cost.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import statistics
import tempfile
import threading
from pathlib import Path

from bench_graph import lockstep

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def descendants(root: int) -> list[int]:
    """``root`` and every process below it."""
    children = collections.defaultdict(list)
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children[ppid].append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children[pid]
    return out


class ThreadCPU(threading.Thread):
    """Samples the CPU time of every thread below this process until :meth:`stop`."""

    def __init__(self, period_s: float = 0.1):
        super().__init__(daemon=True)
        self.period_s = period_s
        self.latest: dict[tuple[int, int], tuple[str, str, float]] = {}
        self.names: dict[int, str] = {}
        self._done = threading.Event()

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

    def sample(self) -> None:
        for pid in descendants(os.getpid())[1:]:
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            node = self.node_name(pid)
            for tid in tids:
                try:
                    with open(f"/proc/{pid}/task/{tid}/stat") as fh:
                        stat = fh.read()
                except OSError:
                    continue
                kind = re.sub(r"\.\d+$", "", stat[stat.index("(") + 1:stat.rindex(")")])
                fields = stat.rsplit(")", 1)[1].split()
                self.latest[(pid, int(tid))] = (node, kind,
                                                (int(fields[11]) + int(fields[12])) * TICK_S)

    def run(self) -> None:
        while not self._done.wait(self.period_s):
            self.sample()

    def stop(self) -> dict[tuple[str, str], float]:
        """End the sampling; CPU seconds per (node, thread kind)."""
        self._done.set()
        self.join()
        totals: dict[tuple[str, str], float] = collections.defaultdict(float)
        for node, kind, seconds in self.latest.values():
            totals[(node, kind)] += seconds
        return dict(totals)


def one_run(controller: str, record: bool, fast: bool, duration: float) -> dict:
    sampler = ThreadCPU()
    sampler.start()
    try:
        with tempfile.TemporaryDirectory() as d:
            out = lockstep(controller, Path(d), duration=duration, record=record, fast=fast)
    finally:
        out_cpu = sampler.stop()
    out["cpu"] = out_cpu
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
    faster = sum(r >= 0.9 for r in ratios)
    print(f"\nrecorded / unrecorded: median {statistics.median(ratios):.3f}, mean "
          f"{statistics.mean(ratios):.3f}, ratio of the mean RTFs "
          f"{statistics.mean(rec) / statistics.mean(free):.3f}; {faster} of {len(ratios)} "
          "pairs at 0.9 or more\n")
    steps = runs[False][0]["steps"]
    keys = sorted({key for x in (False, True) for r in runs[x] for key in r["cpu"]})
    print("| node, thread | unrecorded CPU (s) | recorded CPU (s) | surplus per step (µs) |\n"
          "|---|---|---|---|")
    totals = [0.0, 0.0]
    for key in keys:
        mean = [statistics.mean(r["cpu"].get(key, 0.0) for r in runs[x]) for x in (False, True)]
        totals = [t + m for t, m in zip(totals, mean)]
        if max(mean) >= 0.05:
            print(f"| {key[0]}, {key[1]} | {mean[0]:.2f} | {mean[1]:.2f} | "
                  f"{(mean[1] - mean[0]) / steps * 1e6:+.0f} |")
    print(f"| all | {totals[0]:.2f} | {totals[1]:.2f} | "
          f"{(totals[1] - totals[0]) / steps * 1e6:+.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
