"""Physics invariants of the arm model (MODEL.md) over random states."""

import math

import numpy as np
import pytest
from numpy.polynomial.legendre import leggauss

from conftest import random_states
from uw_manipulator.model import ArmModel
from uw_manipulator.params import ArmParams
from uw_manipulator.simulator import PlantStepper

VARIANTS = [dict(), dict(drag=False), dict(added_mass=False), dict(buoyancy=False),
            dict(diameter2=0.08, m2=0.7, l2=0.55)]


def test_paper_net_mass_and_added_mass():
    p = ArmParams()
    assert p.net_mass(1) == pytest.approx(0.7144, abs=1e-12)
    assert p.net_mass(2) == pytest.approx(0.7144, abs=1e-12)
    np.testing.assert_allclose(p.packed()[4], math.pi * 0.05 ** 2 / 4 * 1000.0, rtol=1e-15)


@pytest.mark.parametrize("variant", VARIANTS)
def test_mass_matrix_symmetric_positive_definite(rng, variant):
    model = ArmModel(ArmParams().replace(**variant))
    for q, _ in zip(*random_states(rng, 200)):
        M = model.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_added_mass_increases_inertia(rng):
    wet, dry = ArmModel(ArmParams()), ArmModel(ArmParams(added_mass=False))
    for q, _ in zip(*random_states(rng, 100)):
        assert np.all(np.linalg.eigvalsh(wet.mass_matrix(q) - dry.mass_matrix(q)) > 0)


def _dM_dq2(model, q, h=1e-6):
    return (model.mass_matrix(q + [0, h]) - model.mass_matrix(q - [0, h])) / (2 * h)


@pytest.mark.parametrize("variant", VARIANTS)
def test_coriolis_from_christoffel_and_skew_symmetry(rng, variant):
    """C built from finite-difference Christoffel symbols reproduces c, and Ṁ − 2C is skew."""
    model = ArmModel(ArmParams().replace(**variant))
    for q, dq in zip(*random_states(rng, 100)):
        dM = [np.zeros((2, 2)), _dM_dq2(model, q)]  # M does not depend on θ1
        C = np.zeros((2, 2))
        for i in range(2):
            for j in range(2):
                C[i, j] = sum(0.5 * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * dq[k]
                              for k in range(2))
        np.testing.assert_allclose(C @ dq, model.velocity_terms(q, dq), atol=1e-7)
        np.testing.assert_allclose(model.coriolis_matrix(q, dq), C, atol=1e-7)
        Mdot = dM[1] * dq[1]
        N = Mdot - 2 * model.coriolis_matrix(q, dq)
        np.testing.assert_allclose(N, -N.T, atol=1e-8)  # Ṁ by finite differences


def test_gravity_is_gradient_of_potential(rng, paper_model):
    for q, _ in zip(*random_states(rng, 50)):
        h = 1e-6
        grad = [(paper_model.potential_energy(q + h * e) - paper_model.potential_energy(q - h * e))
                / (2 * h) for e in np.eye(2)]
        np.testing.assert_allclose(paper_model.gravity(q), grad, atol=1e-7)


def test_hanging_arm_is_at_rest():
    model = ArmModel(ArmParams())
    np.testing.assert_allclose(model.gravity([-math.pi / 2, 0.0]), 0.0, atol=1e-14)
    np.testing.assert_allclose(model.forward_dynamics([-math.pi / 2, 0], [0, 0], [0, 0]), 0.0,
                               atol=1e-13)


@pytest.mark.parametrize("variant", [dict(drag=False), dict(drag=False, added_mass=False),
                                     dict(drag=False, buoyancy=False)])
def test_energy_conserved_without_drag_and_torque(variant):
    model = ArmModel(ArmParams().replace(**variant))
    stepper = PlantStepper(model, dt=1e-3, substeps=8, x0=[0.3, 1.1, 2.0, -3.0])
    e0 = model.energy(stepper.x[:2], stepper.x[2:])
    worst = 0.0
    for _ in range(10000):
        stepper.step([0.0, 0.0])
        e = model.energy(stepper.x[:2], stepper.x[2:])
        worst = max(worst, abs(e - e0))
    scale = abs(e0) + 0.5 * stepper.x[2:] @ model.mass_matrix(stepper.x[:2]) @ stepper.x[2:]
    assert worst / scale <= 1e-8, worst / scale
    assert stepper.t == pytest.approx(10.0, abs=1e-12)


