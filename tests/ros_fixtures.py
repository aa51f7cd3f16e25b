"""Helpers for in-process node tests: a private rclpy context, one executor, bounded waits.

Usage (a fixture in the test module; pytest fixtures cannot be imported without flake8
seeing a redefinition, so each module declares its own in three lines):

    @pytest.fixture
    def ros():
        with RosHarness() as harness:
            yield harness

    def test_something(ros):
        node = ros.add_node(MyNode(context=ros.context))
        log = ros.subscribe(JointState, '/joint_states')
        assert ros.spin_until(lambda: len(log) >= 3, timeout_s=5.0)
        response = ros.call(Trigger, '/my/service', Trigger.Request())

Every wait is bounded: `spin_until` returns False on timeout, `call` and `set_parameters`
raise TimeoutError. Closing the harness destroys every node it created or was given,
shuts the executor down and the context with it, even when a test failed.
"""

import time
from typing import Any, Callable, Dict, List, Optional
import uuid

from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

DEFAULT_TIMEOUT_S = 5.0
# spin_once wakes at least this often, so predicates on wall time are checked.
_SPIN_SLICE_S = 0.02


class MessageLog:
    """Messages received on one topic, in arrival order, with their arrival times."""

    def __init__(self):
        self.messages: List[Any] = []
        self.arrival_s: List[float] = []

    def _append(self, message) -> None:
        self.messages.append(message)
        self.arrival_s.append(time.monotonic())

    def __len__(self) -> int:
        return len(self.messages)

    def __getitem__(self, index):
        return self.messages[index]

    @property
    def latest(self):
        return self.messages[-1] if self.messages else None

    def clear(self) -> None:
        self.messages.clear()
        self.arrival_s.clear()


class RosHarness:
    """A private context (its own rclpy.init), a SingleThreadedExecutor on it and a probe
    node for the test's own publishers, subscriptions and clients."""

    def __init__(self, probe_name: Optional[str] = None):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes: List[Node] = []
        self.probe = self.add_node(Node(probe_name or f'test_probe_{uuid.uuid4().hex[:8]}',
                                        context=self.context))

    # --- lifetime -----------------------------------------------------------------------
    def add_node(self, node: Node) -> Node:
        """Spin `node` in this harness's executor; it is destroyed when the harness closes."""
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove_node(self, node: Node) -> None:
        """Stop spinning `node` and destroy it now (e.g. to restart it within one test)."""
        if node in self._nodes:
            self._nodes.remove(node)
            self.executor.remove_node(node)
            node.destroy_node()

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
        finally:
            for node in reversed(self._nodes):
                node.destroy_node()
            self._nodes.clear()
            rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> 'RosHarness':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # --- spinning -----------------------------------------------------------------------
    def spin_until(self, predicate: Callable[[], bool],
                   timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
        """Spin until `predicate()` is true (checked before each slice); False on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(_SPIN_SLICE_S, remaining))

    def spin_for(self, duration_s: float) -> None:
        """Spin for `duration_s` of wall time, whatever happens."""
        deadline = time.monotonic() + duration_s
        while (remaining := deadline - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(_SPIN_SLICE_S, remaining))

    def wait_for_future(self, future, timeout_s: float = DEFAULT_TIMEOUT_S, what: str = ''):
        """The result of an rclpy Future, spinning meanwhile; TimeoutError if not done."""
        if not self.spin_until(future.done, timeout_s):
            future.cancel()
            raise TimeoutError(f'{what or "future"} not done within {timeout_s} s')
        return future.result()

    # --- topics, services, parameters ---------------------------------------------------
    def subscribe(self, message_type, topic: str, qos=10) -> MessageLog:
        """Record every message on `topic` (QoS profile or depth) into a MessageLog."""
        log = MessageLog()
        self.probe.create_subscription(message_type, topic, log._append, qos)
        return log

    def publisher(self, message_type, topic: str, qos=10):
        return self.probe.create_publisher(message_type, topic, qos)

    def wait_for_subscribers(self, publisher, count: int = 1,
                             timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
        """Spin until `publisher` has matched `count` subscriptions (discovery)."""
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout_s)

    def call(self, service_type, name: str, request, timeout_s: float = DEFAULT_TIMEOUT_S):
        """Call a service and return its response; TimeoutError if it is not there or does
        not answer within `timeout_s`."""
        client = self.probe.create_client(service_type, name)
        try:
            if not self.spin_until(client.service_is_ready, timeout_s):
                raise TimeoutError(f'service {name} not available within {timeout_s} s')
            return self.wait_for_future(client.call_async(request), timeout_s,
                                        f'call to {name}')
        finally:
            self.probe.destroy_client(client)

    def set_parameters(self, node_name: str, values: Dict[str, Any],
                       timeout_s: float = DEFAULT_TIMEOUT_S) -> list:
        """Set parameters of a (possibly remote) node through its parameter services, as
        any ROS client would; returns the rcl_interfaces SetParametersResult list."""
        request = SetParameters.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()
                              for name, value in values.items()]
        name = f'{node_name.rstrip("/")}/set_parameters'
        return list(self.call(SetParameters, name, request, timeout_s).results)


def statuses_named(log: MessageLog, name: str) -> list:
    """Every diagnostic_msgs/DiagnosticStatus called `name` in a log of DiagnosticArrays
    (a node's health on /diagnostics is named by its fully qualified name), oldest first."""
    return [status for array in list(log.messages) for status in array.status
            if status.name == name]


def latest_status_named(log: MessageLog, name: str):
    """The newest DiagnosticStatus called `name` in a log of DiagnosticArrays, or None."""
    statuses = statuses_named(log, name)
    return statuses[-1] if statuses else None
