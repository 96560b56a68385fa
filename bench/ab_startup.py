"""Alternating A/B of whole `uw-manipulator run` commands between two installed copies.

On this VM the speed drifts by a factor of two within an hour, so one run of each version
says nothing; runs of the two, alternating (ABBA...), do.  Each copy is the package installed
into a directory of its own and chosen per run by ``PYTHONPATH``::

    git stash && .venv/bin/pip install -q --no-deps --target /tmp/ab_old . && git stash pop
    .venv/bin/pip install -q --no-deps --target /tmp/ab_new .
    for d in /tmp/ab_old /tmp/ab_new; do
        PYTHONPATH=$d .venv/bin/python -m uw_manipulator.warmup
    done
    .venv/bin/python bench/ab_startup.py /tmp/ab_old /tmp/ab_new --repeat 10 [--no-bag]

(the warm-up fills each copy's kernel cache: numba keys it by the source file's path).  The
commands run from ``/tmp``, never from a checkout, whose ``uw_manipulator/`` would be imported
instead (the script checks which copy each one imports).  Prints, per copy, the first step after
the command started (the plant's "stepping" log line), the wall time and the CPU time of the
command with all its processes, medians and means, and how many pairs the second copy won.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PAPER = HERE.parent / "config" / "paper.yaml"
#: Domains outside the test suite's blocks (1..100) and the other benchmarks'.
DOMAINS = range(201, 221)


def imported_from(tree: str) -> str:
    code = "import uw_manipulator; print(uw_manipulator.__file__)"
    return subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=tree),
                          cwd="/tmp", capture_output=True, text=True, check=True).stdout.strip()


def stepping_at(log: Path) -> float:
    """Wall time (epoch s) of the plant's "graph complete, stepping" line."""
    for line in log.read_text().splitlines():
        if "graph complete, stepping" in line:
            return float(line.split("]")[1].strip(" ["))
    raise RuntimeError(f"no first step in {log}")


def one_run(tree: str, domain: int, work: Path, record: bool, duration: float) -> dict:
    env = dict(os.environ, PYTHONPATH=tree, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", UW_MANIPULATOR_SERVER="")
    bag, logs = work / "bag", work / "logs"
    args = [sys.executable, "-m", "uw_manipulator.cli", "run", "--controller", "fsmc",
            "--params", str(PAPER), "--duration", str(duration), "--log-dir", str(logs)]
    args += ["--bag", str(bag)] if record else ["--no-bag"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.time()
    r = subprocess.run(args, env=env, cwd="/tmp", capture_output=True, text=True,
                       start_new_session=True)
    wall = time.time() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"{tree}: exit {r.returncode}\n{r.stdout}{r.stderr}")
    first = stepping_at(next(logs.rglob("plant.log"))) - t0
    shutil.rmtree(work, ignore_errors=True)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {"first": first, "wall": wall, "cpu": cpu}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trees", nargs=2, help="two directories, each a `pip install --target`")
    ap.add_argument("--repeat", type=int, default=10, help="pairs (default 10)")
    ap.add_argument("--no-bag", action="store_true", help="unrecorded runs")
    ap.add_argument("--duration", type=float, default=1.0, help="sim seconds per run")
    args = ap.parse_args(argv)
    trees = [str(Path(t).resolve()) for t in args.trees]
    for t in trees:
        where = imported_from(t)
        if not where.startswith(t + os.sep):
            raise SystemExit(f"{t}: the command would import {where} instead")
    res = {t: [] for t in trees}
    with tempfile.TemporaryDirectory(prefix="uw-ab-", dir="/tmp") as d:
        for i in range(args.repeat):
            for t in (trees if i % 2 == 0 else trees[::-1]):
                res[t].append(one_run(t, DOMAINS[i % len(DOMAINS)], Path(d) / f"{i}",
                                      not args.no_bag, args.duration))
            print(f"pair {i + 1}: " + ", ".join(f"{Path(t).name} first step "
                                                f"{res[t][-1]['first']:.2f} s"
                                                for t in trees), flush=True)
    print("\n| copy | first step (median / mean) | wall (median) | CPU (median / mean) |\n"
          "|---|---|---|---|")
    for t in trees:
        f = [r["first"] for r in res[t]]
        c = [r["cpu"] for r in res[t]]
        print(f"| {t} | {statistics.median(f):.2f} / {statistics.mean(f):.2f} s | "
              f"{statistics.median(r['wall'] for r in res[t]):.2f} s | "
              f"{statistics.median(c):.2f} / {statistics.mean(c):.2f} s |")
    won = sum(b["first"] < a["first"] for a, b in zip(res[trees[0]], res[trees[1]]))
    print(f"\n{Path(trees[1]).name} stepped first in {won} of {args.repeat} pairs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
