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
import signal
import subprocess
import tempfile
import threading
import time

from piezo_controllers.graph import executable, ros_env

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


class RosClient:
    """rclpy in the test process on ``domain``: parameter services and topic listeners."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('piezo_test_client', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.messages: dict[str, list] = {}
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down under the spin
            pass

    def listen(self, topic) -> None:
        """Keep every message of a contract topic in ``messages[topic.name]``."""
        from piezo_msgs_py import topics as tp
        self.messages[topic.name] = []

        def cb(msg, name=topic.name):
            with self.lock:
                self.messages[name].append(msg)
        self.node.create_subscription(tp.message_type(topic), topic.name, cb,
                                      tp.qos_profile(topic, depth=1000))

    def latest(self, name: str):
        """The last message received on ``name`` (or None)."""
        with self.lock:
            return self.messages[name][-1] if self.messages[name] else None

    def _call(self, srv_type, service: str, request, timeout: float = 10.0):
        client = self.node.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f'service {service} not available')
            future = client.call_async(request)
            deadline = time.monotonic() + timeout
            while not future.done():
                if time.monotonic() > deadline:
                    raise TimeoutError(f'{service}: no response')
                time.sleep(0.01)
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_param(self, node: str, name: str, value):
        """Call /<node>/set_parameters with one value; its Python type sets the ROS type
        (int -> INTEGER, as ``ros2 param set node name 100`` sends). Returns the result."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        v = ParameterValue()
        if isinstance(value, bool):
            v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
        elif isinstance(value, int):
            v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
        elif isinstance(value, float):
            v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
        else:
            v.type, v.string_value = ParameterType.PARAMETER_STRING, str(value)
        req = SetParameters.Request(parameters=[Parameter(name=name, value=v)])
        return self._call(SetParameters, f'/{node}/set_parameters', req).results[0]

    def get_param(self, node: str, name: str):
        """Return (ROS type, value) of one parameter via /<node>/get_parameters."""
        from rcl_interfaces.msg import ParameterType
        from rcl_interfaces.srv import GetParameters
        res = self._call(GetParameters, f'/{node}/get_parameters',
                         GetParameters.Request(names=[name]))
        v = res.values[0]
        field = {ParameterType.PARAMETER_BOOL: 'bool_value',
                 ParameterType.PARAMETER_INTEGER: 'integer_value',
                 ParameterType.PARAMETER_DOUBLE: 'double_value',
                 ParameterType.PARAMETER_STRING: 'string_value'}.get(v.type)
        return v.type, (getattr(v, field) if field else None)

    def close(self) -> None:
        """Stop spinning; shut the context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def wait_for(predicate, timeout: float, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until true or ``timeout`` seconds; return its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())
