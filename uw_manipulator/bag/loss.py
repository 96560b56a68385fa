"""Counting what a recorder lost: gaps in the writers' publication sequence numbers (no rclpy).

A DDS writer numbers its samples 1, 2, 3, ... (rmw message info ``publication_sequence_number``).
A reliable reader that fell too far behind a ``KEEP_LAST`` writer, or a best-effort one, sees
jumps: each jump is a number of samples that never reached the bag.
"""

from __future__ import annotations


#: rmw's ``RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED`` (UINT64_MAX), should an RMW pass it on.
UNSUPPORTED = 2**64 - 1


def sequence_number(seq: int | None) -> int | None:
    """A writer's sample number as rclpy's message info gives it, ``None`` where the RMW gives
    none (``None``, 0 or rmw's "unsupported" marker)."""
    if seq is None or seq <= 0 or seq >= UNSUPPORTED:
        return None
    return seq


class SequenceTracker:
    """Lost samples of one topic, from the sequence numbers of the samples that arrived.

    rclpy's message info does not say which writer a sample came from, so with several writers
    on a topic their sequences are told apart by continuity: a sample continues the stream whose
    last number is the highest below its own (the usual case: exactly the previous number).  With
    one writer per topic, as in this package's graphs, the count is exact; with several it is a
    lower bound.

    Parameters
    ----------
    writers : int
        Writers known on the topic (new streams are opened up to this number, or whenever a
        sample's number is below every stream's last, i.e. a new writer started at 1).
    """

    def __init__(self, writers: int = 1):
        self.writers = max(1, int(writers))
        self._last: list[int] = []
        #: Samples missing inside the streams (sent, never received).
        self.lost = 0
        #: Samples a stream had sent before its first one reached us (before we matched it).
        self.before_first = 0

    def observe(self, seq: int | None) -> int:
        """Account for a sample numbered ``seq`` (``None``: the RMW gives no numbers); the
        number of samples found missing just before it."""
        seq = sequence_number(seq)
        if seq is None:
            return 0
        last = self._last
        if seq in last:
            return 0                         # a repeated sample: nothing new, nothing lost
        for i, prev in enumerate(last):
            if seq == prev + 1:
                last[i] = seq
                return 0
        below = [i for i, prev in enumerate(last) if prev < seq]
        if not below or len(last) < self.writers:
            last.append(seq)
            self.before_first += seq - 1
            return 0
        i = max(below, key=lambda k: last[k])
        gap = seq - last[i] - 1
        last[i] = seq
        self.lost += gap
        return gap
