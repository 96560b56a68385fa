"""Core benchmarks: fuzzy engine vs scikit-fuzzy, dynamics, whole closed-loop runs.

Run: ``python bench/bench_core.py`` (prints a Markdown table; numbers go to the README).
Single-threaded; the first call of each kernel (numba compilation) is excluded.
"""

import os
import platform
import time

import numpy as np

from uw_manipulator import _kernels as K
from uw_manipulator.controllers import FSMC
from uw_manipulator.fuzzy import FuzzyEngine
from uw_manipulator.model import ArmModel
from uw_manipulator.simulator import simulate
from uw_manipulator.trajectories import SECTION42


def best(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    rng = np.random.default_rng(0)
    X = rng.uniform(-1.3, 1.3, (300, 2))
    eng = FuzzyEngine()
    sim = eng.to_skfuzzy()

    def sk():
        for a, b in X:
            sim.input["s"] = a
            sim.input["sdot"] = b
            sim.compute()

    def ours():
        for a, b in X:
            eng.evaluate(a, b)
    eng.evaluate(0.1, 0.1)
    t_sk = best(sk, 2) / len(X)
    t_us = best(ours) / len(X)
    lut = FuzzyEngine(lookup_points=201)
    lut.evaluate_lookup(0.0, 0.0)
    t_lut = best(lambda: [lut.evaluate_lookup(a, b) for a, b in X]) / len(X)
    Y = rng.uniform(-1.2, 1.2, (5000, 2))
    lut_err = max(abs(lut.evaluate_lookup(a, b) - lut.evaluate(a, b)) for a, b in Y)
    print("\n| measure | value |\n|---|---|")
    print(f"| skfuzzy `compute()` per evaluation | {t_sk * 1e3:.2f} ms |")
    print(f"| our exact engine per evaluation | {t_us * 1e6:.2f} µs (×{t_sk / t_us:.0f} faster) |")
    print(f"| lookup surface 201² per evaluation | {t_lut * 1e6:.2f} µs, max error "
          f"{lut_err:.2e} |")

    m = ArmModel()
    P, D = m.P, m.D
    n = 100000
    K.accel(P, D, 0.0, 0.1, 0.2, 0.3, 0.4, 1.0, 2.0)

    def dyn():
        for _ in range(n):
            K.accel(P, D, 0.0, 0.1, 0.2, 0.3, 0.4, 1.0, 2.0)
    x = np.array([0.1, 0.2, 0.3, 0.4])
    print(f"| one forward-dynamics evaluation (kernel call from Python) | "
          f"{best(dyn, 3) / n * 1e6:.2f} µs |")
    K.integrate(P, D, x, 1.0, 1.0, 0.0, 2.5e-4, 4)
    t_int = best(lambda: [K.integrate(P, D, x, 1.0, 1.0, 0.0, 2.5e-4, 4) for _ in range(n)], 3)
    print(f"| one 1 ms plant step (4 RK4 substeps) | {t_int / n * 1e6:.2f} µs |")

    def run(dt, duration):
        return best(lambda: simulate(m, FSMC(dt=dt), SECTION42, dt=dt, duration=duration), 3)
    run(1e-3, 0.01)
    print(f"| 10 s FSMC run, T_s = 1 ms | {run(1e-3, 10):.3f} s |")
    print(f"| 10 s FSMC run, T_s = 0.1 ms | {run(1e-4, 10):.3f} s |")
    print("\nwall time vs duration (T_s = 1 ms): " + ", ".join(
        f"{d:g} s → {run(1e-3, d):.3f} s" for d in (2.5, 5, 10, 20)))
    print("wall time vs 1/T_s (10 s): " + ", ".join(
        f"{1 / dt:g} Hz → {run(dt, 10):.3f} s" for dt in (2e-3, 1e-3, 5e-4, 2e-4, 1e-4)))


if __name__ == "__main__":
    main()
