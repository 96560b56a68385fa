"""Offline simulator: ZOH + RK4 stepping, result files, determinism, the compiled loop."""

import hashlib

import numpy as np
import pytest

from uw_manipulator.controllers import FSMC, SMC, BoundaryLayerSMC, ComputedTorquePD
from uw_manipulator.model import ArmModel
from uw_manipulator.params import ArmParams
from uw_manipulator.simulator import (PlantStepper, SimResult, default_substeps, ns_to_s,
                                      period_ns, simulate, simulate_compiled)
from uw_manipulator.trajectories import (SECTION41, SECTION42, ConstantTrajectory,
                                         QuinticTrajectory, SinusoidTrajectory)


@pytest.fixture(scope="module")
def run():
    return simulate(ArmModel(), FSMC(dt=1e-3), SECTION42, dt=1e-3, duration=1.0)


def test_rows_times_and_references(run):
    assert len(run.t) == 1000
    np.testing.assert_array_equal(run.t, [ns_to_s(k * 1_000_000) for k in range(1000)])
    np.testing.assert_array_equal(run.q[0], [0.0, 0.0])
    qd, dqd, ddqd = SECTION42.sample(run.t[[0, 500]])
    np.testing.assert_array_equal(run.qd[[0, 500]], qd)
    np.testing.assert_array_equal(run.ddqd[[0, 500]], ddqd)


def test_deterministic(run):
    again = simulate(ArmModel(), FSMC(dt=1e-3), SECTION42, dt=1e-3, duration=1.0)
    np.testing.assert_array_equal(again.q, run.q)
    np.testing.assert_array_equal(again.tau, run.tau)


def test_zero_order_hold_and_substeps():
    """One period with 4 substeps equals 4 single-substep periods of a quarter length."""
    model = ArmModel()
    a = PlantStepper(model, dt=1e-3, substeps=4, x0=[0.1, 0.2, 0.3, 0.4])
    b = PlantStepper(model, dt=2.5e-4, substeps=1, x0=[0.1, 0.2, 0.3, 0.4])
    a.step([3.0, -2.0])
    for _ in range(4):
        b.step([3.0, -2.0])
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-15)
    assert default_substeps(1e-3) == 4 and default_substeps(1e-4) == 1


def test_rk4_converges_with_substeps():
    def final(n):
        s = PlantStepper(ArmModel(), dt=1e-2, substeps=n, x0=[0.3, -0.5, 2.0, 1.0])
        for _ in range(50):
            s.step([1.0, 0.5])
        return s.x.copy()
    ref = final(32)
    e1, e2 = np.abs(final(1) - ref).max(), np.abs(final(2) - ref).max()
    assert e1 < 1e-4 and 10 < e1 / e2 < 40   # fourth order: ×16 per halving


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_files_round_trip_bit_exact(tmp_path, run, suffix):
    path = tmp_path / f"run{suffix}"
    run.save(path)
    back = SimResult.load(path)
    for name, col in run.columns().items():
        np.testing.assert_array_equal(back.columns()[name], col, err_msg=name)


def test_csv_has_the_documented_columns(tmp_path, run):
    run.save(tmp_path / "r.csv")
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    for col in "t,theta1,theta2,omega1,omega2,theta_d1,theta_d2,tau1,tau2".split(","):
        assert col in header


def test_period_validation():
    assert period_ns(1e-3) == 1_000_000 and period_ns(1e-4) == 100_000
    for bad in (0.0, -1e-3, float("nan"), 1.5e-10):
        with pytest.raises(ValueError, match="dt"):
            period_ns(bad)
    with pytest.raises(ValueError, match="differs"):
        simulate(ArmModel(), SMC(dt=1e-4), SECTION42, dt=1e-3, duration=0.1)


def test_disturbance_enters_the_plant():
    base = simulate(ArmModel(), FSMC(), SECTION42, duration=0.5)
    dist = simulate(ArmModel(ArmParams(), disturbance=[(1, 50.0, 10.0, 0.0)]), FSMC(),
                    SECTION42, duration=0.5)
    assert np.abs(dist.q - base.q).max() > 1e-4


# -- the compiled closed loop ------------------------------------------------------------------

def _same_bits(a, b, rows=None):
    for name, col in a.columns().items():
        assert col[:rows].tobytes() == b.columns()[name][:rows].tobytes(), name


