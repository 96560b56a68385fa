"""A lean single-node executor: one rcl wait set, callbacks called directly.

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python, through generators, context
managers and task objects, for every callback it runs.  On this project's 2-core machine that
costs a few hundred µs per message, more than the DDS hop itself, and in lockstep every step
crosses three processes, so the executor set the real-time factor.  :class:`WaitLoop` keeps the
same semantics for what our nodes use (subscriptions, timers, services, guard conditions,
waitables such as QoS event handlers; timers first, then each ready subscription's messages, at
most its history depth per wait) and
never holds an entity's handle while a user callback runs.

:class:`SignalStop` replaces rclpy's signal handling.  rclpy's handler thread triggers the
executors' guard conditions and *then* shuts every context down, so the main thread, woken by
the first step, tears the node down while the other thread is still inside ``rcl_shutdown``:
that race made nodes stopped by SIGINT/SIGTERM crash (SIGSEGV) or spin forever in
``destroy_node`` now and then.  Here a watcher thread only records the signal and wakes the loop;
the main thread alone finishes the callback it is in, destroys the node and shuts rclpy down.
"""

from __future__ import annotations

import os
import signal
import threading
import time

from rclpy.exceptions import InvalidHandle
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import NodeNameNonExistentError
from rclpy.qos import HistoryPolicy
from rclpy.subscription import Subscription

from uw_manipulator.stopsignals import STOP_SIGNALS

#: Most messages one wait takes from a subscription (KEEP_ALL, or a deeper history).
MAX_BURST = 100_000
#: Upper bound on one wait (ns): the loop re-checks the context at least this often.
WAIT_NS = 200_000_000
#: Services and QoS events are waited on at least this often (ns).
COLD_PERIOD_NS = 10_000_000


def _drive(coro) -> None:
    """Run an ``async def`` callback that never awaits anything pending (rclpy's own are so)."""
    try:
        coro.send(None)
    except StopIteration:
        pass
    else:
        coro.close()
        raise RuntimeError("a callback awaited a future; WaitLoop runs synchronous callbacks")


def take_all(sub, limit: int = 100_000) -> int:
    """Run ``sub``'s callback on every message it holds (at most ``limit``); how many.

    A wake-up then serves a whole burst: one wait per burst instead of one per message.  The
    loop looks everything up once: per message it is a take and a call (a recorder takes tens
    of thousands a second).  A callback that destroys the subscription ends it."""
    try:
        take = sub.handle.take_message
    except InvalidHandle:
        return 0
    msg_type, raw, callback = sub.msg_type, sub.raw, sub.callback
    message_only = sub._callback_type is Subscription.CallbackType.MessageOnly
    n = 0
    while n < limit:
        try:
            taken = take(msg_type, raw)
        except (InvalidHandle, _rclpy.RCLError):
            if sub.handle.pointer == 0:     # destroyed (by the callback): the burst ends
                break
            raise
        if taken is None:
            break
        if message_only:
            callback(taken[0])
        else:
            callback(*taken)
        n += 1
    return n


def burst_limit(sub) -> int:
    """How many messages one wait takes from ``sub``: at most what its history holds.

    More than that arrived during the burst itself, and a callback that makes its own input
    (a lockstep plant fed by two controllers: every command sends a state, every state brings
    two commands) would otherwise keep the loop in one burst and starve the timers, among them
    the watchdog that stops such a graph."""
    qos = sub.qos_profile
    if qos.history == HistoryPolicy.KEEP_LAST and qos.depth > 0:
        return min(qos.depth, MAX_BURST)
    return MAX_BURST


def _serve(srv) -> int:
    """Take and answer every pending request of service ``srv``; how many."""
    n = 0
    while True:
        try:
            request, header = srv.handle.service_take_request(srv.srv_type.Request)
        except (InvalidHandle, TypeError):
            return n
        if header is None:
            return n
        srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
        n += 1


