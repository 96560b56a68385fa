"""The recorder's timing rules: the sim time at which a recorded message is logged (no rclpy)."""

from __future__ import annotations

from collections import deque

from uw_manipulator.serialized import MalformedMessage, stamp_ns


def cdr_stamp_ns(data: bytes) -> int | None:
    """:func:`uw_manipulator.serialized.stamp_ns`, or None where the bytes hold no stamp."""
    try:
        return stamp_ns(data)
    except MalformedMessage:
        return None


class LogClock:
    """Sim-time log times for a recorder that do not depend on the order of delivery.

    A message is logged at the sim time at which it was *sent*: the tick of the latest
    ``/clock`` whose DDS source timestamp is not after the message's (both are wall times of
    the one host the graph runs on).  Taking ``/clock`` and the other topics as they come would
    log a command at its own step or the next one, depending on which of the two the recorder
    happened to take first.  In lockstep every message the plant sends, and every reply to it,
    is then logged at the step it belongs to, on every rerun.  A message stamped ahead of that
    time by at most ``max_stamp_lead_ns`` (a reference the trajectory sends ``lookahead``
    steps early, which races the plant's next tick) is logged at its stamp.

    Parameters
    ----------
    max_stamp_lead_ns : int
        Largest lead of a header stamp over the time of sending that is taken as the log time
        (ns); 0 never uses stamps.
    history : int
        Ticks remembered; a message sent before the oldest of them is logged at that one.

    Notes
    -----
    A message can reach the recorder before a tick sent earlier (the plant writes /clock to the
    recorder after the trajectory, and the trajectory answers at once).  A recorder therefore
    logs a message only once it is :meth:`settled`: a tick sent *after* it has arrived.  /clock
    has a single writer whose samples arrive in order, so by then every tick sent before the
    message is known and the answer cannot change.  Messages after the last tick of a run are
    settled by the end of the run (or after a bounded wait, the recorder's ``max_hold``).
    """

    def __init__(self, max_stamp_lead_ns: int = 1_000_000_000, history: int = 100_000):
        self.max_stamp_lead_ns = int(max_stamp_lead_ns)
        self._ticks: deque[tuple[int, int]] = deque(maxlen=history)

    def tick(self, source_ns: int, tick_ns: int) -> None:
        """Note a ``/clock`` message: sent at wall time ``source_ns``, for sim time ``tick_ns``."""
        self._ticks.append((int(source_ns), int(tick_ns)))

    @property
    def last_source_ns(self) -> int | None:
        """Source timestamp (wall ns) of the latest tick, ``None`` before the first."""
        return self._ticks[-1][0] if self._ticks else None

    def settled(self, source_ns: int) -> bool:
        """Whether a message sent at wall time ``source_ns`` has its final :meth:`sent_time`:
        a tick sent after it is known."""
        return bool(self._ticks) and self._ticks[-1][0] > source_ns

    def sent_time(self, source_ns: int) -> int | None:
        """Sim time (ns) at which a message sent at wall time ``source_ns`` was sent: the tick of
        the latest /clock sent before it; ``None`` before any tick is known."""
        if not self._ticks:
            return None
        for src, tick in reversed(self._ticks):     # the match is almost always the last one
            if src <= source_ns:
                return tick
        return self._ticks[0][1]

    def log_time(self, sent_ns: int, stamp_ns: int | None = None) -> int:
        """Log time (ns) of a message sent at sim time ``sent_ns`` with header stamp
        ``stamp_ns`` (``None``: no header)."""
        if stamp_ns is not None and 0 < stamp_ns - sent_ns <= self.max_stamp_lead_ns:
            return stamp_ns
        return sent_ns
