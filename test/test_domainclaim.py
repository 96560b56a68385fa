"""One graph of ours per ROS domain on this host: the claim, and the commands that take it.

The two-``run`` case on a live domain is in test_graph.py."""

import os
import subprocess
import sys

import pytest

from graphutil import CLI, graph_env, next_domain, next_domains
from uw_manipulator import domainclaim
from uw_manipulator.domainclaim import DomainBusy, claimed, current_domain

TRY_CLAIM = """
import sys
from uw_manipulator.domainclaim import DomainBusy, claimed
try:
    with claimed([int(sys.argv[1])], "the other"):
        print("claimed")
except DomainBusy as exc:
    print(exc)
"""


def try_claim_elsewhere(domain: int) -> str:
    return subprocess.run([sys.executable, "-P", "-c", TRY_CLAIM, str(domain)],
                          capture_output=True, text=True, check=True, timeout=60).stdout


def test_a_claimed_domain_is_refused_to_another_process_until_released():
    d = next_domain()
    with claimed([d], "uw-manipulator run --controller smc"):
        text = try_claim_elsewhere(d)
        assert (f"another uw-manipulator graph (pid {os.getpid()}: "
                f"uw-manipulator run --controller smc) runs on ROS_DOMAIN_ID {d}") in text, text
        assert try_claim_elsewhere(next_domain()).strip() == "claimed"   # others are free
    assert try_claim_elsewhere(d).strip() == "claimed"


def test_every_domain_or_none():
    first = next_domains(2)
    with claimed([first + 1], "holder"):
        with pytest.raises(DomainBusy) as err:
            with claimed([first, first + 1], "both"):
                pytest.fail("the block ran on a busy domain")
        assert err.value.domain_id == first + 1
        # The first domain, claimed on the way, was let go again.
        assert try_claim_elsewhere(first).strip() == "claimed"


@pytest.mark.parametrize("env,given,want", [({}, None, 0), ({"ROS_DOMAIN_ID": ""}, None, 0),
                                            ({"ROS_DOMAIN_ID": " 7 "}, None, 7),
                                            ({"ROS_DOMAIN_ID": "7"}, 3, 3)])
def test_current_domain_as_rcl_takes_it(monkeypatch, env, given, want):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert current_domain(given) == want


def test_the_lock_file_is_open_to_every_user():
    d = next_domain()
    with claimed([d], "x"):
        assert domainclaim.claim_path(d).stat().st_mode & 0o666 == 0o666


@pytest.mark.parametrize("command", [
    ["run", "--controller", "smc", "--duration", "1"],
    ["paper", "--jobs", "2", "--force"],
])
def test_run_and_paper_on_a_claimed_domain_stop_before_touching_anything(tmp_path, command):
    """Refused with exit 1 and the holder named, before a bag is made or an old one deleted."""
    first = next_domains(2)
    old = tmp_path / "out" / "bags" / "s41_no_water"
    old.mkdir(parents=True)
    place = ["--bag", str(tmp_path / "bag")] if command[0] == "run" else \
        ["--out", str(tmp_path / "out")]
    with claimed([first + 1], "the holder"):
        r = subprocess.run([*CLI, *command, *place, "--domain-id",
                            str(first + (command[0] == "run"))],
                           capture_output=True, text=True, timeout=120, env=graph_env(first))
    assert r.returncode == 1, r.stdout + r.stderr
    assert f"the holder) runs on ROS_DOMAIN_ID {first + 1}" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert old.exists() and not (tmp_path / "bag").exists()
