"""The signals that stop a node, a graph or a command, and holding them (standard library only).

The nodes' signal watcher (:class:`uw_manipulator.nodes._spin.SignalStop`), the zygote and the
launcher that hold them while a graph starts, and the command forwarded to a server all read
them here.
"""

from __future__ import annotations

import contextlib
import signal

#: The signals that stop a node (and a graph).
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


@contextlib.contextmanager
def signals_held():
    """Block :data:`STOP_SIGNALS` in this thread for the block; one that came meanwhile is
    delivered (with the process's handlers) as it ends.

    It holds a signal sent to the process only while no other thread has them unblocked (the
    launcher's ``run``: its main thread, before its monitor exists; ``paper``'s graphs run in
    worker threads and stop by an event instead)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, ())     # the mask, unchanged
    try:
        # Inside the try: the call itself may raise for a signal that was pending, after the
        # mask has changed.
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
