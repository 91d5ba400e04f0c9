"""Running nodes in a process: signals, executors, the fast loop, bounded teardown, ``main``.

:func:`run_node` / :func:`run_nodes` are the ``main`` of every node executable (and of
``composed_graph``): init rclpy without its signal handlers, build the nodes, :func:`spin`
them on one executor (:func:`make_executor`) until SIGINT or SIGTERM, run each node's last
work and tear the middleware down within a bound (:func:`bounded_teardown`). A node owning a
fast loop (the stage) runs it by :func:`run_fast_loop`.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
import faulthandler
import signal
import time
from typing import Any


def interrupt_on_signals() -> None:
    """Until the node spins: SIGINT and SIGTERM raise KeyboardInterrupt (caught in main).

    The nodes call ``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)``:
    rclpy's own handlers shut the context down from inside the signal, so a callback running
    at that moment (a timer publishing) fails with "publisher's context is invalid" and the
    node exits with a traceback.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.default_int_handler)


STOP_DUMP_S = 4.0
"""A node still stopping after this many seconds dumps its threads' stacks to stderr."""
TEARDOWN_HANG_MARK = 'in bounded_teardown'
"""Text of a stack dump (stderr) whose main thread hung in the middleware's teardown."""
TEARDOWN_LIMIT_S = 5.0
"""Longest wait for the middleware's teardown (``destroy_node``, ``rclpy.shutdown``) once a
node's own work has stopped (see :func:`bounded_teardown`)."""


def bounded_teardown(teardown: Callable[[], None], limit: float, who: str) -> None:
    """Call ``teardown``; if it has not returned after ``limit`` seconds, say so on stderr
    and end the process with status 0; if even that cannot run (the teardown holds the GIL),
    faulthandler dumps every thread's stack and ends it with status 1 half a second later.

    For the last step of a stop, after every ``on_exit`` (the recorder has closed its bag):
    rarely (about 1 stop in 100 to 300 here) ``Node.destroy_node`` never returned, inside
    rclpy's C++ with the GIL held (a Python timer could not run), and a node that ignores
    Ctrl-C is worse than one whose middleware is left to the kernel to clean up. A stack dump
    whose main thread is in ``bounded_teardown`` is how :class:`Graph` tells such a hang from
    a crash (``TEARDOWN_HANG_MARK``)."""
    import os
    import sys
    import threading

    def _give_up() -> None:
        print(f'{who}: the middleware did not finish tearing down within {limit:g} s after '
              'the node stopped; exiting without it', file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)

    faulthandler.dump_traceback_later(limit + 0.5, exit=True)  # needs no GIL
    timer = threading.Timer(limit, _give_up)
    timer.daemon = True
    timer.start()
    try:
        teardown()
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()

EXECUTOR_ENV = 'PIEZO_EXECUTOR'
"""Environment variable choosing the nodes' executor: 'events' (default) or 'single'."""


