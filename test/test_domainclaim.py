"""One graph of ours per ROS domain on this host: the claim, and the commands that take it.

The two-``run`` case on a live domain is in test_graph.py."""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from graphutil import CLI, graph_env, next_domain, next_domains
from uw_manipulator import domainclaim
from uw_manipulator.domainclaim import DomainBusy, claimed, current_domain

TRY_CLAIM = """
import sys
from pathlib import Path
from uw_manipulator import domainclaim
if len(sys.argv) > 2:
    domainclaim.LOCK_DIR = Path(sys.argv[2])
try:
    with domainclaim.claimed([int(sys.argv[1])], "the other"):
        print("claimed")
except domainclaim.DomainBusy as exc:
    print(exc)
"""


def try_claim_elsewhere(domain: int, lock_dir=None) -> str:
    """Claim ``domain`` in another process; what it printed."""
    return subprocess.run([sys.executable, "-P", "-c", TRY_CLAIM, str(domain),
                           *([str(lock_dir)] if lock_dir else [])],
                          capture_output=True, text=True, check=True, timeout=60).stdout


def try_claim_as(uid: int, domain: int) -> str:
    """Claim ``domain`` in a forked child running as user ``uid`` (who may not be able to run
    this interpreter afresh); what came of it."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                            # the child: no pytest, no exceptions out of here
        try:
            os.setgid(uid)
            os.setuid(uid)
            try:
                with claimed([domain], "the other"):
                    out = "claimed"
            except DomainBusy as exc:
                out = str(exc)
        except BaseException as exc:        # noqa: BLE001 - reported to the parent
            out = f"child failed: {exc!r}"
        os.write(w, out.encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as fh:
        out = fh.read()
    os.waitpid(pid, 0)
    return out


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


def test_a_claim_held_without_a_block_lasts_until_released():
    """``hold``, what the launch file keeps for the launch process's lifetime."""
    d = next_domain()
    fds = domainclaim.hold([d], "ros2 launch uw_manipulator controller:=smc")
    try:
        text = try_claim_elsewhere(d)
        assert (f"(pid {os.getpid()}: ros2 launch uw_manipulator controller:=smc) runs on "
                f"ROS_DOMAIN_ID {d}") in text, text
    finally:
        domainclaim.release(fds)
    assert try_claim_elsewhere(d).strip() == "claimed"


def test_a_claim_for_the_process_is_taken_once():
    d = next_domain()
    try:
        domainclaim.hold_for_process(d, "first")
        domainclaim.hold_for_process(d, "second")        # held already: nothing happens
        assert f"(pid {os.getpid()}: first)" in try_claim_elsewhere(d)
    finally:
        domainclaim.release([fd for fd in [domainclaim._FOR_PROCESS.pop(d, None)] if fd])
    assert try_claim_elsewhere(d).strip() == "claimed"


@pytest.mark.parametrize("env,given,want", [({}, None, 0), ({"ROS_DOMAIN_ID": ""}, None, 0),
                                            ({"ROS_DOMAIN_ID": " 7 "}, None, 7),
                                            ({"ROS_DOMAIN_ID": "7"}, 3, 3)])
def test_current_domain_as_rcl_takes_it(monkeypatch, env, given, want):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert current_domain(given) == want
    # The same, read from an environment given (a launch context's) instead of ours.
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert current_domain(given, env) == want


def test_another_user_is_refused_too(monkeypatch):
    """The lock file is made for every user (mode 0666 whatever our umask), and another
    user's claim finds it held (the first claimant's umask had locked the others out, with no
    claim and no word)."""
    if os.getuid() != 0:
        pytest.skip("needs root, to run the other claimant as another user")
    shared = Path(tempfile.mkdtemp(prefix="uw_claims_", dir="/tmp"))   # tmp_path is root's
    shared.chmod(0o1777)                    # as /tmp is
    monkeypatch.setattr(domainclaim, "LOCK_DIR", shared)
    old = os.umask(0o022)
    try:
        with claimed([3], "root's run"):
            assert domainclaim.claim_path(3).stat().st_mode & 0o777 == 0o666
            text = try_claim_as(65534, 3)
            assert "(pid " in text and "root's run) runs on ROS_DOMAIN_ID 3" in text, text
        assert try_claim_as(65534, 3) == "claimed"
    finally:
        os.umask(old)
        shutil.rmtree(shared)


