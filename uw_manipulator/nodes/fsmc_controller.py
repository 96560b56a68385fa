"""``fsmc_controller``: the FSMC controller node (see :mod:`uw_manipulator.nodes.controller`)."""

from uw_manipulator.nodes.controller import make_main

main = make_main("fsmc")

if __name__ == "__main__":
    import sys
    sys.exit(main())