def test_dropping_velocity_terms_breaks_energy():
    """The paper's τ_m = M2 θ̈ (no c_a) drifts: the Lagrangian c_a term is what conserves energy."""
    model = ArmModel(ArmParams(drag=False))
    x = np.array([0.3, 1.1, 2.0, -3.0])
    e0 = model.energy(x[:2], x[2:])
    h = 1e-4
    for k in range(20000):
        q, dq = x[:2], x[2:]
        ca = model.added_mass_torque(q, dq, np.zeros(2))  # velocity part of the added mass
        tau = ca  # cancels c_a, as if the model had none

        def f(xx):
            return np.concatenate([xx[2:], model.forward_dynamics(xx[:2], xx[2:], tau)])
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert abs(model.energy(x[:2], x[2:]) - e0) > 0.1


def _drag_reference(p: ArmParams, q, dq, n=12):
    """Morison drag by Gauss-Legendre quadrature split at the root, computed from scratch."""
    k = [0.5 * p.rho * p.cd * p.diameter1, 0.5 * p.rho * p.cd * p.diameter2]
    wx, wy = p.current
    n1 = np.array([-math.sin(q[0]), math.cos(q[0])])
    n12 = np.array([-math.sin(q[0] + q[1]), math.cos(q[0] + q[1])])
    xg, wg = leggauss(n)

    def integrate(f, L, root):
        pts = [0.0] + ([root] if 0 < root < L else []) + [L]
        tot = 0.0
        for a, b in zip(pts[:-1], pts[1:]):
            x = 0.5 * (b - a) * xg + 0.5 * (a + b)
            tot += 0.5 * (b - a) * np.sum(wg * f(x))
        return tot

    w1 = np.dot([wx, wy], n1)
    w2 = np.dot([wx, wy], n12)
    u1 = lambda x: x * dq[0] - w1  # noqa: E731
    u2 = lambda x: p.l1 * dq[0] * math.cos(q[1]) + x * (dq[0] + dq[1]) - w2  # noqa: E731
    r1 = w1 / dq[0] if dq[0] else -1
    b = dq[0] + dq[1]
    r2 = -(p.l1 * dq[0] * math.cos(q[1]) - w2) / b if b else -1
    t1 = k[0] * integrate(lambda x: u1(x) * abs(u1(x)) * x, p.l1, r1)
    t1 += k[1] * integrate(lambda x: u2(x) * abs(u2(x)) * (p.l1 * math.cos(q[1]) + x), p.l2, r2)
    t2 = k[1] * integrate(lambda x: u2(x) * abs(u2(x)) * x, p.l2, r2)
    return np.array([t1, t2])


@pytest.mark.parametrize("current", [(0.0, 0.0), (0.4, -0.25)])
def test_drag_equals_split_quadrature(rng, current):
    p = ArmParams(current=current, diameter2=0.07)
    model = ArmModel(p)
    for q, dq in zip(*random_states(rng, 300)):
        np.testing.assert_allclose(model.drag(q, dq), _drag_reference(p, q, dq), rtol=0,
                                   atol=1e-10)


def test_drag_root_inside_link2_is_exercised(rng):
    """States whose link-2 normal speed changes sign along the link, the hard case."""
    p = ArmParams()
    model = ArmModel(p)
    hits = 0
    for q, dq in zip(*random_states(rng, 400)):
        b = dq[0] + dq[1]
        root = -(p.l1 * dq[0] * math.cos(q[1])) / b
        if 0 < root < p.l2:
            hits += 1
            np.testing.assert_allclose(model.drag(q, dq), _drag_reference(p, q, dq), atol=1e-10)
    assert hits > 30


def test_unsplit_quadrature_converges_slowly(rng):
    """Why the closed form: unsplit Gauss-Legendre misses the kink in u|u|."""
    p = ArmParams()
    model = ArmModel(p)
    q, dq = np.array([0.2, 1.0]), np.array([2.0, -3.5])  # root inside link 2
    exact = model.drag(q, dq)
    k2 = 0.5 * p.rho * p.cd * p.diameter2
    xg, wg = leggauss(8)
    x = 0.5 * p.l2 * (xg + 1)
    u = p.l1 * dq[0] * math.cos(q[1]) + x * (dq[0] + dq[1])
    unsplit = k2 * 0.5 * p.l2 * np.sum(wg * u * np.abs(u) * x)
    assert abs(unsplit - exact[1]) > 1e-6


def test_drag_is_dissipative(rng):
    for variant in VARIANTS:
        model = ArmModel(ArmParams().replace(**variant))
        for q, dq in zip(*random_states(rng, 300, vmax=20)):
            assert dq @ model.drag(q, dq) >= 0.0


