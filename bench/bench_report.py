"""Time of ``uw-manipulator report`` over recorded bags, and of decoding each bag.

    python bench/bench_report.py [BAGS_DIR] [--compare] [--repeat N] [--alternate N]

BAGS_DIR holds the bags of ``uw-manipulator paper`` (default ``paper/bags``; make them once with
``uw-manipulator paper --out paper``, about 8-10 min).  Prints, per bag, its messages and the
time of ``read_run`` (the vectorised CDR decoding of the four topics the report reads; best of
``--repeat``); with ``--compare`` also the time of decoding the same messages one by one with
mcap_ros2's Python decoder, as the reader did before (slow: about 100 s for the paper's bags).
Then runs ``uw-manipulator report`` on all of them as a separate process, prints its wall time
and the time of each part (its progress lines), and the machine's load before and after: the
machine is shared, so figures are noisy.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="?", default="paper/bags", help="folder of bags")
    ap.add_argument("--compare", action="store_true",
                    help="also decode message by message with mcap_ros2 (slow)")
    ap.add_argument("--repeat", type=int, default=3, help="read_run timings per bag (best)")
    ap.add_argument("--alternate", type=int, default=0, metavar="N",
                    help="then N more reports drawn in this process (--workers 1) and N with "
                         "the default workers, alternately")
    args = ap.parse_args()

    import numpy as np

    from uw_manipulator.bag import decode_messages, read_metadata, read_run
    from uw_manipulator.bag.reader import read_topics, run_topics

    bags = sorted(p for p in Path(args.bags).iterdir() if (p / "metadata.yaml").exists())
    if not bags:
        print(f"no bags in {args.bags}", file=sys.stderr)
        return 1
    print(f"{len(bags)} bags in {args.bags}; {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, numpy {np.__version__}; load {load()}")
    head = f"{'bag':<22} {'messages':>9} {'decoded':>9} {'read_run':>9}"
    print(head + (f" {'per message':>12}" if args.compare else ""))
    total = [0.0, 0.0]
    for bag in bags:
        messages = read_metadata(bag)["message_count"]
        best = min(_timed(read_run, bag)[1] for _ in range(max(1, args.repeat)))
        got = read_topics(bag, lambda _t, _ty: True)
        topics = run_topics({t: ty for t, (ty, _) in got.items()})
        wanted = [topics["states"], topics["reference"], topics["commands"],
                  *topics["internals"]]
        decoded = sum(len(got[t][1]) for t in wanted if t in got)
        line = f"{bag.name:<22} {messages:>9} {decoded:>9} {best:>8.3f}s"
        total[0] += best
        if args.compare:
            slow = _timed(lambda b: sum(1 for _ in decode_messages(b, wanted)), bag)[1]
            total[1] += slow
            line += f" {slow:>11.2f}s"
        print(line, flush=True)
    print(f"{'total':<42} {total[0]:>8.3f}s" + (f" {total[1]:>11.2f}s" if args.compare else ""))

    before = load()
    wall, out = report(bags)
    for line in out.splitlines():
        print("  " + line)
    print(f"uw-manipulator report over {len(bags)} bags: {wall:.1f} s wall (whole process, "
          f"imports included); load before {before}, after {load()}")
    if args.alternate:
        walls = {"--workers 1": [], "default workers": []}
        for _ in range(args.alternate):
            walls["--workers 1"].append(report(bags, "--workers", "1")[0])
            walls["default workers"].append(report(bags)[0])
        for k, v in walls.items():
            print(f"report, {k}: " + ", ".join(f"{w:.1f}" for w in v) + " s")
        print(f"load at the end {load()}")
    return 0


def report(bags, *extra) -> tuple[float, str]:
    """Wall time (s) and output of ``uw-manipulator report`` over ``bags`` as a process."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-P", "-m", "uw_manipulator.cli", "report", *map(str, bags),
               "--out", out, *extra]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode:
            raise SystemExit(r.stdout + r.stderr)
        return wall, r.stdout


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())
