"""Tracking and control-effort metrics of a :class:`~uw_manipulator.simulator.SimResult`."""

from __future__ import annotations

import numpy as np

SETTLE_TIME = 2.0        # s; "after the transient" means t >= this
CONVERGENCE_TOL = 0.05   # rad; convergence = |e| stays below this for the rest of the run
CHATTER_CUTOFF = 20.0    # Hz


def rms(x, axis=0):
    x = np.asarray(x, float)
    return np.sqrt(np.mean(x * x, axis=axis)) if x.size else np.full(x.shape[1:], np.nan)


def convergence_time(t, err, tol=CONVERGENCE_TOL) -> np.ndarray:
    """Per joint, the first time after which |e| ≤ tol until the end (NaN if never), s."""
    out = np.full(err.shape[1], np.nan)
    for j in range(err.shape[1]):
        bad = np.nonzero(np.abs(err[:, j]) > tol)[0]
        if bad.size == 0:
            out[j] = t[0]
        elif bad[-1] + 1 < len(t):
            out[j] = t[bad[-1] + 1]
    return out


def high_frequency_rms(t, x, cutoff=CHATTER_CUTOFF) -> np.ndarray:
    """RMS of the part of each column of ``x`` above ``cutoff`` Hz (FFT high-pass)."""
    if len(t) < 4:
        return np.zeros(x.shape[1])
    dt = float(np.median(np.diff(t)))
    X = np.fft.rfft(x - x.mean(axis=0), axis=0)
    f = np.fft.rfftfreq(len(t), dt)
    X[f < cutoff] = 0.0
    return rms(np.fft.irfft(X, n=len(t), axis=0))


def total_variation_rate(t, x) -> np.ndarray:
    """Σ|Δx| divided by the duration: a chattering measure, units of x per second."""
    span = t[-1] - t[0] if len(t) > 1 else 1.0
    return np.sum(np.abs(np.diff(x, axis=0)), axis=0) / max(span, 1e-12)


def summarize(res, settle_time=SETTLE_TIME, tol=CONVERGENCE_TOL) -> dict:
    """All metrics of a run as plain lists (per joint), JSON-ready.

    RMS and max of the position error over the whole run and for t ≥ ``settle_time``; RMS of
    the velocity error; convergence time; peak torque; total variation of torque per second;
    RMS of torque above 20 Hz (chattering); control energy ∫τ² dt (N²·m²·s).
    """
    t = res.t
    e = res.error
    ev = res.dqd - res.dq
    late = t >= settle_time
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    out = {
        "duration": float(t[-1] - t[0] + dt) if len(t) else 0.0,
        "dt": dt,
        "rms_error": rms(e),
        "max_error": np.abs(e).max(axis=0),
        "rms_error_settled": rms(e[late]),
        "max_error_settled": np.abs(e[late]).max(axis=0) if late.any() else np.full(2, np.nan),
        "rms_velocity_error": rms(ev),
        "convergence_time": convergence_time(t, e, tol),
        "peak_torque": np.abs(res.tau).max(axis=0),
        "torque_variation_per_s": total_variation_rate(t, res.tau),
        "chatter_rms": high_frequency_rms(t, res.tau),
        "control_energy": np.sum(res.tau ** 2, axis=0) * dt,
    }
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}


METRIC_LABELS = {
    "rms_error": ("RMS error", "rad"),
    "max_error": ("max |error|", "rad"),
    "rms_error_settled": (f"RMS error, t ≥ {SETTLE_TIME:g} s", "rad"),
    "max_error_settled": (f"max |error|, t ≥ {SETTLE_TIME:g} s", "rad"),
    "rms_velocity_error": ("RMS velocity error", "rad/s"),
    "convergence_time": (f"convergence time (|e| ≤ {CONVERGENCE_TOL:g} rad)", "s"),
    "peak_torque": ("peak |τ|", "N·m"),
    "torque_variation_per_s": ("torque total variation", "N·m/s"),
    "chatter_rms": (f"torque RMS above {CHATTER_CUTOFF:g} Hz", "N·m"),
    "control_energy": ("control energy ∫τ² dt", "N²·m²·s"),
}