class SignalStop:
    """SIGINT and SIGTERM, seen by a watcher thread through Python's signal wake-up fd.

    Create it in the main thread before ``rclpy.init`` (with ``SignalHandlerOptions.NO``).
    Whichever thread the kernel delivers a signal to, Python's C-level handler writes its number
    to the wake-up pipe; the watcher thread reads it, records it and wakes the loop, whose
    :meth:`WaitLoop.spin` then returns.  Before the loop spins (the node is still being built)
    the Python-level handler raises KeyboardInterrupt in the main thread instead.  Signals after
    the first do not start another stop; :attr:`count` lets the teardown see that the sender
    insists (a second Ctrl-C, ``ros2 launch``'s SIGTERM after its SIGINT) and stop waiting for
    acknowledgements.  An inherited SIG_IGN (a background job) is overridden, as rclpy does.
    """

    def __init__(self):
        self.signum: int | None = None
        #: Stop signals seen so far (by the watcher thread).
        self.count = 0
        self._lock = threading.Lock()
        self._loop: WaitLoop | None = None
        self._building = True
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._r = r
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        for s in STOP_SIGNALS:
            signal.signal(s, self._handler)
        threading.Thread(target=self._watch, name="uw-signals", daemon=True).start()

    @property
    def requested(self) -> bool:
        """True once SIGINT or SIGTERM has arrived."""
        return self.signum is not None

    def _handler(self, signum, frame):
        # Runs in the main thread between two bytecodes; never takes the lock (the main
        # thread may hold it).
        if self.signum is None:
            self.signum = signum
        if self._building:
            raise KeyboardInterrupt

    def _watch(self) -> None:
        while True:
            data = os.read(self._r, 64)
            hit = [b for b in data if b in STOP_SIGNALS]
            if not hit:
                continue
            with self._lock:
                if self.signum is None:
                    self.signum = hit[0]
                self.count += len(hit)
                loop = self._loop
            if loop is not None:
                loop.wake()

    def tearing_down(self) -> None:
        """The node is being torn down: signals from now on are counted, never raised (the
        teardown must finish even if the node was still being built when it was stopped)."""
        with self._lock:
            self._building = False

    def attach(self, loop: "WaitLoop") -> bool:
        """Let a signal wake ``loop``; False if one has arrived already."""
        with self._lock:
            self._building = False
            if self.signum is not None:
                return False
            self._loop = loop
            return True

    def detach(self) -> None:
        with self._lock:
            self._loop = None


