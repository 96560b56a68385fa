"""Controllers on the paper's Section 4.2 case and their sampled-data details."""

import math

import numpy as np
import pytest

from uw_manipulator.controllers import FSMC, SMC, BoundaryLayerSMC, ComputedTorquePD
from uw_manipulator.metrics import summarize
from uw_manipulator.model import ArmModel
from uw_manipulator.params import ArmParams, in_air
from uw_manipulator.simulator import simulate, simulate_compiled
from uw_manipulator.trajectories import SECTION41, SECTION42


@pytest.fixture(scope="module")
def runs():
    # The compiled loop (equal to simulate bit for bit: test_simulator), a fifth of the time.
    plant = ArmModel(ArmParams())
    out = {}
    for C in (SMC, FSMC, BoundaryLayerSMC):
        out[C.name] = summarize(simulate_compiled(plant, C(dt=1e-3), SECTION42, dt=1e-3,
                                                  duration=10))
    out["smc_fast"] = summarize(simulate_compiled(plant, SMC(dt=1e-4), SECTION42, dt=1e-4,
                                                  duration=10))
    return out


def test_fsmc_converges(runs):
    m = runs["fsmc"]
    assert max(m["rms_error_settled"]) < 0.05
    # ultimately bounded near 0.04 rad (MODEL.md), so |e| <= 0.05 rad holds only from ~3.7 s
    assert max(m["convergence_time"]) < 5.0


def test_fsmc_torque_far_smoother_than_smc(runs):
    fs, sm = runs["fsmc"], runs["smc"]
    for j in range(2):
        assert fs["chatter_rms"][j] * 50 < sm["chatter_rms"][j]
        assert fs["torque_variation_per_s"][j] * 1000 < sm["torque_variation_per_s"][j]


def test_boundary_layer_smc_lies_between(runs):
    for key in ("chatter_rms", "torque_variation_per_s"):
        for j in range(2):
            assert runs["fsmc"][key][j] < runs["bsmc"][key][j] < runs["smc"][key][j]
    assert max(runs["bsmc"]["rms_error_settled"]) < 0.05


def test_smc_needs_a_fast_sampling_rate(runs):
    """MODEL.md: with ε_sw of the paper, SMC at 1 ms tracks poorly; at 0.1 ms well."""
    assert min(runs["smc"]["rms_error_settled"]) > 0.1
    assert max(runs["smc_fast"]["rms_error_settled"]) < 0.08


def test_sampled_surface_details():
    c = SMC(dt=0.01, kp=(2, 3), ki=(5, 7), kd=(1, 2), epsilon=(10, 20), nominal=None)
    q, dq = np.zeros(2), np.zeros(2)
    qd, dqd, ddqd = np.array([1.0, -1.0]), np.array([0.5, 0.0]), np.zeros(2)
    tau = c.compute(q, dq, qd, dqd, ddqd).copy()
    s0 = np.array([2 * 1 + 5 * 0.01 + 1 * 0.5, 3 * -1 + 7 * -0.01 + 0])
    np.testing.assert_allclose(c.internals["s"], s0, rtol=1e-15)
    np.testing.assert_array_equal(c.internals["sdot"], [0.0, 0.0])  # ṡ_0 = 0
    np.testing.assert_array_equal(tau, [10.0, -20.0])                # no model: τ = ε sgn(s)
    c.compute(q, dq, qd, dqd, ddqd)
    s1 = s0 + np.array([5 * 0.01, 7 * -0.01])                        # z_k = z_{k-1} + T_s e_k
    np.testing.assert_allclose(c.internals["s"], s1, rtol=1e-14)
    np.testing.assert_allclose(c.internals["sdot"], (s1 - s0) / 0.01, rtol=1e-9)
    c.reset()
    c.compute(q, dq, qd, dqd, ddqd)
    np.testing.assert_allclose(c.internals["s"], s0, rtol=1e-15)


def test_equivalent_control_uses_nominal_model(rng):
    nominal = ArmParams(m2=2.0, drag=False)
    c = FSMC(dt=1e-3, nominal=nominal)
    model = ArmModel(nominal)
    q, dq = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    qd, dqd, ddqd = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    c.compute(q, dq, qd, dqd, ddqd)
    e, ed = qd - q, dqd - dq
    a = ddqd + (50 * ed + 20 * e) / 5
    np.testing.assert_allclose(c.internals["tau_eq"], model.inverse_dynamics(q, dq, a), rtol=1e-12)


def test_torque_limit_and_runtime_gains():
    c = SMC(dt=1e-3, tau_max=(100.0, 50.0))
    tau = c.compute(np.zeros(2), np.zeros(2), np.array([3.0, 3.0]), np.zeros(2), np.zeros(2))
    np.testing.assert_array_equal(tau, [100.0, 50.0])
    c.set_gains(epsilon=(1.0, 1.0), tau_max=(math.inf, math.inf))
    assert c.gains()["epsilon"] == [1.0, 1.0]
    with pytest.raises(ValueError, match="kd"):
        c.set_gains(kd=(0.0, 1.0))
    with pytest.raises(ValueError, match="epsilon"):
        c.set_gains(epsilon=(1.0, float("nan")))


def test_ctpd_in_air_shows_the_water_effect():
    """Section 4.1: a controller blind to the water tracks worse with drag and added mass."""
    def rms_late(**variant):
        plant = ArmModel(ArmParams().replace(**variant))
        c = ComputedTorquePD(dt=1e-3, nominal=in_air(ArmParams()))
        return np.array(summarize(simulate(plant, c, SECTION41, duration=10))["rms_error_settled"])
    dry = rms_late(drag=False, added_mass=False, buoyancy=False)
    wet = rms_late(buoyancy=False)
    assert np.all(dry < 1e-3)           # exact model: converged
    assert np.all(wet > 10 * dry)


def test_warm_up_leaves_controller_reset():
    c = FSMC(dt=1e-3)
    args = (np.zeros(2), np.zeros(2), np.array([1.0, 2.0]), np.zeros(2), np.zeros(2))
    first = c.compute(*args).copy()
    c.reset()
    c.warm_up()
    np.testing.assert_array_equal(c.compute(*args), first)
