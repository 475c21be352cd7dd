"""ROS parameters <-> config types, live retuning, and the executables' start-up glue.

:class:`ConfigParameters` declares every leaf of a config's ``to_flat()`` as a ROS parameter
with a ``ParameterDescriptor`` (description; ``read_only`` for settings that need a rebuild;
``FloatingPointRange``/``IntegerRange`` for simple numbers), reads the values back
(``--ros-args --params-file f.yaml`` and ``-p name:=value`` overrides included) into the config
type with ``from_flat`` (so the config's ``validate()`` decides), and registers an
``on_set_parameters`` callback: a proposed change is validated by building the new config; a
``ValueError`` (from the config or from the node's ``apply`` function, e.g.
``NmpcController.update_config``) refuses it with the error text as the reason, and nothing
changes.

Types: ``float`` fields and float lists are declared with ``dynamic_typing`` so that a YAML
integer (``timer_rate_hz: 100``, ``pose: [40, 40, 40, 800, 800, 800]``) loads; the config
converts it to float (and refuses a string with a reason). Lists become ``DOUBLE_ARRAY``;
``int``, ``bool`` and ``str`` fields are statically typed.

Unknown parameters in a parameter file (a typo) are an error at start-up, as with every
config in this package. :func:`run_node` is the executables' ``main``: it spins a
single-threaded executor, exits 0 on SIGINT/SIGTERM and exits 1 with a clear message when
the node refuses its parameters.
"""

import gc
import signal
import socket
import sys
import threading

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from dq_nmpc_ros.ros.node_config import describe

#: Longest time (s) between a SIGINT/SIGTERM and the spin loop noticing it.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Parameters every rclpy node declares itself.
BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


class ParameterError(ValueError):
    """A node's parameters are invalid; the executable exits 1 with this message."""


def _descriptor(name, value, config_type, read_only, ranges):
    descriptor = ParameterDescriptor(name=name, description=describe(name, config_type),
                                     read_only=name in read_only)
    if isinstance(value, bool):
        descriptor.type = ParameterType.PARAMETER_BOOL
    elif isinstance(value, int):
        descriptor.type = ParameterType.PARAMETER_INTEGER
        if name in ranges:
            low, high = ranges[name]
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                     step=0)]
    elif isinstance(value, float):
        descriptor.dynamic_typing = True
        if name in ranges:
            low, high = ranges[name]
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=0.0)]
    elif isinstance(value, str):
        descriptor.type = ParameterType.PARAMETER_STRING
    elif isinstance(value, (list, tuple)):
        descriptor.dynamic_typing = True
    else:
        raise ParameterError(f'parameter {name}: unsupported type {type(value).__name__}')
    return descriptor


def _ros_value(value):
    if isinstance(value, (list, tuple)):
        return [float(v) for v in value]
    return value