TRAJECTORIES = {"section42": SECTION42, "section41": SECTION41,
                "sinusoid": SinusoidTrajectory((((0.5, 2.0, 0.3),), ((1.0, 0.7, -1.0),)),
                                               (0.1, -0.1)),
                "constant": ConstantTrajectory((0.3, -0.4)),
                "quintic": QuinticTrajectory((0.1, -0.2), (1.0, 0.5), 0.1, 0.3)}
CONTROLLER_MAKERS = {"smc": SMC, "fsmc": FSMC, "bsmc": BoundaryLayerSMC, "ctpd": ComputedTorquePD,
                     "fsmc_lookup": lambda dt: FSMC(dt=dt, lookup_points=51)}


@pytest.mark.parametrize("traj", TRAJECTORIES)
@pytest.mark.parametrize("kind", CONTROLLER_MAKERS)
def test_compiled_loop_equals_simulate(kind, traj):
    """Same kernels, same order, same times: every sample equal to the last bit."""
    plant = ArmModel(ArmParams(current=(0.1, -0.05)), disturbance=[(1, 5.0, 3.0, 0.2)])
    args = dict(dt=1e-3, duration=0.5, x0=[0.1, -0.2, 0.3, 0.0])
    ref = simulate(plant, CONTROLLER_MAKERS[kind](1e-3), TRAJECTORIES[traj], **args)
    fast = simulate_compiled(plant, CONTROLLER_MAKERS[kind](1e-3), TRAJECTORIES[traj], **args)
    assert len(fast.t) == 500 and not fast.meta["diverged"]
    _same_bits(ref, fast)


def test_compiled_loop_stops_at_divergence():
    """A 10 g arm under SMC's 3500 N·m switching blows up: the loop stops there, and the rows
    it has are the reference's."""
    plant = ArmModel(ArmParams(m1=0.01, m2=0.01, rho=0.0))
    ref = simulate(plant, SMC(), SECTION42, duration=0.2)
    fast = simulate_compiled(plant, SMC(), SECTION42, duration=0.2, max_rate=1e3)
    assert fast.meta["diverged"] and 0 < len(fast.t) < 200
    assert np.abs(ref.dq[len(fast.t)]).max() > 1e3 or not np.isfinite(ref.dq).all()
    _same_bits(fast, ref, len(fast.t))
    whole = simulate_compiled(plant, SMC(), SECTION42, duration=0.2)
    assert len(whole.t) == 200 and not whole.meta["diverged"]


def test_compiled_loop_in_pieces_is_the_loop_at_once(monkeypatch):
    """The loop runs in pieces (Ctrl-C is handled between two): pieces of 7 steps give every
    bit of the run, its controller memory carried over, and stop at the same divergence."""
    import uw_manipulator.simulator as sim

    plant = ArmModel(ArmParams(current=(0.1, -0.05)))
    args = dict(dt=1e-3, duration=0.3, x0=[0.1, -0.2, 0.3, 0.0])
    whole = simulate_compiled(plant, FSMC(1e-3), SECTION42, **args)
    weak = ArmModel(ArmParams(m1=0.01, m2=0.01, rho=0.0))
    blown = simulate_compiled(weak, SMC(), SECTION42, duration=0.2, max_rate=1e3)
    monkeypatch.setattr(sim, "CHUNK_STEPS", 7)
    _same_bits(whole, simulate_compiled(plant, FSMC(1e-3), SECTION42, **args))
    # Pieces of 7, and pieces that end on the very step that diverges.
    for size in (7, len(blown.t)):
        monkeypatch.setattr(sim, "CHUNK_STEPS", size)
        pieces = simulate_compiled(weak, SMC(), SECTION42, duration=0.2, max_rate=1e3)
        assert pieces.meta["diverged"] and len(pieces.t) == len(blown.t), size
        _same_bits(blown, pieces, len(blown.t))
    # A run that diverges on its last step says so too.
    last = simulate_compiled(weak, SMC(), SECTION42, duration=len(blown.t) * 1e-3,
                             max_rate=1e3)
    assert last.meta["diverged"] and len(last.t) == len(blown.t)


def test_an_interrupt_between_pieces_ends_the_compiled_loop(monkeypatch):
    import uw_manipulator.simulator as sim

    calls = []
    real = sim.K.closed_loop

    def loop(*args):
        calls.append(args[-5])                 # k0: the rows done before this piece
        if len(calls) == 3:
            raise KeyboardInterrupt            # what Python does with a SIGINT that came
        return real(*args)
    monkeypatch.setattr(sim, "CHUNK_STEPS", 50)
    monkeypatch.setattr(sim.K, "closed_loop", loop)
    with pytest.raises(KeyboardInterrupt):
        simulate_compiled(ArmModel(ArmParams()), SMC(), SECTION42, duration=1.0)
    assert calls == [0, 50, 100]


