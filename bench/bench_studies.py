"""Study benchmarks: the compiled closed loop, sweep throughput on Dask, scaling with workers.

Run: ``python bench/bench_studies.py [--runs N]`` (prints a Markdown table; figures go to the
README).  Measures, with the numba kernels already compiled:

* one offline FSMC run of 10 s at 1 kHz (exact fuzzy engine) in the compiled loop and in the
  Python loop (best of 5 / 3, wall and CPU time);
* ``uw-manipulator simulate --controller fsmc --duration 10`` as a whole process (best of 3);
* sweep throughput, runs of the same kind (FSMC, 10 s, 1 kHz, exact inference) per second of
  wall time on a LocalCluster of 1 and of 2 worker processes, workers warmed up first.
"""

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from uw_manipulator.controllers import FSMC
from uw_manipulator.model import ArmModel
from uw_manipulator.simulator import simulate, simulate_compiled
from uw_manipulator.trajectories import SECTION42

SPEC = """
base: [paper.yaml]
controllers: [fsmc]
duration: 10.0
samples: {n}
seed: 1
vary:
  plant.cd: {{relative: 0.5}}
  plant.m1: {{relative: 0.2}}
"""


def best(fn, repeat):
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def sweep_rate(workers: int, runs: int) -> float:
    from uw_manipulator.studies import engine, runner, spec, sweep

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(SPEC.format(n=runs))
        sp = spec.load(path, "sweep")
        with engine.Cluster(workers=workers) as client:
            client.run(runner.warm_up)
            info = sweep.run_sweep(sp, Path(tmp) / "out", client, log=lambda *a: None)
    return info["ran"] / info["wall_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60, help="runs per sweep measurement")
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; load average at start {load[0]:.1f} / {load[1]:.1f} / "
          f"{load[2]:.1f} (1/5/15 min; the machine is shared)")
    m = ArmModel()
    simulate_compiled(m, FSMC(), SECTION42, duration=0.01)
    compiled = best(lambda: simulate_compiled(m, FSMC(), SECTION42, duration=10.0), 5)
    python = best(lambda: simulate(m, FSMC(), SECTION42, duration=10.0), 3)
    exe = str(Path(sys.executable).with_name("uw-manipulator"))
    proc = best(lambda: subprocess.run([exe, "simulate", "--controller", "fsmc", "--duration",
                                        "10"], check=True, capture_output=True), 3)
    print("\n| measure | value |\n|---|---|")
    print(f"| FSMC 10 s at 1 kHz, compiled loop (wall / CPU) | {compiled[0]:.3f} s / "
          f"{compiled[1]:.3f} s |")
    print(f"| FSMC 10 s at 1 kHz, Python loop (wall / CPU) | {python[0]:.3f} s / "
          f"{python[1]:.3f} s |")
    print(f"| `uw-manipulator simulate --controller fsmc --duration 10`, whole process | "
          f"{proc[0]:.2f} s |")
    rates = {w: sweep_rate(w, args.runs) for w in (1, 2)}
    for w, r in rates.items():
        print(f"| sweep, {args.runs} FSMC runs of 10 s at 1 kHz, {w} worker{'s' * (w > 1)} | "
              f"{r:.1f} runs/s |")
    print(f"| scaling 1 → 2 workers | ×{rates[2] / rates[1]:.2f} |")
    load = os.getloadavg()
    print(f"\nload average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")


if __name__ == "__main__":
    main()
