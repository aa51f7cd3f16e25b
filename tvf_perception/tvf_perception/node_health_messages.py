"""Node health on the wire: diagnostic_msgs on /diagnostics, and the publisher every node uses.

`diagnostic_status(health, name, hardware_id)` encodes a `tvf_perception.node_health.
NodeHealth`; `NodeHealthPublisher(node, report, hardware_id)` publishes the node's report
(a callable returning a NodeHealth) as one DiagnosticArray on `ros_interfaces.
DIAGNOSTICS_TOPIC` (`DIAGNOSTICS_QOS`) every `period_s` and, through `refresh()`, whenever
its level or message changed. The status's name is the node's fully qualified name
(`/cell1/planner`); `extra()` may add more statuses to the same array (perception's
per-camera calibration checks), named `<node name>: <what>`.
"""

import threading
from typing import Callable, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from tvf_perception import ros_interfaces
from tvf_perception.node_health import ChangeFilter, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, NodeHealth

DIAGNOSTIC_LEVELS = {LEVEL_OK: DiagnosticStatus.OK, LEVEL_WARN: DiagnosticStatus.WARN,
                     LEVEL_ERROR: DiagnosticStatus.ERROR}


def diagnostic_status(health: NodeHealth, name: str, hardware_id: str) -> DiagnosticStatus:
    """The DiagnosticStatus of a NodeHealth."""
    return DiagnosticStatus(level=DIAGNOSTIC_LEVELS[health.level], name=name,
                            message=health.message, hardware_id=hardware_id,
                            values=[KeyValue(key=key, value=value)
                                    for key, value in health.values])


class NodeHealthPublisher:
    """Publishes `report()` of `node` on /diagnostics (module docstring). Thread-safe:
    `refresh()` may be called from any thread."""

    def __init__(self, node, report: Callable[[], NodeHealth], hardware_id: str,
                 period_s: float = 1.0, topic: str = ros_interfaces.DIAGNOSTICS_TOPIC,
                 extra: Optional[Callable[[str], List[DiagnosticStatus]]] = None):
        if not period_s > 0:
            raise ValueError(f'diagnostics period must be positive, got {period_s}')
        self._node = node
        self._report = report
        self._extra = extra
        self.hardware_id = str(hardware_id)
        self.name = node.get_fully_qualified_name()
        self._lock = threading.Lock()
        self._changes = ChangeFilter()
        self._publisher = node.create_publisher(DiagnosticArray, topic,
                                                ros_interfaces.DIAGNOSTICS_QOS)
        self._timer = node.create_timer(period_s, self.publish)

    @property
    def topic_name(self) -> str:
        return self._publisher.topic_name

    def publish(self) -> NodeHealth:
        """Build the report and publish it now; returns it."""
        with self._lock:
            return self._publish(self._report())

    def refresh(self) -> bool:
        """Publish the report if its level or message changed; whether it did."""
        with self._lock:
            health = self._report()
            if not self._changes.changed(health):
                return False
            self._publish(health)
            return True

    def _publish(self, health: NodeHealth) -> NodeHealth:
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status.append(diagnostic_status(health, self.name, self.hardware_id))
        if self._extra is not None:
            array.status.extend(self._extra(self.name))
        self._publisher.publish(array)
        self._changes.published(health)
        return health
