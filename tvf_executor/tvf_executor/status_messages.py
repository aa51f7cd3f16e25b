"""The executor status on the wire: one diagnostic_msgs/DiagnosticArray per change.

The array's stamp is the stamp of the command the status refers to; its one
DiagnosticStatus (name `status.STATUS_NAME`) carries the message and the key values of
`tvf_executor.status` (state, phase, command_stamp, completion_time, reason).
"""

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from tvf_executor.status import (ExecutorReport, KEY_COMPLETION_TIME, KEY_STATE,
                                 stamp_text_to_ns, STATUS_NAME)
from tvf_perception.node_health_messages import DIAGNOSTIC_LEVELS
from tvf_perception.ros_interfaces import stamp_to_ns


def status_message(status) -> DiagnosticArray:
    """The DiagnosticArray of a `tvf_executor.execution.ExecutorStatus`."""
    array = DiagnosticArray()
    array.header.stamp = Time(sec=status.command_stamp.sec,
                              nanosec=status.command_stamp.nanosec)
    array.status.append(DiagnosticStatus(
        level=DIAGNOSTIC_LEVELS[status.level], name=STATUS_NAME, message=status.message,
        values=[KeyValue(key=key, value=value) for key, value in status.key_values()]))
    return array


def executor_report(message: DiagnosticArray) -> ExecutorReport:
    """The executor status in a DiagnosticArray; ValueError when it is not one."""
    if not message.status:
        raise ValueError('executor status array is empty')
    status = message.status[0]
    values = {item.key: item.value for item in status.values}
    if KEY_STATE not in values:
        raise ValueError(f'executor status {status.message!r} has no state value')
    return ExecutorReport(state=values[KEY_STATE],
                          command_stamp_ns=stamp_to_ns(message.header.stamp),
                          completion_ns=stamp_text_to_ns(values.get(KEY_COMPLETION_TIME, '')),
                          message=status.message)
