"""Small rclpy helpers shared by the suite's nodes: message classes by name, QoS to dict."""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, TYPE_CHECKING

if TYPE_CHECKING:  # rclpy is imported where it is used: importing this module stays cheap
    from rclpy.qos import QoSProfile


def message_class(type_name: str) -> Any:
    """Return the Python class of ``pkg/msg/Type`` (raises ImportError/AttributeError)."""
    pkg, ns, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{ns}'), cls)


def _duration(d: Any) -> dict[str, int]:
    ns = int(d.nanoseconds)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """Return ``qos`` as rosbag2 writes an offered QoS profile (metadata version 9)."""
    from .bag import qos_profile_dict
    return qos_profile_dict(
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        history=qos.history.name.lower(),
        depth=qos.depth,
        liveliness=qos.liveliness.name.lower(),
        deadline=_duration(qos.deadline),
        lifespan=_duration(qos.lifespan),
        liveliness_lease_duration=_duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


FASTDDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
"""The variable Fast DDS (2.x, ROS 2 Jazzy) reads its default XML profile from."""


def fastdds_profile() -> Path:
    """The graph's Fast DDS participant profile (``fastdds_graph.xml``): 3 s lease, announced
    every 0.5 s, 20 initial announcements at 50 ms, so a SIGKILLed node is dropped by the
    others in seconds and a restarted one is discovered quickly."""
    return Path(__file__).with_name('fastdds_graph.xml')


FASTDDS_DEFAULT_LEASE_S = 20.0
"""Fast DDS's participant lease when a profile does not set one [s]."""


def participant_lease_s(env: dict | None = None) -> float:
    """The participant lease [s] of the profile ``env`` (default ``os.environ``) points
    Fast DDS to, else of :func:`fastdds_profile`; Fast DDS's 20 s if it sets none."""
    import os
    import xml.etree.ElementTree as ET
    env = os.environ if env is None else env
    path = env.get(FASTDDS_PROFILE_ENV) or str(fastdds_profile())
    try:
        lease = ET.parse(path).getroot().find('.//{*}discovery_config/{*}leaseDuration')
    except (OSError, ET.ParseError):
        return FASTDDS_DEFAULT_LEASE_S
    if lease is None:
        return FASTDDS_DEFAULT_LEASE_S
    sec, nsec = lease.find('{*}sec'), lease.find('{*}nanosec')
    return (float(sec.text) if sec is not None else 0.0) + (
        float(nsec.text) * 1e-9 if nsec is not None else 0.0)


def restart_delay(env: dict | None = None) -> float:
    """How long to wait after a graph process died before starting it again [s]: its
    participant's lease plus 0.5 s. A new process gets the dead one's participant id (and
    with it its shared-memory port); started while the others still count the dead
    participant alive, 1 in 4 restarted plants here received no command for seconds."""
    return participant_lease_s(env) + 0.5


def use_graph_profile(env: dict | None = None) -> dict:
    """Set ``FASTRTPS_DEFAULT_PROFILES_FILE`` to :func:`fastdds_profile` in ``env`` (default
    this process's ``os.environ``) unless it is set already (a lab's own profile wins)."""
    import os
    env = os.environ if env is None else env
    env.setdefault(FASTDDS_PROFILE_ENV, str(fastdds_profile()))
    return env


class BackgroundNode:
    """An rclpy node in a context of its own, spun by a daemon thread: the side of a tool or a
    test that listens to a graph and calls its services (``piezo-lab`` runners, the fault
    injector, ``piezo-lab up``'s status, the tests' client). Create subscriptions and
    publishers on ``self.node``; :meth:`call` calls a service and waits; :meth:`close` stops.
    ``domain_id`` None: $ROS_DOMAIN_ID. rclpy's signal handlers are not installed.
    """

    def __init__(self, name: str, domain_id: int | None = None) -> None:
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        use_graph_profile()  # read by Fast DDS when this process makes its first participant
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.lock = threading.Lock()
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - the context was shut down under the spin
            pass

    def call(self, srv_type: Any, service: str, request: Any, timeout: float = 10.0,
             attempts: int = 2) -> Any:
        """Call ``service`` and wait for the response (TimeoutError if it is not available or
        does not answer within ``timeout`` seconds in all).

        A request sent just after the service appeared can lose its response (the server's
        response writer had not matched this client's reader yet: seen once in a fresh-clone
        run, "no response" for 10 s); so an unanswered request is sent again from a new
        client, ``attempts`` times in all, each given an equal share of ``timeout``. Use it for
        idempotent requests (getting and setting parameters are).
        """
        import time
        deadline = time.monotonic() + timeout
        for attempt in range(1, attempts + 1):
            client = self.node.create_client(srv_type, service)
            try:
                left = deadline - time.monotonic()
                if not client.wait_for_service(timeout_sec=max(0.0, left)):
                    raise TimeoutError(f'service {service} not available')
                future = client.call_async(request)
                give_up = time.monotonic() + (deadline - time.monotonic()) / (
                    attempts - attempt + 1)
                while not future.done() and time.monotonic() < give_up:
                    time.sleep(0.005)
                if future.done():
                    return future.result()
            finally:
                self.node.destroy_client(client)
        raise TimeoutError(f'{service}: no response ({attempts} requests in {timeout:g} s)')

    def set_param(self, node: str, name: str, value: Any, timeout: float = 10.0) -> Any:
        """Call /<node>/set_parameters with one value; its Python type sets the ROS type
        (int -> INTEGER, as ``ros2 param set node name 100`` sends). Returns the
        SetParametersResult."""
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
        return self.call(SetParameters, f'/{node}/set_parameters', req, timeout).results[0]

    def get_param_values(self, node: str, names: list[str], timeout: float = 10.0) -> list:
        """The rcl_interfaces ParameterValue of each name, via /<node>/get_parameters."""
        from rcl_interfaces.srv import GetParameters
        res = self.call(GetParameters, f'/{node}/get_parameters',
                        GetParameters.Request(names=names), timeout)
        return list(res.values)

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