def make_executor(context=None):
    """The executor the graph's nodes spin: rclpy's EventsExecutor (C++ event queue: no wait
    set rebuilt over every entity per callback; half the per-hop cost of the
    SingleThreadedExecutor measured here), or the SingleThreadedExecutor when
    ``$PIEZO_EXECUTOR=single``. The EventsExecutor of Jazzy refuses guard conditions, so the
    nodes stop through :func:`spin`'s flag."""
    import os
    if os.environ.get(EXECUTOR_ENV, 'events') == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin(nodes, poll: float = 0.1, executor: Callable[[Any], Any] | None = None) -> None:
    """Spin ``nodes`` (one node or a list of nodes of one context) on one
    ``executor(context=...)`` (default :func:`make_executor`) until SIGINT or SIGTERM (or
    shutdown).

    The signal handler only sets a flag; the loop checks it between ``spin_once`` calls
    (at most ``poll`` seconds apart when idle), so a callback is never interrupted and never
    runs on a context shut down under it (rclpy's own handlers do that: a timer then fails
    with "context is invalid"). No busy wait: ``spin_once`` sleeps in the executor until an
    event or the timeout.
    """
    import rclpy
    nodes = list(nodes) if isinstance(nodes, (list, tuple)) else [nodes]
    context = nodes[0].context
    stop: list[int] = []

    def _on_signal(signum: int, frame: Any) -> None:
        ignore_signals()
        stop.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    exe = (executor or make_executor)(context=context)
    for node in nodes:
        exe.add_node(node)
    # a node that owns a fast loop (the stage) keeps its pace on absolute deadlines: alone in
    # its process, on a thread of its own (:func:`run_fast_loop`; the executor serves the
    # rest); composed with other nodes, between their callbacks on this thread (they hold
    # the GIL for whole callbacks: a second thread would wait for it)
    loops = [n.fast_loop for n in nodes if getattr(n, 'fast_loop', None) is not None]
    loop = loops[0] if loops and len(nodes) > 1 else None
    fast = None
    if loops and loop is None:
        import sys
        import threading
        sys.setswitchinterval(FAST_SWITCH_INTERVAL_S)
        fast = threading.Thread(target=run_fast_loop, args=(loops[0], stop),
                                name='fast_loop', daemon=True)
        fast.start()
        setup = getattr(loops[0], 'prepare_executor', None)
        if setup is not None:
            setup()  # on this thread, the executor's (``realtime.executor_setup``)
    elif not loops:
        # no fast loop in the process: every node's polls on one thread (scheduled there)
        paced = [(n, c) for n in nodes if hasattr(n, 'take_paced') for c in n.take_paced()]
        if paced:
            import threading
            fast = threading.Thread(target=run_fast_loop, args=(PacedLoop(paced), stop),
                                    name='paced', daemon=True)
            fast.start()
        elif len(nodes) == 1 and hasattr(nodes[0], 'prepare_executor'):
            nodes[0].prepare_executor()  # alone in its process: its thread's scheduling
    if loop is not None:
        loop.prepare()
    try:
        while not stop and rclpy.ok(context=context):
            due = loop.due() if loop is not None else None
            if due is None:
                exe.spin_once(timeout_sec=poll)
                if fast is not None and not fast.is_alive():
                    break  # the fast loop failed: its traceback is on stderr
                continue
            rest = due - time.monotonic() - loop.spin_tail
            if rest > 0:
                exe.spin_once(timeout_sec=min(rest, poll))
                continue
            while time.monotonic() < due:
                pass
            loop.step()
    finally:
        stop.append(0)
        if fast is not None:
            fast.join(1.0)
        ignore_signals()
        # a stop that takes longer than STOP_DUMP_S prints every thread's stack to stderr
        # (the node's log), so a hang on the way out can be found
        faulthandler.dump_traceback_later(STOP_DUMP_S, exit=False)
        for node in nodes:
            exe.remove_node(node)
        exe.shutdown()


FAST_SWITCH_INTERVAL_S = 2e-4
"""Python's thread switch interval in a process with a fast loop (default 5 ms): a thread
running a long callback yields the GIL to the waiting loop within this long."""


def run_fast_loop(loop: Any, stop: list) -> None:
    """The stage's fast loop (or a controller's :class:`PacedLoop`), on its own thread until
    ``stop`` is non-empty: ``loop.due()``
    is the monotonic time its next period is due (None: not started, or finished),
    ``loop.prepare()`` runs once on this thread first (scheduling, see
    ``realtime.realtime_setup``; ``loop.prepare_executor()``, if the loop has it, once on the
    executor's thread: ``realtime.executor_setup``), ``loop.step()`` runs each period. It
    sleeps until ``loop.spin_tail`` before each deadline, then busy-waits to it."""
    from .realtime import wait_until
    loop.prepare()
    while not stop:
        due = loop.due()
        if due is None:
            time.sleep(0.001)
            continue
        if wait_until(due, loop.spin_tail, max_sleep=0.05):
            loop.step()