def test_a_holder_that_could_not_write_its_name_is_named_by_the_kernel(monkeypatch):
    """Another user's lock file with mode 0644 opens read-only: its claimant holds the lock
    but cannot write who it is, and the text there is an earlier holder's.  The refusal names
    the process the kernel says holds the lock, not that stale pid."""
    if os.getuid() != 0:
        pytest.skip("needs root, to run the claimant as another user")
    shared = Path(tempfile.mkdtemp(prefix="uw_claims_", dir="/tmp"))
    shared.chmod(0o1777)
    monkeypatch.setattr(domainclaim, "LOCK_DIR", shared)
    lock = domainclaim.claim_path(4)
    lock.write_text("pid 999999999: an old run\n")
    lock.chmod(0o644)                       # root's, not writable for the claimant below
    ready_r, ready_w = os.pipe()
    release_r, release_w = os.pipe()
    pid = os.fork()
    if pid == 0:                            # the claimant, as nobody: no pytest from here on
        try:
            os.setgid(65534)
            os.setuid(65534)
            with claimed([4], "nobody's run"):
                os.write(ready_w, b"claimed")
                os.read(release_r, 1)
        except BaseException as exc:        # noqa: BLE001 - reported to the parent
            os.write(ready_w, f"child failed: {exc!r}".encode())
        os._exit(0)
    try:
        os.close(ready_w)
        assert os.read(ready_r, 200) == b"claimed"
        assert lock.read_text() == "pid 999999999: an old run\n"     # it could not write
        with pytest.raises(DomainBusy) as err:
            with claimed([4], "root's run"):
                pytest.fail("the block ran on a busy domain")
        assert f"(pid {pid}: " in str(err.value) and "999999999" not in str(err.value), \
            str(err.value)
    finally:
        os.write(release_w, b"x")
        os.waitpid(pid, 0)
        shutil.rmtree(shared)


def test_no_claim_where_no_lock_file_can_be_made_is_said(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(domainclaim, "LOCK_DIR", tmp_path / "missing")
    with claimed([4], "x"):
        pass
    err = capsys.readouterr().err
    assert err.startswith("warning: ROS domain 4 not claimed (") and "refused" in err, err


def test_a_bad_domain_id_in_the_environment_is_named(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "abc")
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID='abc' is not a domain id"):
        current_domain()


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


def test_the_test_harness_skips_a_domain_a_graph_holds():
    """A user's ``paper`` (domains 0 and 1) beside a test run: the tests' domains go round it."""
    import graphutil

    d = next_domain()
    assert not graphutil._claimed_now(d)
    with claimed([d], "a user's paper"):
        assert graphutil._claimed_now(d)
    assert not graphutil._claimed_now(d)


RCL_DOMAIN = """
import json, os, sys
import rclpy
from rclpy.context import Context
out = {}
for text in json.loads(sys.argv[1]):
    os.environ["ROS_DOMAIN_ID"] = text
    ctx = Context()
    try:
        rclpy.init(context=ctx)
    except Exception:               # rcl refuses it
        out[text] = None
        continue
    out[text] = ctx.get_domain_id()
    rclpy.shutdown(context=ctx)
print(json.dumps(out))
"""


def test_ros_domain_id_is_read_as_rcl_reads_it():
    """The domain claimed is the one the nodes join: rcl reads ROS_DOMAIN_ID with C's strtoul
    (base 0), so 0226 is octal, 0x1f hexadecimal, 185x is 185 and -1 the default (0).  Read
    with int(), 0226 claimed 226 while the nodes joined 150, beside a graph that held it."""
    import json

    texts = ["0226", "0150", "-1", "-2", "185x", "0x1f", " 7 ", "+5", "0", "00", "-0", "abc",
             "0x", "08", "300"]
    rcl = json.loads(subprocess.run([sys.executable, "-P", "-c", RCL_DOMAIN, json.dumps(texts)],
                                    capture_output=True, text=True, check=True,
                                    timeout=120).stdout)
    ours = {}
    for t in texts:
        try:
            ours[t] = domainclaim.rcl_domain_id(t)
        except ValueError:
            ours[t] = None
    assert ours == rcl
    assert rcl["0226"] == 150          # the case that had mixed two graphs


@pytest.mark.parametrize("env,arg,code,words", [
    ("300", None, 1, "ROS_DOMAIN_ID='300' is outside 0 .. 232"),
    ("-2", None, 1, "ROS_DOMAIN_ID='-2' is outside 0 .. 232"),
    (None, "233", 2, "argument --domain-id: must be in 0 .. 232 (got 233)"),
    (None, "-1", 2, "argument --domain-id: must be in 0 .. 232 (got -1)"),
])
def test_a_domain_fast_dds_cannot_use_is_one_line_before_anything_starts(tmp_path, env, arg,
                                                                         code, words):
    e = graph_env(next_domain())
    if env is not None:
        e["ROS_DOMAIN_ID"] = env
    r = subprocess.run([*CLI, "run", "--controller", "smc", "--bag", str(tmp_path / "bag"),
                        *(["--domain-id", arg] if arg else [])],
                       capture_output=True, text=True, timeout=120, env=e)
    assert r.returncode == code, r.stdout + r.stderr
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "bag").exists()


def test_run_claims_the_domain_rcl_reads_from_the_environment(tmp_path):
    """ROS_DOMAIN_ID in octal: the run is refused on the domain its nodes would have joined."""
    d = next_domain()
    e = graph_env(d)
    e["ROS_DOMAIN_ID"] = f"0{d:o}"
    with claimed([d], "the holder"):
        r = subprocess.run([*CLI, "run", "--controller", "smc", "--bag", str(tmp_path / "bag")],
                           capture_output=True, text=True, timeout=120, env=e)
    assert r.returncode == 1, r.stdout + r.stderr
    assert f"the holder) runs on ROS_DOMAIN_ID {d};" in r.stderr, r.stderr