class WaitLoop:
    """Spin one node until its context shuts down or a :class:`SignalStop` fires.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; entities it creates or destroys inside callbacks are picked up on the next
        wait.
    stop : SignalStop, optional
        Ends :meth:`spin` on SIGINT/SIGTERM.
    """

    def __init__(self, node, stop: SignalStop | None = None):
        self.node = node
        self.context = node.context
        self.stop = stop
        self._wake = GuardCondition(None, None, context=self.context)
        # A shutdown from elsewhere (rclpy.shutdown, rclpy's own signal handler) wakes the wait.
        self.context.on_shutdown(self.wake)
        self._key = None
        self._wait_set = None
        self.cold_period_ns = COLD_PERIOD_NS
        self._next_cold = 0

    def _entities(self):
        n = self.node
        return (tuple(n.subscriptions), tuple(n.timers), tuple(n.services), tuple(n.guards),
                tuple(n.waitables))

    def _rebuild(self, ents) -> None:
        subs, timers, services, guards, waitables = ents
        n_events = n_subs = n_timers = n_services = n_guards = n_clients = 0
        for w in waitables:
            c = w.get_num_entities()
            n_subs += c.num_subscriptions
            n_guards += c.num_guard_conditions
            n_timers += c.num_timers
            n_clients += c.num_clients
            n_services += c.num_services
            n_events += c.num_events
        self._wait_set = _rclpy.WaitSet(len(subs) + n_subs, len(guards) + 1 + n_guards,
                                        len(timers) + n_timers, n_clients,
                                        len(services) + n_services, n_events,
                                        self.context.handle)
        self._subs = {s.handle.pointer: (s, burst_limit(s)) for s in subs}
        self._timers = {t.handle.pointer: t for t in timers}
        self._services = {s.handle.pointer: s for s in services}
        self._guards = {g.handle.pointer: g for g in guards}
        self._key = ents

    def spin_once(self, timeout_ns: int = WAIT_NS) -> None:
        """Wait for work up to ``timeout_ns`` and run every ready callback once.

        Subscriptions, timers and the signal guard are in every wait.  Services, guard
        conditions and waitables (QoS event handlers: two per publisher and subscription, each
        costing about a µs of Python per wait) join only every :attr:`cold_period_ns`, which
        bounds a parameter service's response time.
        """
        ents = self._entities()
        if ents != self._key:
            self._rebuild(ents)
        subs, timers, services, guards, waitables = ents
        now = time.monotonic_ns()
        cold = now >= self._next_cold
        if cold:
            self._next_cold = now + self.cold_period_ns
        else:
            timeout_ns = min(timeout_ns, max(0, self._next_cold - now))
        ws = self._wait_set
        ws.clear_entities()
        try:
            for s in subs:
                ws.add_subscription(s.handle)
            for t in timers:
                ws.add_timer(t.handle)
            ws.add_guard_condition(self._wake.handle)
            if cold:
                for s in services:
                    ws.add_service(s.handle)
                for g in guards:
                    ws.add_guard_condition(g.handle)
                for w in waitables:
                    w.add_to_wait_set(ws)
        except InvalidHandle:
            self._key = None            # destroyed since the last wait: rebuild next time
            return
        ws.wait(timeout_ns)
        if not self.context.ok():
            return
        ready_w = [w for w in waitables if w.is_ready(ws)] if cold else ()
        ready_t = ws.get_ready_entities("timer")
        ready_s = ws.get_ready_entities("subscription")
        ready_v = ws.get_ready_entities("service") if cold else ()
        ready_g = ws.get_ready_entities("guard_condition") if cold else ()
        for w in ready_w:
            data = w.take_data()
            _drive(w.execute(data))
        for ptr in ready_t:
            tmr = self._timers.get(ptr)
            if tmr is None:
                continue
            try:
                if not tmr.handle.is_timer_ready():
                    continue           # cancelled meanwhile (rcl reports it ready anyway)
                tmr.handle.call_timer()
            except InvalidHandle:
                continue               # destroyed by an earlier callback of this round
            tmr.callback()
        for ptr in ready_s:
            entry = self._subs.get(ptr)
            if entry is not None:
                take_all(*entry)
        for ptr in ready_v:
            srv = self._services.get(ptr)
            if srv is not None:
                _serve(srv)
        for ptr in ready_g:
            gc = self._guards.get(ptr)
            if gc is not None and gc.callback is not None:
                gc.callback()

    def serve_services(self, timeout_ns: int = 0) -> int:
        """Answer every service request waiting now (or arriving within ``timeout_ns``),
        without running any other callback; how many were answered.

        A node that is finishing (waiting for acknowledgements) keeps answering parameter
        requests this way: a client that found the service gets a reply, never silence."""
        services = tuple(self.node.services)
        if not services:
            if timeout_ns > 0:
                time.sleep(timeout_ns / 1e9)
            return 0
        ws = _rclpy.WaitSet(0, 1, 0, 0, len(services), 0, self.context.handle)
        try:
            for srv in services:
                ws.add_service(srv.handle)
            ws.add_guard_condition(self._wake.handle)
        except InvalidHandle:
            return 0
        ws.wait(timeout_ns)
        ready = set(ws.get_ready_entities("service"))
        return sum(_serve(srv) for srv in services if srv.handle.pointer in ready)

    def wake(self) -> None:
        """End the current wait early (safe from any thread)."""
        try:
            self._wake.trigger()
        except InvalidHandle:
            pass

    def spin(self, after_round=None) -> None:
        """Run callbacks until a stop signal or the end of the context.

        ``after_round()``, if given, runs after every wait and its callbacks (the recorder
        writes the batch it has just taken)."""
        if self.stop is not None and not self.stop.attach(self):
            return
        try:
            while self.context.ok() and not (self.stop is not None and self.stop.requested):
                self.spin_once()
                if after_round is not None:
                    after_round()
        finally:
            if self.stop is not None:
                self.stop.detach()

    def destroy(self) -> None:
        """Release the wait set and the wake-up guard condition (before the node goes)."""
        self._wait_set = None
        self._key = None
        try:
            self._wake.destroy()
        except InvalidHandle:
            pass


def spin(node, stop: SignalStop | None = None) -> None:
    """``rclpy.spin`` for one node through :class:`WaitLoop`."""
    loop = WaitLoop(node, stop)
    try:
        loop.spin()
    finally:
        loop.destroy()


#: A node whose publishers, subscriptions and services have all gone from the graph view this
#: long while its name stays counts as gone (s): the removal of its name and its participant's
#: departure were both lost, and the name would stay until the participant's lease ends (20 s;
#: about one run in 100 of the soak waited out a successor's 3 s for one).
HOLLOW_S = 0.5


def has_endpoints(node, name: str, namespace: str) -> bool:
    """Whether ``node``'s graph view shows a publisher, subscription or service of node
    ``name`` in ``namespace``."""
    try:
        return bool(node.get_publisher_names_and_types_by_node(name, namespace)
                    or node.get_subscriber_names_and_types_by_node(name, namespace)
                    or node.get_service_names_and_types_by_node(name, namespace))
    except NodeNameNonExistentError:
        return False


#: A node whose every known process has ended counts as gone this long after that was first
#: seen, while its name stays (s): time for a departure it did send to be processed, for
#: deleting our participant meanwhile is what the stop order avoids.
ENDED_SETTLE_S = 0.2


