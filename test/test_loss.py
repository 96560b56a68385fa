"""Lost messages from gaps in the writers' publication sequence numbers."""

from uw_manipulator.bag.loss import SequenceTracker


def test_one_writer_in_order_loses_nothing():
    t = SequenceTracker()
    assert [t.observe(s) for s in range(1, 101)] == [0] * 100
    assert t.lost == 0 and t.before_first == 0


def test_gaps_are_counted_where_they_are():
    t = SequenceTracker()
    for s in (1, 2, 3, 7, 8, 20):
        t.observe(s)
    assert t.lost == 3 + 11


def test_samples_sent_before_the_first_one_received_are_not_losses():
    t = SequenceTracker()
    t.observe(41)
    t.observe(42)
    assert t.lost == 0 and t.before_first == 40


def test_a_writer_that_starts_again_opens_a_new_stream():
    """A plant started again numbers its samples from 1 again: no loss."""
    t = SequenceTracker()
    for s in range(1, 501):
        t.observe(s)
    for s in range(1, 301):
        t.observe(s)
    assert t.lost == 0


def test_two_writers_interleaved_are_told_apart():
    t = SequenceTracker(writers=2)
    a, b = iter(range(1, 400)), iter(range(1, 400))
    for k in range(300):                # a sends 200 samples, b 100, interleaved
        t.observe(next(a) if k % 3 else next(b))
    assert t.lost == 0
    t.observe(205)                      # writer a jumped from 200: 4 lost
    assert t.lost == 4


def test_missing_numbers_and_repeats_change_nothing():
    t = SequenceTracker()
    for s in (None, 1, 2, 2, 3, 0):
        assert t.observe(s) == 0
    assert t.lost == 0
