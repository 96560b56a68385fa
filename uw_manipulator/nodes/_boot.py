"""The entry point of every node process (``lib/uw_manipulator/<exe>``, the launcher).

``python -m uw_manipulator.nodes._boot EXE [--ros-args ...]`` runs node ``EXE``.  A node takes
SIGINT/SIGTERM over itself once it runs (:class:`~uw_manipulator.nodes._spin.SignalStop`);
before that it spends a second or two importing numba, scipy and rclpy, and a stop signal then
would kill it.  This module, which imports only the standard library, makes such a signal a
clean exit 0 as well.
"""

import importlib
import signal
import sys


def _stop(signum, frame):
    raise SystemExit(0)


def wants_help(argv: list[str]) -> bool:
    """``-h``/``--help`` before any ``--ros-args`` (after it, the arguments are ROS's)."""
    head = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    return "-h" in head or "--help" in head


def run(exe: str, argv: list[str]) -> int:
    """Run node ``exe`` with the command-line arguments ``argv`` (``--ros-args ...``)."""
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if wants_help(argv):
        from uw_manipulator.schema import node_help
        sys.stdout.write(node_help(exe))
        return 0
    module = importlib.import_module(f"uw_manipulator.nodes.{exe}")
    return module.main(args=[exe, *argv])


if __name__ == "__main__":
    sys.exit(run(sys.argv[1], sys.argv[2:]))
