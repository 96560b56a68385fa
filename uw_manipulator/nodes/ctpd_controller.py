"""``ctpd_controller``: the CTPD controller node (see :mod:`uw_manipulator.nodes.controller`)."""

from uw_manipulator.nodes.controller import make_main

main = make_main("ctpd")

if __name__ == "__main__":
    import sys
    sys.exit(main())
