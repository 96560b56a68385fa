"""Tests of :mod:`uw_manipulator.studies.engine`: the local cluster a study runs on."""

import socket
import warnings

import pytest

from uw_manipulator.studies import engine


def test_a_study_beside_a_server_on_8787_neither_warns_nor_takes_the_port():
    """Dask's scheduler serves HTTP on 8787 by default even without a dashboard; a second
    study on the machine (or a user's own Dask dashboard) held that port and the study
    warned "Port 8787 is already in use".  Our cluster serves on a free port instead."""
    held = socket.socket()
    try:
        held.bind(("", 8787))
    except OSError:
        held.close()
        pytest.skip("port 8787 is taken on this machine: the test needs to hold it itself")
    held.listen()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with engine.Cluster(workers=1, processes=False) as client:
                assert client.submit(sum, [1, 2, 3]).result(timeout=30) == 6
                http = client.cluster.scheduler.http_server.port
    finally:
        held.close()
    assert http not in (0, 8787), http
    assert not [w for w in caught if "already in use" in str(w.message)], \
        [str(w.message) for w in caught]


def test_workers_must_be_at_least_one():
    with pytest.raises(ValueError, match="--workers must be >= 1"):
        engine.Cluster(workers=0)