def unless_hollow(node, leaving, hollow_s: float = HOLLOW_S, say=None, processes=None):
    """``leaving(name, namespace)`` for :func:`wait_until_gone` and :func:`follow_out`, but
    false for a node whose processes, as ``processes`` knows them (``{(name, namespace):
    {pid & 0xffff, ...}}``, :func:`._peers.publisher_processes`), have all ended
    :data:`ENDED_SETTLE_S` ago (a killed node's endpoints and name stay in the graph view
    until its lease ends), or that has shown no endpoint for ``hollow_s`` s while its name
    stays; ``say(name, namespace, why)`` is called once when that is decided.  A node leaving
    as it should loses its endpoints and its name within milliseconds."""
    from uw_manipulator.nodes import _peers

    since: dict[tuple, float] = {}
    ended_since: dict[tuple, float] = {}
    dropped: set[tuple] = set()
    processes = {} if processes is None else processes     # the caller's, as it grows

    def still_leaving(name, namespace) -> bool:
        if not leaving(name, namespace):
            return False
        key = (name, namespace)
        if key in dropped:
            return False
        now = time.monotonic()
        pids = processes.get(key)
        if not pids or any(_peers.process_alive(p) for p in pids):
            ended_since.pop(key, None)
        elif now - ended_since.setdefault(key, now) >= ENDED_SETTLE_S:
            dropped.add(key)
            if say is not None:
                say(name, namespace, "its process has ended")
            return False
        if has_endpoints(node, name, namespace):
            since.pop(key, None)
            return True
        if now - since.setdefault(key, now) < hollow_s:
            return True
        dropped.add(key)
        if say is not None:
            say(name, namespace, f"it has had no endpoint for {hollow_s:g} s but its name "
                                 "stays in the graph (its departure was lost)")
        return False
    return still_leaving


def follow_out(node, leaving, grace: float, timeout: float, settle: float, idle=None,
               give_up=None) -> str:
    """After a stop signal: leave after the nodes for which ``leaving(name, namespace)`` holds if
    they are leaving too, without waiting for nodes that stay.

    A graph signalled at once (Ctrl-C on ``ros2 launch``) has its nodes leave one after the
    other, as a finished run does (:func:`wait_until_gone`): once one of them has left within
    ``grace`` s, wait for all of them (``timeout`` s in all) and ``settle``.  A node stopped
    alone sees none of them leave and goes after ``grace``.  Returns ``"absent"`` (none was in
    the graph: gone before our signal), ``"stayed"``, ``"followed"``, ``"timeout"`` or
    ``"given up"`` (``give_up()`` became true)."""
    def present() -> set:
        return {(n, ns) for n, ns in node.get_node_names_and_namespaces() if leaving(n, ns)}
    start = time.monotonic()
    first = present()
    if not first:
        return "absent"
    while first <= present():             # until one of them has gone
        if give_up is not None and give_up():
            return "given up"
        if time.monotonic() - start >= grace:
            return "stayed"
        if idle is not None:
            idle(5_000_000)
        else:
            time.sleep(0.005)
    rest = max(0.0, timeout - (time.monotonic() - start))
    if wait_until_gone(node, leaving, rest, settle, idle, give_up):
        return "followed"
    return "given up" if give_up is not None and give_up() else "timeout"


def wait_until_gone(node, leaving, timeout: float, settle: float, idle=None,
                    give_up=None) -> bool:
    """Wait (at most ``timeout`` wall s) until no node for which ``leaving(name, namespace)``
    holds is in the graph any more, and ``settle`` s after that; whether that happened.

    Fast DDS's participant deletion waits for any discovery callback in flight while holding the
    lock that callback needs (eProsima/Fast-DDS#6513): deleting ours while a peer's departure is
    being processed can spin for ever.  A peer's node leaves the graph first, its participant
    just after; ``settle`` covers the second.  ``idle(timeout_ns)`` is called between looks (a
    node keeps answering its services there); by default the thread sleeps 5 ms.  The wait ends
    (False) as soon as ``give_up()``, if given, is true.
    """
    end = time.monotonic() + timeout
    gone_at = None
    while time.monotonic() < end and not (give_up is not None and give_up()):
        present = any(leaving(n, ns) for n, ns in node.get_node_names_and_namespaces())
        now = time.monotonic()
        if present:
            gone_at = None
        elif gone_at is None:
            gone_at = now
        elif now - gone_at >= settle:
            return True
        if idle is not None:
            idle(5_000_000)
        else:
            time.sleep(0.005)
    return False

