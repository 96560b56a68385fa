"""The fuzzy engine against scikit-fuzzy's own ControlSystemSimulation."""

import numpy as np
import pytest

from uw_manipulator.fuzzy import HALF_HEIGHT_SIGMA, PAPER_TABLE, FuzzyEngine, FuzzySpec, gaussmf


def _skfuzzy_outputs(engine, X):
    sim = engine.to_skfuzzy()
    sim.input["s"] = X[:, 0]
    sim.input["sdot"] = X[:, 1]
    sim.compute()
    return np.asarray(sim.output["tau_f"])


def _inputs(rng, n):
    X = rng.uniform(-1.6, 1.6, (n, 2))          # about a third of them clipped
    X[: n // 10] = np.round(X[: n // 10], 1)    # grid points and set centres exactly
    X[n // 10: n // 5, 0] = rng.choice([-1, -0.5, 0, 0.5, 1], n // 10)
    return X


def test_equals_skfuzzy_on_2000_random_inputs(rng):
    engine = FuzzyEngine()
    X = _inputs(rng, 2400)
    assert np.sum(np.abs(X) > 1) > 500
    ours = np.array([engine.evaluate(a, b) for a, b in X])
    np.testing.assert_allclose(ours, _skfuzzy_outputs(engine, X), rtol=0, atol=1e-9)


@pytest.mark.parametrize("spec", [
    FuzzySpec(universe_points=51),
    FuzzySpec(universe_points=1001, sigma_input=0.3, sigma_output=0.15),
    FuzzySpec(table=tuple(tuple(reversed(r)) for r in PAPER_TABLE)),
])
def test_equals_skfuzzy_for_other_definitions(rng, spec):
    engine = FuzzyEngine(spec)
    X = _inputs(rng, 400)
    ours = np.array([engine.evaluate(a, b) for a, b in X])
    np.testing.assert_allclose(ours, _skfuzzy_outputs(engine, X), rtol=0, atol=1e-9)


def test_output_range_matches_model_md():
    engine = FuzzyEngine()
    assert engine.evaluate(5, 5) == pytest.approx(0.83, abs=0.005)
    assert engine.evaluate(-5, -5) == pytest.approx(-0.76, abs=0.005)
    assert abs(engine.evaluate(0, 0)) < 1e-12
    g, S = engine.control_surface(41)
    assert S.max() < 0.84 and S.min() > -0.77


def test_monotone_in_s_along_the_zero_sdot_line():
    engine = FuzzyEngine()
    vals = [engine.evaluate(s, 0.0) for s in np.linspace(-1, 1, 81)]
    assert np.all(np.diff(vals) >= -1e-12)


def test_lookup_surface_error_is_small_and_measured(rng):
    engine = FuzzyEngine(lookup_points=201)
    X = rng.uniform(-1.2, 1.2, (2000, 2))
    err = max(abs(engine.evaluate_lookup(a, b) - engine.evaluate(a, b)) for a, b in X)
    assert 0 < err < 0.02


def test_spec_validation():
    with pytest.raises(ValueError, match="universe_points"):
        FuzzySpec(universe_points=2)
    with pytest.raises(ValueError, match="table"):
        FuzzySpec(table=(("NB",) * 5,) * 4)
    with pytest.raises(ValueError, match="NM"):
        FuzzySpec.from_flat_table(["NM"] * 25)


@pytest.mark.parametrize("points,sigma", [(201, HALF_HEIGHT_SIGMA), (51, 0.3), (1001, 0.05)])
def test_membership_functions_are_skfuzzys_to_the_bit(points, sigma):
    """The engine samples its sets without importing scikit-fuzzy, with the same bits."""
    import skfuzzy

    u = np.linspace(-1.0, 1.0, points)
    for c in (-1.0, -0.5, 0.0, 0.5, 1.0):
        np.testing.assert_array_equal(gaussmf(u, c, sigma), skfuzzy.gaussmf(u, c, sigma))


@pytest.mark.parametrize("spec", [FuzzySpec(), FuzzySpec(universe_points=11, sigma_output=0.5),
                                  FuzzySpec(universe_points=31, sigma_input=0.01,
                                            sigma_output=0.004),   # sets underflow to 0
                                  FuzzySpec(universe_points=1001, sigma_output=0.05)])
def test_bisected_crossings_give_the_scan_bits(rng, spec):
    """Crossings found by bisection on the sets' monotone runs give exactly what testing every
    segment of every set gives, and numpy's interpolation done without its per-call arrays (its
    segment guessed on the even grid) numpy's own."""
    from uw_manipulator import _kernels as K

    eng = FuzzyEngine(spec)
    U, MS, MD, MO, SL, RUNS, W, table = eng.kernel_args()[:8]
    assert RUNS.shape[1] == 2     # Gaussians: up, then down
    grid = np.linspace(-1.0, 1.0, 201)
    X = np.concatenate([rng.uniform(-1.3, 1.3, (1500, 2)), rng.normal(0.0, 0.05, (500, 2)),
                        rng.choice(grid, (200, 2)), [[np.nan, 0.1], [0.0, 0.0]]])
    for x, y in X:
        fast = K.fuzzy_eval(U, MS, MD, MO, SL, RUNS, W, table, x, y)
        scan = K.fuzzy_eval(U, MS, MD, MO, SL, RUNS[:, :0], W, table, x, y)
        assert np.float64(fast).tobytes() == np.float64(scan).tobytes(), (x, y)
        if np.isfinite(x):
            mu = [np.interp(min(max(x, -1.0), 1.0), U, f) for f in MS]
            j = K._segment(U, min(max(x, -1.0), 1.0))
            out = np.empty(len(MS))
            K._fuzzify(U, MS, min(max(x, -1.0), 1.0), j, out)
            assert out.tolist() == mu


def test_monotone_runs():
    from uw_manipulator.fuzzy import monotone_runs

    runs = monotone_runs([[0, 1, 1, 3, 2, 2, 0], [3, 2, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1, 1]])
    assert runs[0].tolist() == [[0, 3, 1], [3, 6, -1]]
    assert runs[1].tolist() == [[0, 6, -1], [0, 0, 0]]
    assert runs[2].tolist() == [[0, 6, 0], [0, 0, 0]]


def test_segment_is_numpys_on_uneven_grids(rng):
    """The segment guessed as if the grid were even and walked to the right one is the index
    np.interp interpolates from, on any increasing grid."""
    from uw_manipulator import _kernels as K

    for n in (2, 3, 17, 201):
        xp = np.cumsum(rng.uniform(0.01, 1.0, n)) * rng.choice([1.0, 1e-3])
        X = np.concatenate([rng.uniform(xp[0], xp[-1], 300), xp, [xp[-1]]])
        for x in X:
            assert K._segment(xp, x) == min(np.searchsorted(xp, x, "right") - 1, n - 1), (xp, x)


def test_centroid_weights_integrate_piecewise_linear_memberships(rng):
    """W[0]·y and W[1]·y are 6 ∫ x y dx and 2 ∫ y dx of the membership linear between the
    points (checked against a fine trapezoid rule)."""
    for u in (np.linspace(-1.0, 1.0, 201), np.sort(rng.uniform(-1.0, 1.0, 30))):
        y = rng.uniform(0.0, 1.0, len(u))
        W = FuzzyEngine.centroid_weights(u)
        fine = np.linspace(u[0], u[-1], 400_001)
        yf = np.interp(fine, u, y)
        np.testing.assert_allclose(W[0] @ y, 6 * np.trapezoid(fine * yf, fine), rtol=0,
                                   atol=1e-8)
        np.testing.assert_allclose(W[1] @ y, 2 * np.trapezoid(yf, fine), rtol=0, atol=1e-8)
