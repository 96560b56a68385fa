"""The recorder's timing rules: the sim time at which a recorded message is logged (no rclpy)."""

from __future__ import annotations

import bisect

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
        Ticks remembered (at least); a message sent before the oldest of them is logged at
        that one.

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
        self.history = int(history)
        # Source times (ascending) and their ticks, side by side for bisect: a recorder that
        # fell behind looks a message up among hundreds of ticks taken in the same wake-up.
        self._src: list[int] = []
        self._tick: list[int] = []

    def tick(self, source_ns: int, tick_ns: int) -> None:
        """Note a ``/clock`` message: sent at wall time ``source_ns``, for sim time ``tick_ns``."""
        source_ns, tick_ns = int(source_ns), int(tick_ns)
        if self._src and source_ns < self._src[-1]:
            # Not after the last one (only a second /clock writer does that): in its place.
            i = bisect.bisect_right(self._src, source_ns)
            self._src.insert(i, source_ns)
            self._tick.insert(i, tick_ns)
        else:
            self._src.append(source_ns)
            self._tick.append(tick_ns)
        if len(self._src) >= 2 * self.history:      # forget the oldest, a half at a time
            del self._src[:-self.history], self._tick[:-self.history]

    @property
    def last_source_ns(self) -> int | None:
        """Source timestamp (wall ns) of the latest tick, ``None`` before the first."""
        return self._src[-1] if self._src else None

    def settled(self, source_ns: int) -> bool:
        """Whether a message sent at wall time ``source_ns`` has its final :meth:`sent_time`:
        a tick sent after it is known."""
        return bool(self._src) and self._src[-1] > source_ns

    def sent_time(self, source_ns: int) -> int | None:
        """Sim time (ns) at which a message sent at wall time ``source_ns`` was sent: the tick of
        the latest /clock sent before it; ``None`` before any tick is known."""
        if not self._src:
            return None
        i = bisect.bisect_right(self._src, source_ns)
        return self._tick[i - 1] if i else self._tick[0]

    def log_time(self, sent_ns: int, stamp_ns: int | None = None) -> int:
        """Log time (ns) of a message sent at sim time ``sent_ns`` with header stamp
        ``stamp_ns`` (``None``: no header)."""
        if stamp_ns is not None and 0 < stamp_ns - sent_ns <= self.max_stamp_lead_ns:
            return stamp_ns
        return sent_ns
