"""Offline simulator: ZOH + RK4 stepping, result files, determinism."""

import numpy as np
import pytest

from uw_manipulator.controllers import FSMC, SMC
from uw_manipulator.model import ArmModel
from uw_manipulator.params import ArmParams
from uw_manipulator.simulator import (PlantStepper, SimResult, default_substeps, ns_to_s,
                                      period_ns, simulate)
from uw_manipulator.trajectories import SECTION42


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
