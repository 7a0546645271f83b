"""Shared node plumbing: parameters from the core schema, QoS, diagnostics, rejects, deadline
accounting, main()."""

import math
import signal
import struct
import sys
import time
from collections import Counter
from typing import Callable, Dict, List, Optional

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from std_msgs.msg import String

from ..core import params as P
from ..core.disturbances import disturbance_fields
from ..errors import AlmegaFtoError, ParameterError

#: State, commands and estimates: reliable, keep-last, as `ros2 topic echo` subscribes.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE)


#: ``robot_description``: reliable, transient-local, depth 1, as robot_state_publisher offers it.
DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The topic of the URDF (relative: ``/robot_description`` in the root namespace, as
#: robot_state_publisher names it).
DESCRIPTION_TOPIC = 'robot_description'
#: How often a node waiting for ``robot_description`` says so [s].
DESCRIPTION_LOG_PERIOD = 5.0


def qos(sensor_data: bool) -> QoSProfile:
    """Return the state/estimate QoS: reliable depth 100, or sensor-data (best effort)."""
    return qos_profile_sensor_data if sensor_data else STATE_QOS


def _descriptor(spec: P.ParamSpec) -> ParameterDescriptor:
    desc = ParameterDescriptor(name=spec.name, description=spec.description,
                               read_only=spec.read_only, dynamic_typing=spec.per_joint)
    if spec.choices:
        desc.additional_constraints = f'one of {list(spec.choices)}'
    elif spec.per_joint:
        desc.additional_constraints = 'a number (every joint) or one number per joint'
    lo = -math.inf if spec.minimum is None else spec.minimum
    hi = math.inf if spec.maximum is None else spec.maximum
    if not spec.per_joint and (spec.minimum is not None or spec.maximum is not None):
        if isinstance(spec.default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=0.0)]
        elif isinstance(spec.default, int) and not isinstance(spec.default, bool):
            desc.integer_range = [IntegerRange(
                from_value=int(lo) if math.isfinite(lo) else -2 ** 62,
                to_value=int(hi) if math.isfinite(hi) else 2 ** 62, step=1)]
    return desc


def _declare(node: Node, name: str, default, desc: ParameterDescriptor, expected: str):
    """Declare one parameter; turn rclpy's type/range errors into ParameterError."""
    try:
        return node.declare_parameter(name, default, desc).value
    except (InvalidParameterTypeException, InvalidParameterValueException,
            ParameterException) as exc:
        override = node._parameter_overrides.get(name)  # the offending file/CLI value
        value = override.value if override is not None else default
        raise ParameterError(f'{node.get_name()}.{name}', value,
                             f'{expected} ({type(exc).__name__})') from None


def declare_plain(node: Node, name: str, default, description: str, expected: str,
                  string_array: bool = False, integer_range: Optional[tuple] = None,
                  float_range: Optional[tuple] = None):
    """Declare one read-only parameter outside the core schema (the recorder's, the live
    view's); turn rclpy's type/range errors into ParameterError.

    A string array is declared by type (an empty default list would be typed as a byte array
    by rclpy, and a string-array override then refused); unset, it reads as ``default``.
    """
    descriptor = ParameterDescriptor(name=name, description=description, read_only=True)
    if integer_range is not None:
        descriptor.integer_range = [IntegerRange(from_value=integer_range[0],
                                                 to_value=integer_range[1], step=1)]
    if float_range is not None:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float_range[0], to_value=float_range[1], step=0.0)]
    if not string_array:
        return _declare(node, name, default, descriptor, expected)
    try:
        value = node.declare_parameter(name, Parameter.Type.STRING_ARRAY, descriptor).value
    except (InvalidParameterTypeException, InvalidParameterValueException,
            ParameterException) as exc:
        override = node._parameter_overrides.get(name)
        value = override.value if override is not None else default
        raise ParameterError(f'{node.get_name()}.{name}', value,
                             f'{expected} ({type(exc).__name__})') from None
    return list(value) if value is not None else list(default)


#: The scenario a node started without parameters runs, over the packaged system file: the
#: same configuration as ``bringup --scenario default`` (a trajectory inside the joint ranges).
NODE_SCENARIO = 'default'
#: Parameters that name the arm: given any of them, a node runs over the any-arm scenario.
ARM_PARAMETERS = ('robot_description', 'urdf_path', 'joint_names')


