"""Where numba keeps the compiled kernels: a user cache directory, not the package directory.

Kept beside the sources, the cache survived ``pip uninstall`` (an importable, empty
``uw_manipulator`` directory stayed behind) and failed on read-only installs.  ``NUMBA_CACHE_DIR``,
when set, still decides; otherwise ``$XDG_CACHE_HOME/uw_manipulator/numba`` (by default
``~/.cache/uw_manipulator/numba``).  Numba keys each entry by the source file's directory, so
several installs share the directory without mixing their kernels.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The directory the kernels are cached in (not created here)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "uw_manipulator" / "numba"


def configure() -> Path:
    """Point numba's kernel cache at :func:`cache_dir`; call before any ``@njit(cache=True)``
    decorator runs (the locator is chosen at decoration time)."""
    import numba.core.config

    path = cache_dir()
    numba.core.config.CACHE_DIR = str(path)
    return path
