"""The main job as a user runs it: ``uw-manipulator paper --out DIR``, timed as a whole.

Run: ``python bench/bench_paper.py [--reference METRICS_JSON] [--jobs N] [paper options]``
(8 to 15 minutes on 2 cores).  Prints the wall and CPU time of the command, the messages and
lost messages of every bag (metadata.yaml), the report's share, and, with ``--reference``,
whether the new ``metrics.json`` equals the given one byte for byte (or else as data, with the
keys that differ and the largest relative difference in each).  Extra arguments go to
``paper`` (``--duration 1 --only s42_fsmc_1ms`` for a short check).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _graphbench import cli, env  # noqa: E402


def bag_rows(bags: Path) -> list[str]:
    from uw_manipulator.bag import read_metadata

    rows = []
    for bag in sorted(p for p in bags.iterdir() if (p / "metadata.yaml").exists()):
        meta = read_metadata(bag)
        custom = meta.get("custom_data") or {}
        rows.append(f"| bag {bag.name} | {meta['message_count']:,} messages, "
                    f"{custom.get('lost_messages_total', '?')} lost |")
    return rows


def compare(new: Path, reference: Path) -> str:
    a, b = new.read_bytes(), reference.read_bytes()
    if a == b:
        return "equal byte for byte"
    da, db = json.loads(a), json.loads(b)
    if da == db:
        return "equal as data (key order differs)"
    keys = sorted(k for k in set(da) | set(db) if da.get(k) != db.get(k))
    worst = {k: _largest_relative_difference(da.get(k), db.get(k)) for k in keys}
    return "DIFFERENT in " + ", ".join(f"{k} (largest relative difference {worst[k]:.2g})"
                                       for k in keys)


def _largest_relative_difference(a, b) -> float:
    """Over the numbers of two equally shaped JSON values (inf when the shapes differ)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return float("inf")
        return max((_largest_relative_difference(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return float("inf")
        return max((_largest_relative_difference(x, y) for x, y in zip(a, b)), default=0.0)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if a == b or (a != a and b != b):
            return 0.0
        return abs(a - b) / max(abs(a), abs(b))
    return 0.0 if a == b else float("inf")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", type=Path, help="a metrics.json to compare with")
    ap.add_argument("--jobs", type=int, default=None)
    args, extra = ap.parse_known_args(argv)
    if any(a == "--out" or a.startswith("--out=") for a in extra):
        ap.error("the bags go to a temporary directory of the benchmark's own; no --out")
    with tempfile.TemporaryDirectory(prefix="uw-paper-") as d:
        out = Path(d) / "paper"
        cmd = cli("paper", "--out", str(out), *extra,
                  *(["--jobs", str(args.jobs)] if args.jobs else []))
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        r = subprocess.run(cmd, env=env(), capture_output=True, text=True)
        wall = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if r.returncode != 0:
            print(r.stdout[-2000:], r.stderr[-2000:], file=sys.stderr)
            return 1
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end")
        print("\n| measure | value |\n|---|---|")
        print(f"| `uw-manipulator paper --out DIR {' '.join(extra)}` | {wall:.1f} s wall, "
              f"{cpu:.0f} s CPU (exit {r.returncode}) |")
        for row in bag_rows(out / "bags"):
            print(row)
        if args.reference is not None:
            print(f"| metrics.json against {args.reference} | "
                  f"{compare(out / 'report' / 'metrics.json', args.reference)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