def packaged_defaults(node: Node, key: str) -> dict:
    """Return the parameter defaults of a node: the packaged configuration.

    A node started alone (``ros2 run almega_fto_ros almega_sim``, no arguments) runs what
    ``bringup --scenario default`` runs: the system file ``config/almega_fto.yaml`` and the
    :data:`NODE_SCENARIO` scenario over the schema defaults. Two values differ, as in bringup:
    in real time the simulator runs at :data:`~almega_fto_ros.core.params.REALTIME_RATE`
    (what three rclpy processes sustain on two cores), and the observer takes its rate from the
    stamps. Every value a params file or ``-p`` gives wins over these.

    :data:`NODE_SCENARIO` is an Almega scenario (per-joint lists for its three joints). A node
    whose parameters name the arm (any of :data:`ARM_PARAMETERS`: another robot's URDF or
    joints) runs over :data:`~almega_fto_ros.core.scenario.ANY_ARM` instead, the system file's
    defaults that fit any number of joints.
    """
    from ..core.scenario import ANY_ARM, SYSTEM_FILE, scenario_path
    from ..resources import config_path
    own = node._parameter_overrides
    named = any(own.get(name) is not None and own[name].value not in ('', [''], [])
                for name in ARM_PARAMETERS)
    scenario = ANY_ARM if named else NODE_SCENARIO
    values = P.node_params([config_path(SYSTEM_FILE), scenario_path(scenario)], key)
    if key == P.OBSERVER:
        values.pop('rate_hz', None)
    mode = node._parameter_overrides.get('mode')
    if key == P.SIM and (mode is None or mode.value == 'realtime'):
        values['rate_hz'] = P.REALTIME_RATE
    return values


def declare_schema(node: Node, key: str, extra: Optional[List[P.ParamSpec]] = None) -> dict:
    """Declare every parameter of ``key``'s schema (plus ``extra``), with the packaged
    defaults (:func:`packaged_defaults`), and return the validated, completed values
    (``{dotted_name: value}``).

    Raises:
        ParameterError: On a value of the wrong type, range or choice.
    """
    values = {}
    packaged = packaged_defaults(node, key)
    for spec in P.SCHEMA[key] + list(extra or []):
        expected = (spec.description if not spec.choices
                    else f'one of {list(spec.choices)}')
        default = packaged.get(spec.name, spec.default)
        values[spec.name] = _declare(node, spec.name, default, _descriptor(spec),
                                     f'{expected}; default {default!r}')
    if key == P.SIM:
        for label in [d for d in values['disturbances'] if d]:
            prefix = f'disturbance.{label}'
            kind = _declare(node, f'{prefix}.type', packaged.get(f'{prefix}.type', ''),
                            ParameterDescriptor(
                description=f'Type of disturbance {label}', read_only=True), 'a string')
            values[f'{prefix}.type'] = kind
            try:
                fields = disturbance_fields(kind)
            except ParameterError:
                raise ParameterError(f'{node.get_name()}.{prefix}.type', kind,
                                     'a disturbance type: sin, constant, step, pulse, '
                                     'tool_force or payload') from None
            for field, default in fields.items():
                values[f'{prefix}.{field}'] = _declare(
                    node, f'{prefix}.{field}', packaged.get(f'{prefix}.{field}', default),
                    ParameterDescriptor(description=f'{kind} disturbance field {field}',
                                        read_only=True, dynamic_typing=True),
                    'a number or list of numbers')
    schema = {s.name for s in P.SCHEMA[key]}
    values.update(P.with_defaults(key, {k: v for k, v in values.items()
                                        if k in schema or k.startswith('disturbance.')}))
    return values


