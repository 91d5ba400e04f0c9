"""Helpers of the node tests: isolated domains, real node processes, a parameter client.

Each graph gets its own ROS_DOMAIN_ID from 20-59 (another suite uses 60-90) and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. Nodes are the installed console scripts, started as
separate processes; the client side is real rclpy in the test process, calling the standard
rcl_interfaces services (what ``ros2 param set`` calls).
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path
import resource
import signal
import subprocess
import tempfile
import time

from piezo_lab.graph import executable, ros_env
from piezo_msgs_py.ros_util import BackgroundNode

_LOW, _HIGH = (int(v) for v in os.environ.get('PIEZO_TEST_DOMAINS', '20-59').split('-'))
_DOMAINS = itertools.cycle(range(_LOW + os.getpid() % 8 * 5 % (_HIGH - _LOW + 1), _HIGH + 1))


def next_domain() -> int:
    """A fresh ROS_DOMAIN_ID in 20-59 (or $PIEZO_TEST_DOMAINS, e.g. 100-130) for one graph."""
    return next(_DOMAINS)


def env_for(domain: int) -> dict[str, str]:
    """Environment of a node process on ``domain``."""
    env = ros_env(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


class NodeProc:
    """One node executable as a process, its stdout and stderr in files."""

    def __init__(self, name: str, args: list[str], env: dict[str, str]) -> None:
        self.name = name
        self.dir = Path(tempfile.mkdtemp(prefix=f'piezo-test-{name}-'))
        self.out = open(self.dir / 'stdout', 'wb')
        self.err = open(self.dir / 'stderr', 'wb')
        self.popen = subprocess.Popen([executable(name), *args], env=env, stdout=self.out,
                                      stderr=self.err, stdin=subprocess.DEVNULL)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig``, wait, return the exit status (kills after ``timeout``)."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            return -9

    def stderr(self) -> str:
        """Everything the process wrote to stderr."""
        self.err.flush()
        return (self.dir / 'stderr').read_text(errors='replace')

    def output(self) -> str:
        """stdout and stderr."""
        self.out.flush()
        return (self.dir / 'stdout').read_text(errors='replace') + self.stderr()


class RosClient(BackgroundNode):
    """rclpy in the test process on ``domain``: parameter services and topic listeners."""

    def __init__(self, domain: int) -> None:
        super().__init__('piezo_test_client', domain)
        self.messages: dict[str, list] = {}

    def listen(self, topic) -> None:
        """Keep every message of a contract topic in ``messages[topic.name]`` (of a
        sample-block topic, every sample: ``cdr.samples_of``, JointState fields)."""
        from piezo_msgs_py import topics as tp
        from piezo_msgs_py.cdr import samples_of
        self.messages[topic.name] = []

        def cb(msg, name=topic.name, samples=topic.samples):
            with self.lock:
                if samples:
                    self.messages[name].extend(samples_of(msg))
                else:
                    self.messages[name].append(msg)
        self.node.create_subscription(tp.message_type(topic), topic.name, cb,
                                      tp.qos_profile(topic, depth=1000))

    def latest(self, name: str):
        """The last message received on ``name`` (or None)."""
        with self.lock:
            return self.messages[name][-1] if self.messages[name] else None

    def get_param(self, node: str, name: str):
        """Return (ROS type, value) of one parameter via /<node>/get_parameters."""
        from rcl_interfaces.msg import ParameterType
        v = self.get_param_values(node, [name])[0]
        field = {ParameterType.PARAMETER_BOOL: 'bool_value',
                 ParameterType.PARAMETER_INTEGER: 'integer_value',
                 ParameterType.PARAMETER_DOUBLE: 'double_value',
                 ParameterType.PARAMETER_STRING: 'string_value'}.get(v.type)
        return v.type, (getattr(v, field) if field else None)


def wait_for(predicate, timeout: float, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until true or ``timeout`` seconds; return its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def fifo_threads(pid: int) -> list[int]:
    """SCHED_FIFO priorities of the process's threads on SCHED_FIFO (Python 3.11 does not
    name its threads for the OS, so they are counted, not named)."""
    out = []
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            tid = int(task.name)
            if os.sched_getscheduler(tid) == os.SCHED_FIFO:
                out.append(os.sched_getparam(tid).sched_priority)
        except OSError:
            continue  # a thread that ended meanwhile
    return out


def may_use_fifo() -> bool:
    try:
        return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] > 0
    except (OSError, AttributeError):
        return False


def assert_graph_stopped(g, codes: dict[str, int], log_of: str | None = None) -> None:
    """Every process of ``g`` (a ``piezo_lab.graph.Graph``; ``codes`` from its ``stop()``)
    exited with status 0, or did its stop work and then hung in the middleware's teardown
    (``Graph.teardown_hangs``: the rare hang inside rclpy's ``destroy_node``, its stack in its
    log), as the ros engine, the fault suite and ``piezo-lab up`` count it. ``log_of``: the
    process whose log tail the failure shows."""
    hung = g.teardown_hangs()
    bad = {n: c for n, c in codes.items() if c != 0 and n not in hung}
    assert not bad, (bad, codes, hung, g.log_tail(log_of, 30) if log_of else '')


def assert_up_stopped(text: str, names) -> None:
    """``piezo-lab up``'s output says each of ``names`` stopped with status 0, or stopped and
    then hung in the middleware's teardown (the rare hang inside rclpy's ``destroy_node``:
    the process ends itself, its stack in its log, ``runner.bounded_teardown``), which ``up``
    names on a line of its own."""
    hung = next((ln for ln in text.splitlines() if 'hung in the middleware' in ln), '')
    for name in names:
        assert f'{name}=0' in text or (f'{name}=1' in text and name in hung), text
