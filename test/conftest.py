"""Shared fixtures: random states and the paper's arm."""

import os
import time
from pathlib import Path

import numpy as np
import pytest

from uw_manipulator.model import ArmModel
from uw_manipulator.nodes import _boot
from uw_manipulator.params import ArmParams


# DDS participants this test process creates itself stay on this machine, like the nodes'.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# ... and announce themselves as the nodes do (_boot): a probe made before the graph it
# watches is otherwise seen by the graph's nodes only at Fast DDS's periodic announcement (3 s).
_boot.use_fastdds_profile()

#: The repository checkout (tests run against the installed package, which lives elsewhere).
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def rng():
    return np.random.default_rng(20231216)


@pytest.fixture
def paper_model():
    return ArmModel(ArmParams())


def random_states(rng, n, qmax=np.pi, vmax=6.0):
    """n random (θ, θ̇) pairs."""
    return rng.uniform(-qmax, qmax, (n, 2)), rng.uniform(-vmax, vmax, (n, 2))


@pytest.fixture
def graph(tmp_path, request):
    """A :class:`graphutil.GraphHarness` whose processes are killed after the test; their logs
    go into the test's report (shown when it fails)."""
    from graphutil import GraphHarness

    h = GraphHarness(tmp_path)
    try:
        yield h
    finally:
        logs = h.logs()              # before the clean-up kills what still runs
        h.cleanup()
        request.node.add_report_section("teardown", "node logs", logs)


@pytest.fixture(scope="session")
def dask_client():
    """One Dask LocalCluster (two worker processes) shared by the study tests."""
    from uw_manipulator.studies.engine import Cluster
    from uw_manipulator.studies.runner import warm_up

    with Cluster(workers=2) as client:
        client.run(warm_up)     # the workers load the compiled kernels before the first test
        yield client


def pytest_sessionstart(session):
    session.config._uw_started = time.time()


def pytest_sessionfinish(session, exitstatus):
    from graphutil import close_zygote

    close_zygote()
    if not hasattr(session.config, "workerinput"):      # the run itself, once workers are done
        # Tests kill nodes on purpose (and clean-ups kill what still runs): each leaves its
        # Fast DDS segment in /dev/shm.  Remove those of this run only.
        from uw_manipulator import shm

        n, size = shm.remove_abandoned(min_age=5.0, since=session.config._uw_started)
        if n:
            session.config._uw_shm_note = (f"removed {n} files ({size / 2**20:.1f} MiB) of Fast "
                                           "DDS segments that killed test processes left in "
                                           "/dev/shm")


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    note = getattr(config, "_uw_shm_note", None)
    if note:
        terminalreporter.write_line(note)
