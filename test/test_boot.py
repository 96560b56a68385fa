"""uw_manipulator.nodes._boot: a stop signal during a node's start-up imports is exit 0."""

import signal

import pytest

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
