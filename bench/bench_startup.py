"""Start-up and stop of whole commands, as a user waits for them.

Run: ``python bench/bench_startup.py [--repeat 5] [--server]`` (about a minute).  Prints, per
command, the median and worst of: time from the command's start to the first step (the first
/joint_states seen by a node of our own, for which the plant waits as one more subscriber; and
the time stamp of the plant's "stepping" log line), from the last step to the command's exit,
and the whole wall time; and ``uw-manipulator simulate`` of 10 s at 1 kHz as a whole process.  With
``--server`` the run commands are timed a second time with a warm server (``uw-manipulator
serve``, started here in a process group of its own and ended by its id) running beside them.
"""

from __future__ import annotations

import argparse
import os
import signal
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


def plant_stepping_at(log: Path) -> float:
    """Wall time (epoch s) of the plant's "graph complete, stepping" line: when the plant sent
    its first state, without the wait for our watch's discovery in the other column."""
    for line in log.read_text().splitlines():
        if "graph complete, stepping" in line:
            return float(line.split("]")[1].strip(" ["))
    raise RuntimeError(f"no first step in {log}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--server", action="store_true", help="also time the runs with a warm "
                                                           "server")
    args = ap.parse_args(argv)
    from uw_manipulator.paths import SERVER_ENV

    paper = str(REPO / "config" / "paper.yaml")
    print("| command | first step after start (seen by our watch) | first step after start "
          "(the plant's log) | exit after last step | wall |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="uw-startup-", dir="/tmp") as d:
        os.environ[SERVER_ENV] = ""                 # none: a user's server is not ours
        server = None
        runs = [("run --no-bag", ["--no-bag"]), ("run (recorded)", None)]
        if args.server:
            runs += [(f"{label}, warm server", extra) for label, extra in runs]
        for label, extra in runs:
            if "server" in label and server is None:
                sock = str(Path(d) / "s.sock")
                server = subprocess.Popen(cli("serve", "--socket", sock), env=env(),
                                          start_new_session=True, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL)
                while not os.path.exists(sock):
                    time.sleep(0.05)
                os.environ[SERVER_ENV] = sock
                time.sleep(3.0)                     # its first graph handler gets ready
            firsts, stops, walls, logged = [], [], [], []
            # The plant waits for our watch too (one more /joint_states subscriber), or a short
            # run may be over before the watch is matched.
            watched = Path(d) / f"watched_{label[:3]}.yaml"
            watched.write_text("/**/plant:\n  ros__parameters:\n    startup_subscribers: "
                               f"{2 if extra else 3}\n")
            for k in range(args.repeat):
                bag = (["--bag", str(Path(d) / f"bag{runs.index((label, extra))}_{k}")]
                       if extra is None else extra)
                logs = Path(d) / f"logs{runs.index((label, extra))}_{k}"
                # A new watch for every run, made just before it: one made once would
                # have stopped announcing itself often (_boot) by the later runs, whose plant
                # would then wait up to 0.5 s longer for it than for any node of its own.
                watch = StateWatch()
                try:
                    t_start = time.time()
                    r = run_and_watch(cli("run", "--controller", "fsmc", "--params", paper,
                                          "--params", str(watched), "--duration", "1",
                                          *bag, "--log-dir", str(logs)),
                                      watch)
                finally:
                    watch.close()
                logged.append(plant_stepping_at(logs / "plant.log") - t_start)
                if server is not None:
                    time.sleep(3.5)                 # the server's next handler gets ready
                if r["rc"] != 0 or r["first_step"] is None:
                    raise RuntimeError(f"{label}: exit {r['rc']}: {r['stderr']}")
                firsts.append(r["first_step"])
                stops.append(r["exit"] - r["last_step"])
                walls.append(r["exit"])
            print(f"| `uw-manipulator {label} --controller fsmc --duration 1` | {fmt(firsts)} | "
                  f"{fmt(logged)} | {fmt(stops)} | {fmt(walls)} |", flush=True)
        for label in ("simulate", "simulate, warm server") if args.server else ("simulate",):
            os.environ[SERVER_ENV] = sock if "server" in label else ""
            walls = []
            for _ in range(args.repeat):
                t0 = time.monotonic()
                subprocess.run(cli("simulate", "--controller", "fsmc", "--params", paper,
                                   "--duration", "10"), env=env(), check=True,
                               stdout=subprocess.DEVNULL)
                walls.append(time.monotonic() - t0)
            print(f"| `uw-manipulator {label} --controller fsmc --duration 10` (whole process) "
                  f"| | | | {fmt(walls)} |", flush=True)
        if server is not None:
            os.killpg(server.pid, signal.SIGTERM)
            server.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
