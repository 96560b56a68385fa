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
    decorator runs (the locator is chosen at decoration time).  Also loads numba's array
    lowering without SciPy's linear algebra (:func:`_load_lowering_without_scipy`)."""
    import numba.core.config

    path = cache_dir()
    numba.core.config.CACHE_DIR = str(path)
    _load_lowering_without_scipy()
    return path


def _load_lowering_without_scipy() -> None:
    """Import ``numba.np.arraymath`` with ``scipy.linalg`` held back.

    Loading the first kernel (from the cache or not) makes numba import its array lowering,
    whose ``_check_blas`` imports all of ``scipy.linalg`` (a third of a second of CPU, in every
    node process) only to learn whether BLAS-backed functions (``np.dot``, ``np.linalg``) may be
    compiled.  The kernels use none of them.  Where ``scipy.linalg`` is imported already, or
    imported later by anyone, nothing changes for it.
    """
    import sys

    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        return
    sys.modules["scipy.linalg"] = None       # `import scipy.linalg...` raises ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if sys.modules.get("scipy.linalg", 0) is None:
            del sys.modules["scipy.linalg"]
