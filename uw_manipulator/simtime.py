"""Sim time as integer nanoseconds, converted to seconds in one place (standard library only).

The ROS graph stamps messages with integer nanoseconds and the offline simulator counts steps as
``t_k = k·dt_ns``; both convert with :func:`ns_to_s`, so trajectory and controller are evaluated
at exactly the same floating-point times.
"""

from __future__ import annotations

import math


def ns_to_s(t_ns: int) -> float:
    """Integer nanoseconds to float seconds (the single conversion used everywhere)."""
    return t_ns / 1e9


def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time (anything with ``sec`` and ``nanosec``) as integer ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, t_ns: int) -> None:
    """Write integer nanoseconds ``t_ns`` into a builtin_interfaces/Time."""
    stamp.sec, stamp.nanosec = divmod(int(t_ns), 1_000_000_000)


def period_ns(dt: float) -> int:
    """``dt`` (s) as whole nanoseconds; refuses periods that are not a whole number of ns."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0 s (got {dt!r})")
    n = round(dt * 1e9)
    if n < 1 or abs(n - dt * 1e9) > 1e-6 * max(1.0, dt * 1e9):
        raise ValueError(f"dt must be a whole number of nanoseconds (got {dt!r} s)")
    return n


def steps_for(duration: float, dt: float) -> int:
    """Number of control updates in ``duration`` seconds."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s (got {duration!r})")
    return max(1, round(duration / dt))