def _digest(res, rows=None):
    h = hashlib.sha256()
    for name, col in res.columns().items():
        h.update(name.encode())
        h.update(np.ascontiguousarray(col[:rows], dtype="<f8").tobytes())
    return h.hexdigest()


# sha256 of the columns of `uw-manipulator simulate --out` (paper.yaml, 10 s; paper.yaml
# fast.yaml, the first 2 s) written at commit 4f6f44f, before the trajectories, the fuzzy
# engine and `simulate` itself moved to compiled kernels: the results must not move by a bit.
# FSMC's two moved once, on purpose, when the fuzzy centroid became a weighted sum over the
# grid plus the split segments instead of a piece-by-piece walk (other rounding: over the whole
# paper.yaml and fast.yaml runs θ within 9e-16 rad and τ within 6e-12 N·m of the old;
# test_fuzzy holds the engine to scikit-fuzzy).
#
# FSMC's also depend on the host: its membership functions are numpy's ``np.exp`` on the
# universe grid (bit for bit scikit-fuzzy's), and numpy computes float64 ``exp`` with an
# AVX-512F routine of its own where the CPU has AVX-512F and with the C library's elsewhere,
# which round some values apart by an ulp.  The first pair was written on AVX-512 hosts; the
# second on an AVX2 host (2026-12-24), where the code of a8600ea, which wrote the first pair,
# gives the very same digests as today's: the results did not move, the host did.
try:
    from numpy._core._multiarray_umath import __cpu_features__
except ImportError:                 # numpy 1.x
    from numpy.core._multiarray_umath import __cpu_features__
_AVX512F = bool(__cpu_features__.get("AVX512F"))
REFERENCE = {
    ("smc", ()): "171fde2764b202d53bb43bec53ceb2123bd7e1065a59cf87f718a46e4582acef",
    ("fsmc", ()): ("471d9159e9111c661c2d751db5af108271ac2f8b0ac092ec406060c560aa35e1"
                   if _AVX512F else
                   "1e4f2fc8d377cc18c4d65afc98c4d10674d6f756ed0989fc9b607f01ffef4c83"),
    ("bsmc", ()): "71cf81e556f66f373e0c01621592fc655974f621600352e12a5477f2dc8dca6b",
    ("ctpd", ()): "531ca1a74d61206b685952cb2b3bfb196b196e540fa3ca4a0ed79f600a47219d",
    ("smc", ("fast.yaml",)): "e9ec868c977092b2d6f2251b9238312d56322061cb24dd3801b9ec966f18ad81",
    ("fsmc", ("fast.yaml",)): ("5e231afb8ccb68a25b2cac458d6ececd892c974c98fe7119590af71ea89bcc5f"
                               if _AVX512F else
                               "b9f8220401d8a4c4bfba04481c5e619ac5b2be3d083a28e6fa5b405c53702e04"),
    ("bsmc", ("fast.yaml",)): "17457804480411ee7f5f41ada19a1382e7ce22e13da43bc23c5b100ac60917d8",
    ("ctpd", ("fast.yaml",)): "31c793129f66171c454d39f0d547339b4c8e0d1e7c6574991bf3a292af5662ff",
}


@pytest.mark.parametrize("kind, extra", REFERENCE)
def test_simulate_results_unchanged(kind, extra):
    from uw_manipulator import config
    from uw_manipulator.names import CONTROLLERS
    from uw_manipulator.paths import config_file

    files = config.load_yaml([str(config_file(n)) for n in ("paper.yaml", *extra)])
    plant_p = config.node_params(files, "plant")
    duration = 2.0 if extra else plant_p["duration"]
    res = simulate_compiled(config.build_plant(plant_p),
                            config.build_controller(kind, config.node_params(files,
                                                                             CONTROLLERS[kind])),
                            config.build_trajectory(config.node_params(files, "trajectory")),
                            dt=plant_p["dt"], duration=duration,
                            substeps=plant_p["substeps"] or None,
                            x0=config.initial_state(plant_p))
    assert _digest(res) == REFERENCE[kind, extra]
