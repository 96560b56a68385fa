"""Runs spread over Dask distributed, with a progress bar and a clean stop on Ctrl-C.

By default a :class:`distributed.LocalCluster` with one single-threaded worker process per core
(numba kernels hold the GIL; processes scale, threads would not); ``scheduler`` joins an
existing cluster (``dask scheduler`` / ``dask worker``) instead.
"""

from __future__ import annotations

import logging
import os
import signal
import sys


class Cluster:
    """Context manager yielding a ``distributed.Client``.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster (default: one per core).
    scheduler : str, optional
        Address of an existing scheduler (``tcp://host:8786``); no local cluster is started.
    processes : bool
        Local workers as processes (default) or as threads of this process (tests).
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 processes: bool = True):
        if workers is not None and workers < 1:
            raise ValueError(f"--workers must be >= 1 (got {workers})")
        self.workers, self.scheduler, self.processes = workers, scheduler, processes
        self.cluster = self.client = None

    def __enter__(self):
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=20)
            except OSError as exc:
                raise ConnectionError(f"cannot reach the Dask scheduler at {self.scheduler} "
                                      f"({exc})") from None
            return self.client
        # Workers ignore SIGINT (inherited), so that Ctrl-C in the terminal reaches only this
        # process, which then stops them in order.
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self.cluster = LocalCluster(n_workers=self.workers or os.cpu_count() or 1,
                                        threads_per_worker=1, processes=self.processes,
                                        dashboard_address=None, silence_logs=logging.ERROR,
                                        # No dashboard, but the scheduler still serves its
                                        # health routes over HTTP: on a free port, so that a
                                        # second study beside this one (a sweep and a tune)
                                        # neither warns nor takes 8787 from a user's cluster.
                                        scheduler_kwargs={"dashboard_address": ":0"})
            self.client = Client(self.cluster)
        finally:
            signal.signal(signal.SIGINT, previous)
        return self.client

    def __exit__(self, *exc):
        for thing in (self.client, self.cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:   # noqa: BLE001 - closing after an interrupt may race
                    pass
        return False


def worker_count(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


def batches(items: list, workers: int, most: int = 10) -> list[list]:
    """Split ``items`` into batches: a few per worker at least (even load), at most ``most``
    items each (a prompt stop and a live progress bar)."""
    size = max(1, min(most, len(items) // (8 * workers)))
    return [items[i:i + size] for i in range(0, len(items), size)]


def run_all(client, fn, items: list, on_results, label: str, total: int | None = None,
            done: int = 0) -> None:
    """Run ``fn(batch)`` (a list of items → a list of results) for all ``items`` on the
    cluster, handing each finished batch's results to ``on_results`` in this thread.

    A progress bar on stderr shows runs done, runs/s and the time left.  On Ctrl-C (or
    SIGTERM) the runs not finished are cancelled and :class:`KeyboardInterrupt` propagates,
    after ``on_results`` has seen everything that finished.
    """
    from distributed import as_completed
    from tqdm import tqdm

    parts = batches(items, worker_count(client))
    bar = tqdm(total=total or len(items), initial=done, desc=label, unit="runs",
               file=sys.stderr, dynamic_ncols=True, mininterval=0.5, smoothing=0.1)
    futures = client.map(fn, parts, pure=False)
    try:
        for future in as_completed(futures):
            results = future.result()
            on_results(results)
            bar.update(len(results))
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        bar.close()
