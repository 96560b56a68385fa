"""The compiled kernels are cached in a user cache directory, never in the package."""

import subprocess
import sys
from pathlib import Path

import uw_manipulator
from uw_manipulator import _numba_cache

PROBE = ("from uw_manipulator import _kernels as K\n"
         "print(K.integrate._cache.cache_path)\n"
         "print(K.control_step._cache.cache_path)\n")


def cache_paths(env_extra, tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR",
                                                            "XDG_CACHE_HOME")}
    env.update(env_extra, HOME=str(tmp_path / "home"))
    r = subprocess.run([sys.executable, "-P", "-c", PROBE], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    return [Path(p) for p in r.stdout.split()]


def test_the_kernel_cache_lives_in_the_user_cache_not_the_package(tmp_path):
    package = Path(uw_manipulator.__file__).resolve().parent
    for path in cache_paths({}, tmp_path):
        assert path.is_relative_to(tmp_path / "home" / ".cache" / "uw_manipulator" / "numba")
        assert not path.is_relative_to(package)


def test_numba_cache_dir_and_xdg_cache_home_are_honoured(tmp_path):
    for path in cache_paths({"XDG_CACHE_HOME": str(tmp_path / "xdg")}, tmp_path):
        assert path.is_relative_to(tmp_path / "xdg" / "uw_manipulator" / "numba")
    for path in cache_paths({"NUMBA_CACHE_DIR": str(tmp_path / "nb")}, tmp_path):
        assert path.is_relative_to(tmp_path / "nb")


def test_cache_dir_default(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _numba_cache.cache_dir() == tmp_path / "uw_manipulator" / "numba"
