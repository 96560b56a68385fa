"""Compile every kernel into numba's cache now: ``python -m uw_manipulator.warmup``.

On a fresh install the kernels are compiled the first time something calls them, about 20 s of
CPU in all (the compiled closed loop of ``simulate`` and the studies is most of it), which the
first ``simulate``, ``run`` or test would otherwise pay.  ``setup.sh`` runs this once, as
``python -P -m uw_manipulator.warmup``: from a source checkout a plain ``-m`` would import the
checkout and fill the cache for it, not for the installed package the commands import.  Running
it again only loads the cache (a second or so).  Imports no rclpy.
"""

from __future__ import annotations

import sys
import time


def warm_all() -> None:
    """Load (compiling where the cache lacks them) the kernels of the nodes, of ``simulate``'s
    compiled loop and of the studies, for every controller."""
    from uw_manipulator import config, schema
    from uw_manipulator.names import CONTROLLERS
    from uw_manipulator.nodes._zygote import preload
    from uw_manipulator.studies.runner import warm_up as warm_studies

    preload()                    # what the node processes call (plant, fsmc, trajectory)
    for kind, node in CONTROLLERS.items():
        config.build_controller(kind, schema.node_params({}, node)).warm_up()
    warm_studies()               # simulate's compiled loop, per controller


def main(argv=None) -> int:
    import os

    import uw_manipulator
    from uw_manipulator._numba_cache import cache_dir

    t0 = time.perf_counter()
    warm_all()
    # Numba keys the cache by the source's directory: say which copy of the package this was
    # (run from a source checkout, ``python -m`` imports the checkout, not the install).
    package = os.path.dirname(os.path.abspath(uw_manipulator.__file__))
    print(f"kernels of {package} compiled into {cache_dir()} in "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