def _python_value(value):
    """A parameter value as plain Python (arrays -> lists)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return list(value)


class ConfigParameters:
    """A node's config held as ROS parameters; see the module docstring.

    ``node``: the rclpy node (parameters not yet declared). ``config_type``: a ConfigBase
    type; its defaults are the parameters' defaults. ``read_only``: names fixed for the
    node's lifetime. ``ranges``: ``{name: (low, high)}`` for descriptors. ``apply``: called
    with the new config after a valid change (may raise ValueError to refuse it).
    ``extra_names``: parameters the node declares itself (not part of the config), allowed in
    parameter files.

    Raises :class:`ParameterError` if the initial values (defaults plus overrides) do not
    make a valid config or an override names no parameter.
    """

    def __init__(self, node, config_type, read_only=(), ranges=None, apply=None,
                 extra_names=()):
        self.node = node
        self.config_type = config_type
        self.read_only = set(read_only)
        self.apply = apply
        defaults = config_type().to_flat()
        ranges = ranges or {}
        self.extra_names = set(extra_names)
        unknown = self._unknown_overrides(node, set(defaults) | self.extra_names)
        if unknown:
            raise ParameterError(
                f'{node.get_name()}: unknown parameter(s) {unknown}; known: {sorted(defaults)}')
        for name, value in defaults.items():
            descriptor = _descriptor(name, value, config_type, self.read_only, ranges)
            try:
                node.declare_parameter(name, _ros_value(value), descriptor)
            except Exception as error:  # rclpy raises several types for a bad override
                raise ParameterError(f'{node.get_name()}: parameter {name}: {error}') from error
        self.flat = {name: _python_value(node.get_parameter(name).value) for name in defaults}
        try:
            self.config = config_type.from_flat(self.flat)
        except ValueError as error:
            raise ParameterError(f'{node.get_name()}: invalid parameters: {error}') from error
        node.add_on_set_parameters_callback(self._on_set)

    @staticmethod
    def _unknown_overrides(node, known):
        overrides = getattr(node, '_parameter_overrides', {}) or {}
        return sorted(name for name in overrides
                      if name not in known and name not in BUILTIN_PARAMETERS)

    def _on_set(self, parameters):
        flat = dict(self.flat)
        for parameter in parameters:
            if parameter.name in BUILTIN_PARAMETERS or parameter.name in self.extra_names:
                continue
            if parameter.name not in flat:
                return SetParametersResult(successful=False,
                                           reason=f'unknown parameter {parameter.name}')
            flat[parameter.name] = _python_value(parameter.value)
        try:
            config = self.config_type.from_flat(flat)
            if self.apply is not None:
                self.apply(config)
        except ValueError as error:
            self.node.get_logger().warning(f'parameter change refused: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        self.flat = flat
        self.config = config
        names = ', '.join(p.name for p in parameters)
        self.node.get_logger().info(f'parameters changed: {names}')
        return SetParametersResult(successful=True)


def run_node(make_node, args=None, name='node'):
    """Run ``make_node()`` (a Node factory) until SIGINT/SIGTERM; returns the exit code.

    0 after a clean shutdown; 1 if ROS cannot start (e.g. a malformed parameter file) or the
    node refuses its parameters or configuration (``ValueError``/``FileNotFoundError`` while
    it is built), with the message on stderr and in the ROS log.

    SIGINT and SIGTERM set a stop flag. Python runs signal handlers only between bytecodes of
    the main thread, which sleeps in the executor's wait, so the C-level handler's wakeup fd
    (``signal.set_wakeup_fd``) is read by a waiter thread: it sets the flag and triggers a guard
    condition that wakes the spin loop, a single-threaded executor. The node is then destroyed
    and the context shut down from the main thread, so no callback is cut off mid-way by a
    context shut down under it (rclpy's own handlers can make a subscription's take fail during
    shutdown). The loop has no polling timer: every timer costs the executor a round and can
    delay a subscription (:mod:`dq_nmpc_ros.ros.off_path`). A context shut down from elsewhere
    (``ExternalShutdownException``) also ends the loop cleanly. Before the loop the objects of
    the start-up are frozen (:func:`freeze_start_up_objects`). Call it from the main thread.
    """
    stop = threading.Event()
    wake = []                          # the guard condition, once the node exists
    reader, writer = socket.socketpair()
    writer.setblocking(False)

    def wait_for_signal():
        while reader.recv(64):         # b'' once the writer is closed
            stop.set()
            for guard in list(wake):
                try:
                    guard.trigger()
                except Exception:  # destroyed with its node meanwhile
                    pass

    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in STOP_SIGNALS}
    previous_fd = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
    waiter = threading.Thread(target=wait_for_signal, name=f'{name}-signals', daemon=True)
    waiter.start()
    try:
        return _spin_node(make_node, args, name, stop, wake)
    finally:
        signal.set_wakeup_fd(previous_fd)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        writer.close()
        waiter.join()
        reader.close()


def freeze_start_up_objects():
    """Collect once, then move every object alive to the collector's permanent generation.

    A node is built (rclpy, numpy, CasADi, the compiled solver) before it spins; a full
    collection walks all those objects: 32 ms in the controller, 20 ms in the sim (2-vCPU
    Intel Xeon), which would stall one callback for several control periods. Frozen, they are
    never walked again (0.0 ms). Returns the number of frozen objects.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def _spin_node(make_node, args, name, stop, wake):
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # e.g. an unreadable or malformed --params-file
        print(f'{name}: refusing to start: cannot initialize ROS: {error}', file=sys.stderr,
              flush=True)
        return 1
    node = None
    try:
        try:
            node = make_node()
        except (ValueError, FileNotFoundError) as error:
            message = f'{name}: refusing to start: {error}'
            rclpy.logging.get_logger(name).fatal(message)
            print(message, file=sys.stderr, flush=True)
            return 1
        freeze_start_up_objects()
        # spin_once without a timeout (with one, rclpy creates a timer per wait); the signal
        # waiter wakes it through this guard condition.
        wake.append(node.create_guard_condition(lambda: None))
        if stop.is_set():              # a signal came while the node was being built
            wake[0].trigger()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop.is_set() and rclpy.ok():
                executor.spin_once()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            executor.shutdown(timeout_sec=0.5)
        if stop.is_set():
            node.get_logger().info(f'{name}: shutting down (signal)')
    finally:
        wake.clear()
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