class PacedLoop:
    """The paced calls (``GraphNode.take_paced``) of a process's nodes as one loop for
    :func:`run_fast_loop`, given as (node, call) pairs: each under its ``node.lock``, every
    ``call.period`` seconds on absolute deadlines (one that fell behind by a whole period
    skips ahead, it does not catch up in a burst). Each node's ``prepare_executor('poll')``
    first: the nodes' scheduling is this thread's. Composed controllers share the thread:
    a wake of it costs about 20 us of CPU, one through rclpy's EventsExecutor about 130."""

    spin_tail = 0.0  # they poll what came; a few tens of microseconds late cost nothing

    def __init__(self, calls: Sequence[tuple[Any, Any]]) -> None:
        self.calls = list(calls)
        self._due: list[float] = []

    def prepare(self) -> None:
        for node in dict.fromkeys(n for n, _ in self.calls):
            node.prepare_executor('poll')
        now = time.monotonic()
        self._due = [now + c.period for _, c in self.calls]

    def due(self) -> float:
        return min(self._due)

    def step(self) -> None:
        i = min(range(len(self.calls)), key=self._due.__getitem__)
        node, call = self.calls[i]
        with node.lock:
            call.callback()
        self._due[i] += call.period
        now = time.monotonic()
        if self._due[i] < now:
            self._due[i] = now + call.period


def ignore_signals() -> None:
    """Ignore further SIGINT/SIGTERM (while shutting down: no second traceback)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def startup_error(node_name: str, exc: Exception) -> int:
    """Print a one-line start-up error (invalid parameters) and return exit status 2."""
    import sys
    print(f'{node_name}: error: {exc}', file=sys.stderr, flush=True)
    return 2


def run_node(node_name: str, make_node: Callable[[], Any], args=None,
             executor: Callable[[Any], Any] | None = None,
             on_exit: Callable[[Any], None] | None = None) -> int:
    """The ``main`` of every node executable: :func:`run_nodes` with one node."""
    return run_nodes([(node_name, make_node, on_exit)], args, executor)


def run_nodes(nodes: Sequence[tuple[str, Callable[[], Any], Callable[[Any], None] | None]],
              args=None, executor: Callable[[Any], Any] | None = None) -> int:
    """Run one or more nodes in this process: put the suite's Fast DDS profile in place
    (:func:`ros_util.use_graph_profile`), init rclpy (without its signal handlers), build
    each node (``(name, make_node, on_exit or None)``, in order), freeze what start-up
    loaded out of the garbage collector's reach (``realtime.freeze_startup``), spin them all on one
    executor (:func:`spin`; ``executor`` as there) until Ctrl-C or SIGTERM, call each
    ``on_exit(node)``, shut down cleanly (status 0).

    Invalid start-up parameters (``ValueError`` from a ``make_node``) print one line naming
    the node and return status 2 (the nodes already built are destroyed).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from .ros_util import use_graph_profile
    # every node has the suite's middleware settings however it was started (ros2 run, ros2
    # launch, piezo-lab): read by Fast DDS when the first participant is made, below
    use_graph_profile()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    interrupt_on_signals()
    built: list[tuple[Any, Callable[[Any], None] | None]] = []
    try:
        for name, make_node, on_exit in nodes:
            try:
                built.append((make_node(), on_exit))
            except ValueError as exc:
                return startup_error(name, exc)
        from .realtime import freeze_startup
        freeze_startup()  # what start-up loaded is never traversed by a collection again
        spin([node for node, _ in built], executor=executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_signals()
        try:
            for node, on_exit in built:  # the nodes' own last work (the recorder's bag)
                if on_exit is not None:
                    on_exit(node)
        finally:
            def teardown() -> None:
                for node, _ in built:
                    node.destroy_node()
                rclpy.try_shutdown()
            bounded_teardown(teardown, TEARDOWN_LIMIT_S, ','.join(n for n, _, _ in nodes))
    return 0
