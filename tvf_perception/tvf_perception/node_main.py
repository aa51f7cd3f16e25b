"""What every TVF node shares: one `main()` and parameters declared from a config dataclass.

    def main(args=None):
        run_node(PlannerNode, args)

`run_node` initialises rclpy, builds the node, spins it until Ctrl-C or an external
shutdown, then destroys it and shuts rclpy down. A ValueError or FileNotFoundError while the
node is built (a bad parameter, a missing file) is logged as one FATAL line naming the node,
and the process exits with status 1, so a launch file or `ros2 run` shows the reason
instead of a traceback.

`declare_dataclass_parameters(node, defaults)` declares one parameter per field of a config
dataclass instance, with the field's value as the default, and returns the dataclass built
from the values the node was started with (the dataclass validates them). `defaults` may also
be the dataclass itself: its fields' defaults (default_factory included) are then the
parameters' defaults, and the dataclass is only built, and so checked, with the values the
node was given (for one whose defaults alone are not valid, such as a required file name).
"""

from dataclasses import fields, is_dataclass, MISSING, replace
from typing import Any, Callable, Optional, Type, TypeVar, Union

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import get_logger

ConfigT = TypeVar('ConfigT')

# Errors that mean "this node cannot start as configured": one FATAL line, exit status 1.
STARTUP_ERRORS = (ValueError, FileNotFoundError)


def _field_default(defaults, field):
    """The default of `field` of the dataclass instance or class `defaults`."""
    if not isinstance(defaults, type):
        return getattr(defaults, field.name)
    if field.default is not MISSING:
        return field.default
    if field.default_factory is not MISSING:
        return field.default_factory()
    raise TypeError(f'{defaults.__name__}.{field.name} has no default: a parameter needs one')


def declare_dataclass_parameters(node, defaults: Union[ConfigT, Type[ConfigT]],
                                 read_only: bool = True, prefix: str = '',
                                 dynamic_typing: bool = False) -> ConfigT:
    """Declare `prefix + field` for every field of the dataclass instance or class `defaults`
    (module docstring); the result is the dataclass with the values the node was given.
    With `dynamic_typing` a parameter takes a value of any type, passed on as given (the
    dataclass checks it); otherwise a double's value comes as a float."""
    if not is_dataclass(defaults):
        raise TypeError(f'defaults must be a dataclass, got {type(defaults).__name__}')
    values = {}
    for field in fields(defaults):
        default = _field_default(defaults, field)
        # One descriptor per parameter: rclpy keeps the object and writes the type into it.
        descriptor = ParameterDescriptor(read_only=read_only, dynamic_typing=dynamic_typing)
        value = node.declare_parameter(prefix + field.name, default, descriptor).value
        values[field.name] = type(default)(value) \
            if isinstance(default, float) and not dynamic_typing else value
    return defaults(**values) if isinstance(defaults, type) else replace(defaults, **values)


def refuse_bad_parameter_changes(node, problem: Callable[[str, Any], str]) -> None:
    """Make `node` refuse a parameter change, all of it, when `problem(name, value)` of a
    parameter in it gives a reason (a non-empty string; the reason the caller sees)."""
    def check(parameters) -> SetParametersResult:
        for parameter in parameters:
            reason = problem(parameter.name, parameter.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)
    node.add_on_set_parameters_callback(check)


def run_node(make_node: Callable[..., Any], args: Optional[list] = None,
             name: Optional[str] = None) -> None:
    """The `main()` of a node (module docstring). `name` is the logger of the FATAL line
    (default: the node class's name)."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        # A SIGINT between the node's start and the spin has rclpy's handler shut the
        # context down before spin makes its executor: a stop, not a failure.
        try:
            if rclpy.ok():
                rclpy.spin(node)
        except Exception:
            if rclpy.ok():
                raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except STARTUP_ERRORS as error:
        get_logger(name or getattr(make_node, '__name__', 'node')).fatal(str(error))
        raise SystemExit(1)
    finally:
        if node is not None:
            node.destroy_node()
        try:
            rclpy.try_shutdown()
        except _rclpy.RCLError:
            pass  # rclpy's SIGINT handler shut the context down at the same moment
