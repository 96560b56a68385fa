"""Plot helpers: the M4 envelope that long time series are drawn through."""

import numpy as np

from uw_manipulator.plotting import envelope


def test_envelope_keeps_each_buckets_first_last_lowest_and_highest(rng):
    t = np.arange(100_003) * 1e-4
    y = np.sin(40 * t) + rng.normal(0, 0.3, t.size)          # a chattering signal
    te, ye = envelope(t, y, buckets=1000)
    assert len(te) == 4 * 1000 + 3 and np.all(np.diff(te) >= 0)
    np.testing.assert_array_equal(ye[-3:], y[-3:])          # the rest, as it is
    k = t.size // 1000
    for b in (0, 1, 517, 999):
        part = slice(b * k, (b + 1) * k)
        got = ye[4 * b:4 * b + 4]
        assert got[0] == y[part][0] and got[-1] == y[part][-1]
        assert got.min() == y[part].min() and got.max() == y[part].max()
        assert set(te[4 * b:4 * b + 4]) <= set(t[part])
    assert ye.min() == y.min() and ye.max() == y.max() and te[-1] == t[-1]


def test_envelope_leaves_short_series_and_keeps_gaps():
    t = np.arange(3000.0)
    assert envelope(t, np.cos(t))[0] is t
    y = np.cos(np.arange(50_000.0))
    y[1000:30_000] = np.nan                                  # no reference there
    te, ye = envelope(np.arange(50_000.0), y, buckets=1000)
    assert np.isnan(ye).sum() > 0 and np.nanmax(ye) == np.nanmax(y)
    assert np.all(np.isnan(ye[(te > 1100) & (te < 29_900)]))
