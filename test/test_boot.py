"""uw_manipulator.nodes._boot: a stop signal during a node's start-up imports is exit 0."""

import signal
import subprocess
import sys

import pytest
from graphutil import graph_env, next_domain

from uw_manipulator.nodes import _boot


@pytest.fixture
def boot(monkeypatch):
    """``_boot.run`` with its exit (os._exit) and signal handlers kept inside the test."""
    codes = []
    monkeypatch.setattr(_boot, "end_process", codes.append)
    monkeypatch.setattr(_boot, "use_fastdds_profile", lambda: None)
    monkeypatch.setattr(_boot, "_stopping", False, raising=False)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield codes
    for s, h in handlers.items():
        signal.signal(s, h)


def _importing(monkeypatch, convert):
    """An import of the node module that a SIGTERM interrupts (``convert``: as numpy's C
    extensions do, the SystemExit comes out as an ImportError)."""
    def import_module(name):
        try:
            signal.raise_signal(signal.SIGTERM)
        except SystemExit as exc:
            if convert:
                raise ImportError('PyCapsule_Import could not import module "datetime"') \
                    from exc
            raise
    monkeypatch.setattr(_boot.importlib, "import_module", import_module)


@pytest.mark.parametrize("convert", [False, True])
def test_a_stop_during_the_imports_is_exit_0(boot, monkeypatch, convert):
    """... with the garbage collector on again (it is off during a node's imports)."""
    import gc

    _importing(monkeypatch, convert)
    _boot.run("plant", [])
    assert boot == [0]
    assert gc.isenabled()


def test_an_import_error_without_a_stop_is_raised(boot, monkeypatch):
    def import_module(name):
        raise ImportError("a broken install")
    monkeypatch.setattr(_boot.importlib, "import_module", import_module)
    with pytest.raises(ImportError, match="a broken install"):
        _boot.run("plant", [])
    assert boot == []


@pytest.mark.parametrize("convert", [False, True])
def test_a_stop_while_a_server_process_warms_up_is_exit_0(boot, monkeypatch, convert):
    """The same for a warm server's waiting process (a fresh-clone CI run got exit 1: the
    SIGINT landed in rclpy's C extension, whose import reported it as ImportError)."""
    from uw_manipulator.nodes import _server, _zygote

    def warm():
        try:
            signal.raise_signal(signal.SIGTERM)
        except SystemExit as exc:
            if convert:
                raise ImportError("initialization failed") from exc
            raise
    monkeypatch.setattr(_server, "warm_node_imports", warm)
    monkeypatch.setattr(_zygote, "set_parent_death_signal", lambda sig: None)

    class Ended(Exception):
        pass

    def end(code):
        boot.append(code)
        raise Ended           # end_process never returns
    monkeypatch.setattr(_boot, "end_process", end)
    with pytest.raises(Ended):
        _server._waiting_node(-1)
    assert boot == [0]


#: An import that a SIGTERM lands in and that reports it as an ImportError, which its
#: importer takes for a missing optional extension (``try: import x / except ImportError``).
SWALLOWING_IMPORT = """
import os, signal
from uw_manipulator.nodes import _boot, _server

def swallowed():
    try:
        try:
            signal.raise_signal(signal.SIGTERM)
        except SystemExit as exc:
            raise ImportError("initialization failed") from exc
    except ImportError:
        pass                        # the importer's fallback

def swallow_in(module):
    # The stop lands in the node module's import (once), as _boot imports it.
    import importlib
    real = importlib.import_module

    def import_module(name, *a):
        if name == module:
            importlib.import_module = real
            swallowed()
        return real(name, *a)
    importlib.import_module = import_module
"""


def _exit_code(code: str, env=None) -> subprocess.CompletedProcess:
    # A hang (the old code) is the failure the timeout turns into an error.
    return subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True,
                          env=env, timeout=60)


def test_a_stop_an_import_swallowed_still_ends_a_waiting_server_process():
    """Its request pipe is held open (by itself): without the check it would wait for ever."""
    r = _exit_code(SWALLOWING_IMPORT + """
signal.signal(signal.SIGTERM, _boot._stop)
_server.warm_node_imports = swallowed
_server._zygote.set_parent_death_signal = lambda sig: None
r, w = os.pipe()
_server._waiting_node(r)
""")
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_stop_an_import_swallowed_still_ends_a_node_before_it_is_built():
    """The node's start-up imports swallowed the stop; the node must not be built and run
    (here it would wait for ever for a /clock that never comes)."""
    r = _exit_code(SWALLOWING_IMPORT + """
swallow_in('uw_manipulator.nodes.trajectory')
_boot.run('trajectory', [])
""", env=graph_env(next_domain()))
    assert r.returncode == 0 and "trajectory" not in r.stdout + r.stderr, r.stdout + r.stderr


def test_a_stop_an_import_swallowed_ends_a_node_started_with_python_m():
    """``python -m uw_manipulator.nodes._boot`` (the launcher's command) runs the module as
    ``__main__``, a second copy: the stop flag run_node reads must be the one set."""
    r = _exit_code(SWALLOWING_IMPORT + """
import runpy, sys
swallow_in('uw_manipulator.nodes.trajectory')
sys.argv = ['_boot', 'trajectory']
runpy.run_module('uw_manipulator.nodes._boot', run_name='__main__', alter_sys=True)
""", env=graph_env(next_domain()))
    assert r.returncode == 0 and "trajectory" not in r.stdout + r.stderr, r.stdout + r.stderr


def test_fast_dds_parses_the_nodes_profile():
    """A node's participant starts with our profile, and Fast DDS takes it: a malformed one is
    only logged (XMLPARSER Error), and the graph then runs on Fast DDS's defaults, where the
    plant waits up to 3 s for a participant older than itself (the recorder, the monitor)."""
    env = graph_env(next_domain())
    env.pop(_boot.PROFILE_ENV, None)        # the test process's own (conftest) is the same file
    r = _exit_code("""
import os
import rclpy
from uw_manipulator.nodes import _boot
_boot.use_fastdds_profile()
print('profile:', os.environ[_boot.PROFILE_ENV], flush=True)
rclpy.init()
node = rclpy.create_node('profile_check')
node.destroy_node()
rclpy.shutdown()
""", env=env)
    out = r.stdout + r.stderr                 # Fast DDS logs its parse errors on stdout
    assert r.returncode == 0, out
    assert f"profile: {_boot.fastdds_profile()}\n" in r.stdout, out
    assert "XMLPARSER" not in out and "Error" not in out, out
