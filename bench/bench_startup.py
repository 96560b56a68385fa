"""Start-up and stop of whole commands, as a user waits for them.

Run: ``python bench/bench_startup.py [--repeat 5]`` (about a minute).  Prints, per command, the
median and worst of: time from the command's start to the first step (the first /joint_states
seen by a node of our own), from the last step to the command's exit, and the whole wall time;
and ``uw-manipulator simulate`` of 10 s at 1 kHz as a whole process.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _graphbench import REPO, StateWatch, cli, env, run_and_watch  # noqa: E402


def fmt(xs) -> str:
    return f"{statistics.median(xs):.2f} s (worst {max(xs):.2f} s)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    paper = str(REPO / "config" / "paper.yaml")
    watch = StateWatch()
    print("| command | first step after start | exit after last step | wall |\n|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="uw-startup-") as d:
        for label, extra in (("run --no-bag", ["--no-bag"]), ("run (recorded)", None)):
            firsts, stops, walls = [], [], []
            # The plant waits for our watch too (one more /joint_states subscriber), or a short
            # run may be over before the watch is matched.
            watched = Path(d) / f"watched_{label[:3]}.yaml"
            watched.write_text("/**/plant:\n  ros__parameters:\n    startup_subscribers: "
                               f"{2 if extra else 3}\n")
            for k in range(args.repeat):
                bag = ["--bag", str(Path(d) / f"{label[:3]}{k}")] if extra is None else extra
                r = run_and_watch(cli("run", "--controller", "fsmc", "--params", paper,
                                      "--params", str(watched), "--duration", "1", *bag),
                                  watch)
                if r["rc"] != 0 or r["first_step"] is None:
                    raise RuntimeError(f"{label}: exit {r['rc']}: {r['stderr']}")
                firsts.append(r["first_step"])
                stops.append(r["exit"] - r["last_step"])
                walls.append(r["exit"])
            print(f"| `uw-manipulator {label} --controller fsmc --duration 1` | {fmt(firsts)} | "
                  f"{fmt(stops)} | {fmt(walls)} |", flush=True)
    watch.close()
    walls = []
    for _ in range(args.repeat):
        t0 = time.monotonic()
        subprocess.run(cli("simulate", "--controller", "fsmc", "--params", paper,
                           "--duration", "10"), env=env(), check=True,
                       stdout=subprocess.DEVNULL)
        walls.append(time.monotonic() - t0)
    print(f"| `uw-manipulator simulate --controller fsmc --duration 10` (whole process) | | | "
          f"{fmt(walls)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