def test_drag_linear_link1_formula():
    p = ArmParams()
    model = ArmModel(p.replace(diameter2=1e-9))  # link 2 nearly without drag
    q, dq = np.array([0.3, 0.0]), np.array([1.7, -1.7])  # link 2 does not rotate: b = 0
    k1 = 0.5 * p.rho * p.cd * p.diameter1
    # link 1 alone: k1 d1|d1| l1⁴/4; link 2 moves with uniform normal speed l1 d1 (c2 = 1)
    expected1 = k1 * 1.7 * 1.7 * p.l1 ** 4 / 4
    np.testing.assert_allclose(model.drag(q, dq)[0], expected1, rtol=1e-6)


@pytest.mark.parametrize("variant", VARIANTS + [dict(current=(0.3, 0.1))])
def test_forward_inverse_round_trip(rng, variant):
    model = ArmModel(ArmParams().replace(**variant), disturbance=[(1, 2.0, 3.0, 0.1),
                                                                  (2, -1.0, 0.0, math.pi / 2)])
    for q, dq in zip(*random_states(rng, 200)):
        ddq = rng.uniform(-50, 50, 2)
        t = rng.uniform(0, 10)
        tau = model.inverse_dynamics(q, dq, ddq, t)
        np.testing.assert_allclose(model.forward_dynamics(q, dq, tau, t), ddq, rtol=1e-10,
                                   atol=1e-9)


def test_switches_remove_their_term(rng):
    q, dq = np.array([0.4, -0.7]), np.array([1.5, 2.5])
    assert np.all(ArmModel(ArmParams(drag=False)).drag(q, dq) == 0)
    np.testing.assert_array_equal(ArmModel(ArmParams(gravity=False)).gravity(q), [0.0, 0.0])
    np.testing.assert_allclose(ArmModel(ArmParams(buoyancy=False)).gravity(q),
                               ArmModel(ArmParams()).gravity(q) * 1.5 / 0.7144, rtol=1e-12)


@pytest.mark.parametrize("field,value", [("m1", -1.0), ("l2", 0.0), ("rho", float("nan")),
                                         ("diameter1", float("inf")), ("drag", 1),
                                         ("current", (0.0,))])
def test_nonsense_parameters_refused_with_field_name(field, value):
    with pytest.raises(ValueError, match=field):
        ArmParams(**{field: value})


def test_rigid_part_matches_pinocchio(rng):
    """M1, c1 and G against Pinocchio's CRBA and RNEA (point masses at link ends)."""
    pin = pytest.importorskip("pinocchio")
    p = ArmParams(drag=False, added_mass=False, buoyancy=False, m1=1.3, m2=0.9, l1=0.45, l2=0.35)
    model = ArmModel(p)
    pm = pin.Model()
    j1 = pm.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "joint1")
    pm.appendBodyToJoint(j1, pin.Inertia(p.m1, np.array([p.l1, 0, 0]), np.zeros((3, 3))),
                         pin.SE3.Identity())
    j2 = pm.addJoint(j1, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([p.l1, 0, 0])),
                     "joint2")
    pm.appendBodyToJoint(j2, pin.Inertia(p.m2, np.array([p.l2, 0, 0]), np.zeros((3, 3))),
                         pin.SE3.Identity())
    pm.gravity = pin.Motion(np.array([0.0, -p.g, 0.0]), np.zeros(3))
    data = pm.createData()
    for q, dq in zip(*random_states(rng, 200)):
        M = pin.crba(pm, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(model.mass_matrix(q), M, rtol=0, atol=1e-10)
        nle = pin.rnea(pm, data, q, dq, np.zeros(2))
        np.testing.assert_allclose(model.velocity_terms(q, dq) + model.gravity(q), nle, atol=1e-10)
        ddq = rng.uniform(-20, 20, 2)
        np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq),
                                   pin.rnea(pm, data, q, dq, ddq), atol=1e-10)


def test_torque_breakdown_in_one_call_equals_the_separate_terms(rng, paper_model):
    """The plant's ~/torque_breakdown (one kernel call) gives the very values of the model's
    forward dynamics, drag, added-mass and gravity terms."""
    q, dq = random_states(rng, 200)
    taus = rng.uniform(-500, 500, (200, 2))
    for qi, dqi, tau in zip(q, dq, taus):
        ddq = paper_model.forward_dynamics(qi, dqi, tau, 0.3)
        want = np.concatenate([paper_model.drag(qi, dqi),
                               paper_model.added_mass_torque(qi, dqi, ddq),
                               paper_model.gravity(qi)])
        np.testing.assert_array_equal(paper_model.torque_breakdown(qi, dqi, tau, 0.3), want)
