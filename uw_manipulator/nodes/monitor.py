"""The progress of a running graph, for ``uw-manipulator run`` and ``paper``: what the plant
publishes on ``plant/stats`` (diagnostic_msgs/DiagnosticStatus), seen from the command line.

Not an executable: the command line creates one :class:`RunMonitor` per graph, in its own rclpy
context on the graph's ROS domain, and turns it by :meth:`RunMonitor.spin_once` while it watches
the node processes.  It subscribes to nothing the lockstep handshake counts.
"""

from __future__ import annotations

import os

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context

from uw_manipulator import names
from uw_manipulator.nodes import _ddslock, _peers, _spin
from uw_manipulator.nodes._common import LATCHED_QOS
from uw_manipulator.nodes._spin import WaitLoop


def stats_values(msg: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a DiagnosticStatus."""
    return {kv.key: kv.value for kv in msg.values}


class RunMonitor:
    """Follow the plant's ``~/stats`` of the graph on ``domain_id`` (in ``namespace``).

    Parameters
    ----------
    on_stats : callable
        Called as ``on_stats(values)`` with the plant's statistics (``sim_time_s``, ``steps``,
        ``real_time_factor`` ..., all strings) whenever they arrive.
    """

    def __init__(self, on_stats, domain_id: int | None = None, namespace: str = "/"):
        from uw_manipulator.nodes._boot import use_fastdds_profile

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        use_fastdds_profile()              # the nodes' discovery settings, for this process too
        self.context = Context()
        kw = {} if domain_id is None else {"domain_id": int(domain_id)}
        rclpy.init(context=self.context, args=[], **kw)
        with _ddslock.creating_participant(self.context.get_domain_id()):
            self.node = rclpy.create_node(f"uw_run_monitor_{os.getpid()}", namespace=namespace,
                                          context=self.context, start_parameter_services=False,
                                          enable_rosout=False)
        self.node.create_subscription(DiagnosticStatus, f"{names.PLANT}/{names.STATS[2:]}",
                                      lambda m: on_stats(stats_values(m)), LATCHED_QOS)
        self.loop = WaitLoop(self.node)

    def spin_once(self, timeout_s: float) -> None:
        """Deliver what has arrived, waiting at most ``timeout_s``."""
        self.loop.spin_once(int(timeout_s * 1e9))

    def close(self, settle: float = 0.1, timeout: float = 2.0) -> None:
        """Leave once the graph's nodes have gone (and ``settle`` s after), so that deleting our
        DDS participant never meets a departure being processed (see
        :func:`~uw_manipulator.nodes._spin.wait_until_gone`)."""
        ns = self.node.get_namespace()
        # A killed node's endpoints and name stay until its lease ends: its processes decide.
        try:
            processes = _peers.publisher_processes(
                self.node, [t for t, _ in self.node.get_topic_names_and_types()])
        except Exception:  # an aid only: the names decide then, as before
            processes = {}
        ours = _spin.unless_hollow(self.node, lambda n, nsp: nsp == ns and
                                   names.stop_rank(n) is not None, processes=processes)
        _spin.wait_until_gone(self.node, ours, timeout, settle)
        self.loop.destroy()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