def model_source(node: Node, values: dict, key: str = '') -> dict:
    """Return ``values`` with the robot model's source settled, and log where it comes from.

    ``robot_description`` (URDF text), then ``urdf_path``, then ``model`` when one of them is
    set (``model`` counts as set when the node was given it, by a params file or ``-p``).
    With none of them the URDF comes from the ``robot_description`` topic (std_msgs/String,
    transient-local, as robot_state_publisher publishes it, so a node started later still gets
    it): the node waits for it, saying so every :data:`DESCRIPTION_LOG_PERIOD` seconds, and
    ends cleanly on SIGINT/SIGTERM while it waits. With the node's schema ``key`` a URDF
    from the topic that is not the packaged model's gets the any-arm defaults
    (:func:`.arm.fit_to_arm`).
    """
    log = node.get_logger()
    if values['robot_description']:
        log.info(f"model from the robot_description parameter "
                 f"({len(values['robot_description'])} characters)")
        return values
    if values['urdf_path']:
        log.info(f"model from urdf_path {values['urdf_path']}")
        return values
    if 'model' in node._parameter_overrides:
        log.info(f"model: the packaged {values['model']}")
        return values
    topic = node.resolve_topic_name(DESCRIPTION_TOPIC)
    box: List[str] = []
    sub = node.create_subscription(String, DESCRIPTION_TOPIC, lambda m: box.append(m.data),
                                   DESCRIPTION_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    t0 = time.monotonic()
    next_log = t0
    try:
        while not box:
            if STOP.signum:
                raise KeyboardInterrupt
            if time.monotonic() >= next_log:
                log.info(f'waiting for the URDF on {topic} (std_msgs/String, transient-local, '
                         'as robot_state_publisher publishes it); or set robot_description, '
                         f'urdf_path or model ({time.monotonic() - t0:.0f} s so far)')
                next_log += DESCRIPTION_LOG_PERIOD
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    finally:
        executor.remove_node(node)
        node.destroy_subscription(sub)
    log.info(f'model from the {topic} topic ({len(box[0])} characters, after '
             f'{time.monotonic() - t0:.2f} s)')
    values = dict(values, robot_description=box[0])
    if not key:
        return values
    from .arm import fit_to_arm
    return fit_to_arm(node, key, values, packaged_defaults(node, key))


class Rejects:
    """Counts rejected inputs by reason and logs each reason at most once per second."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.counts: Counter = Counter()

    def __call__(self, what: str, reason: str, key: str = '') -> None:
        """Count (under ``key``, by default the reason) and log one rejected input."""
        self.counts[f'{what}: {key or reason}'] += 1
        self._node.get_logger().error(f'rejected {what}: {reason} '
                                      f'({sum(self.counts.values())} rejected so far)',
                                      throttle_duration_sec=1.0)

    @property
    def total(self) -> int:
        """Return the number of rejected inputs."""
        return sum(self.counts.values())


def diagnostics_message(node: Node, level: int, message: str,
                        values: Dict[str, object]) -> DiagnosticArray:
    """Build a DiagnosticArray with one status named after the node."""
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    status = DiagnosticStatus(level=bytes([level]), name=node.get_fully_qualified_name(),
                              message=message, hardware_id='almega_fto_ros')
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr.status = [status]
    return arr


class TickMonitor:
    """Deadline accounting of a periodic wall-clock loop (the real-time simulator's timer).

    Tick k's nominal start is the previous tick's nominal start plus one period. A tick that
    starts more than one period after its nominal start is an *overrun*: at least one period
    passed without a step (rcl's timer skips the periods it missed, so the simulation time
    stays exact and the wall-clock rate drops). After an overrun the nominal time is re-anchored
    on the late start, so one stall counts once, not for every later tick.

    Args:
        period: The loop period [s].
        clock: Monotonic clock [s] (injectable for tests).
    """

    period: float
    ticks: int
    overruns: int
    missed_periods: int
    max_lateness: float

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period = float(period)
        self._clock = clock
        self._nominal: Optional[float] = None
        self.first: Optional[float] = None
        self.ticks = 0
        self.overruns = 0
        self.missed_periods = 0
        self.max_lateness = 0.0

    def tick(self) -> bool:
        """Record the start of one tick; return whether it was an overrun."""
        now = self._clock()
        self.ticks += 1
        if self._nominal is None:
            self._nominal = self.first = now
            return False
        self._nominal += self.period
        late = now - self._nominal
        self.max_lateness = max(self.max_lateness, late)
        if late > self.period:
            self.overruns += 1
            self.missed_periods += int(late // self.period)
            self._nominal = now
            return True
        return False

    @property
    def overrun_rate(self) -> float:
        """Return the fraction of ticks (after the first) that were overruns."""
        return self.overruns / (self.ticks - 1) if self.ticks > 1 else 0.0

    def wall_rate(self) -> float:
        """Return the ticks per second of wall-clock time since the first tick [Hz]."""
        if self.first is None or self.ticks < 2:
            return 0.0
        elapsed = self._clock() - self.first
        return (self.ticks - 1) / elapsed if elapsed > 0 else 0.0


OK, WARN, ERROR, STALE = (DiagnosticStatus.OK[0], DiagnosticStatus.WARN[0],
                          DiagnosticStatus.ERROR[0], DiagnosticStatus.STALE[0])


def steady_timer(node: Node, period: float, callback: Callable[[], None]):
    """Create a timer on the steady (wall) clock, whatever ``use_sim_time`` says.

    With ``use_sim_time`` a node's own clock follows ``/clock``, which stands still until the
    simulator publishes; the start handshake, the real-time step, the diagnostics and the
    recorder's discovery must run on wall-clock time or the system would never start.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def reject_runtime_change(params, read_only: set) -> Optional[SetParametersResult]:
    """Return a failed result if a structural parameter is being changed, else None."""
    for p in params:
        if p.name in read_only:
            return SetParametersResult(successful=False,
                                       reason=f'{p.name} is structural (read-only)')
    return None


class _StopRequest:
    """SIGINT/SIGTERM handler that only records the signal; the spin loop checks it.

    rclpy's own handler raises KeyboardInterrupt wherever the main thread is, so a callback
    could be cut half-way (a state published but not counted, its ground truth never sent).
    With this flag the executor finishes the callback it is in and the loop ends between
    callbacks, so the final counters are exact.
    """

    signum: int = 0

    def __call__(self, signum: int, frame) -> None:
        self.signum = signum


#: The process's stop request (one node per process).
STOP = _StopRequest()


#: Longest wait of one executor pass: the stop latency after SIGINT/SIGTERM [s].
SPIN_PERIOD = 0.1
#: While a :class:`FastLane` stream flows, the executor serves the node's other entities
#: (timers, services, other subscriptions) at least this often [s].
FAST_SLICE = 0.01


class FastLane:
    """The per-sample entities of a node (its inputs, its step timer), served without the
    executor by a :class:`Spinner`.

    rclpy's ``SingleThreadedExecutor`` rebuilds its wait set from every entity of the node
    (subscriptions, timers, six parameter services, the reset service, the QoS event handlers
    of every publisher) on each pass: at 1 kHz that bookkeeping costs more than the message
    itself (README, "Rates and CPU"). Every subscription whose messages come with each sample
    belongs in the lane (one left to the executor would wait up to :data:`FAST_SLICE`).

    Args:
        subscriptions: The subscriptions to take directly.
        timers: The timers to fire directly (the simulator's step).
    """

    def __init__(self, subscriptions: list, timers: list = ()) -> None:
        self.subscriptions = list(subscriptions)
        self.timers = list(timers)

    def add(self, sub) -> None:
        """Take ``sub`` in the lane from now on."""
        self.subscriptions.append(sub)

    def remove(self, sub) -> None:
        """Leave ``sub`` (before destroying it)."""
        self.subscriptions.remove(sub)


class Spinner:
    """Spins nodes: their :class:`FastLane` entities from a wait set of their own, everything
    else through the executor.

    One pass waits (up to :data:`FAST_SLICE`) on the lanes' subscriptions and timers only,
    fires the ready timers and takes the waiting messages straight into their callbacks; the
    executor serves the nodes' other entities (timers, services, other subscriptions) every
    :data:`FAST_SLICE` while the lanes are busy, and blocks on everything (``timeout``) when
    they are idle. Messages keep their order per topic (one queue, taken by one thread).
    Without lanes a pass is ``executor.spin_once(timeout)``.

    Args:
        executor: The executor the nodes were added to.
        nodes: The nodes (a node's lane is its ``fast_lane`` attribute, if any).
    """

    def __init__(self, executor, nodes: list) -> None:
        self.executor = executor
        self.lanes = [n.fast_lane for n in nodes if getattr(n, 'fast_lane', None)]
        self._context = nodes[0].context.handle if nodes else None
        self._wait_set = None
        self._size = (0, 0)
        self._served = time.monotonic()

    def _wait(self, timeout: float, subs: list, timers: list) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation
        size = (len(subs), len(timers))
        if self._wait_set is None or size != self._size:
            self._wait_set = rclpy_implementation.WaitSet(size[0], 0, size[1], 0, 0, 0,
                                                          self._context)
            self._size = size
        ws = self._wait_set
        ws.clear_entities()
        for sub in subs:
            ws.add_subscription(sub.handle)
        for timer in timers:
            ws.add_timer(timer.handle)
        ws.wait(int(timeout * 1e9))

    @staticmethod
    def _drain(subs: list, timers: list, limit: int = 100) -> int:
        done = 0
        for timer in timers:
            with timer.handle:
                if not timer.handle.is_timer_ready():
                    continue
                timer.handle.call_timer()
            timer.callback()
            done += 1
        for sub in subs:
            while done < limit:
                with sub.handle:
                    info = sub.handle.take_message(sub.msg_type, sub.raw)
                if info is None:
                    break
                if sub._callback_type is sub.CallbackType.MessageOnly:
                    sub.callback(info[0])
                else:                        # a callback of (message, message info)
                    sub.callback(*info)
                done += 1
        return done

    def spin_once(self, timeout: float = 0.1) -> None:
        """One pass (see the class docstring); ``timeout`` [s] bounds an idle wait."""
        if not self.lanes:
            self.executor.spin_once(timeout_sec=timeout)
            return
        subs = [s for lane in self.lanes for s in lane.subscriptions]
        timers = [t for lane in self.lanes for t in lane.timers]
        if not subs and not timers:  # an empty lane (the live view while nobody watches)
            self.executor.spin_once(timeout_sec=timeout)
            return
        self._wait(min(timeout, FAST_SLICE), subs, timers)
        if not self._drain(subs, timers):  # nothing flows: block on the whole node
            self.executor.spin_once(timeout_sec=timeout)
            self._served = time.monotonic()
        elif time.monotonic() - self._served >= FAST_SLICE:
            self.executor.spin_once(timeout_sec=0.0)
            self._served = time.monotonic()


class RawStamped:
    """Pre-serialized message whose last ``n`` float64 values and header stamp change.

    Publishing CDR bytes skips rclpy's conversion of the Python message (its fields one by
    one) and the serialization: the bytes of a template message are copied and the stamp
    (bytes 4-12, after the encapsulation header, for a message that begins with a
    std_msgs/Header) and blocks of ``n`` consecutive doubles are written in place. Where each
    block is is found by serializing the template with marker values; the last block must end
    the message. For JointState (names fixed; position, velocity, effort), Float64MultiArray
    (layout fixed, the data; no stamp) and WrenchStamped (the six wrench components).

    Args:
        make: Returns the message with the fixed fields set and ``blocks`` lists of values.
        n: The number of float64 values of each block.
        stamped: Whether the message begins with a header.
        blocks: How many blocks of ``n`` values.
    """

    def __init__(self, make: Callable[..., object], n: int, stamped: bool = True,
                 blocks: int = 1) -> None:
        from rclpy.serialization import serialize_message
        self._values = struct.Struct(f'<{n}d')
        markers = [[(b * n + k + 1) * 1.2345678901234567e-300 for k in range(n)]
                   for b in range(blocks)]
        self._buf = bytearray(serialize_message(make(*markers)))
        if self._buf[:2] != b'\x00\x01':
            raise RuntimeError('expected little-endian plain CDR')  # every x86/ARM host
        self._at = [bytes(self._buf).find(self._values.pack(*m)) for m in markers]
        if min(self._at) < 0:
            raise RuntimeError('the values are not consecutive doubles of the message')
        # rclpy's serialize_message returns its buffer with trailing bytes past the message
        # (uninitialized); the last block ends the message of every type used here
        del self._buf[max(self._at) + 8 * n:]
        self._stamped = stamped

    def __call__(self, *values, ns: int = 0) -> bytes:
        """Return the bytes with the blocks ``values`` (lists of n floats) and the stamp
        ``ns`` [ns]."""
        buf = self._buf
        if self._stamped:
            _STAMP.pack_into(buf, 4, *divmod(ns, 1_000_000_000))
        for at, block in zip(self._at, values):
            self._values.pack_into(buf, at, *block)
        return bytes(buf)


_STAMP = struct.Struct('<iI')


def quiet_events():
    """Return publisher event callbacks without rclpy's default QoS-event handlers (each is
    one more entity in every executor pass); for the per-state outputs, whose QoS is reliable
    and volatile, which every subscriber can match."""
    from rclpy.event_handler import PublisherEventCallbacks
    return PublisherEventCallbacks(use_default_callbacks=False)


def run_node(factory: Callable[[], Node], args=None) -> int:
    """Jazzy-style main: init, build the node, spin until SIGINT/SIGTERM, clean up.

    The signals end the spin between callbacks (see :class:`_StopRequest`); the node's
    ``close()`` (if any) then runs while the context is still valid (its last log line reaches
    ``/rosout``), then the node is destroyed. A configuration error (bad parameter, unloadable
    URDF, a params file rcl cannot parse) is printed in one line and gives exit status 2.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as exc:  # e.g. a params file rcl cannot parse
        print(f'[ERROR] cannot initialise ROS (bad --ros-args?): {exc}', file=sys.stderr,
              flush=True)
        return 2
    stop = STOP
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    node = None
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = Spinner(executor, [node])
        while not stop.signum and rclpy.ok():
            spinner.spin_once(SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except AlmegaFtoError as exc:
        print(f'[ERROR] {exc}', file=sys.stderr, flush=True)
        code = 2
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
