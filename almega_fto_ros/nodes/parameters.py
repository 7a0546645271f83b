"""A node's parameters: declared from the core schema with the packaged defaults, validated
(rclpy's type and range errors as :class:`~almega_fto_ros.errors.ParameterError`), what a
params file or ``-p`` gave known (:func:`given_value`), run-time changes all or nothing
(:class:`RuntimeParameters`), and the robot model's source settled.

Only rclpy's public API is used (``test_structure.py`` checks it).
"""

import array
import math
import time
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Tuple

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

from ..core import node_params as N
from ..core import params as P
from ..core.sim.disturbances import disturbance_fields
from ..errors import ParameterError
from .executor import SPIN_PERIOD, STOP
from .given import given_value
from .qos import DESCRIPTION_QOS, DESCRIPTION_TOPIC

#: How often a node waiting for ``robot_description`` says so [s].
DESCRIPTION_LOG_PERIOD = 5.0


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


def _declare(node: Node, name: str, default, desc: ParameterDescriptor, expected: str,
             by_type: Optional[Parameter.Type] = None):
    """Declare one parameter (with ``default``, or by type ``by_type``: None when not given);
    turn rclpy's type/range errors into ParameterError with the given value.

    An empty list (``-p name:=[]``, ``name: []`` in a file, or an empty default) has no type
    in ROS and is declared unset: returned as ``[]`` for a list-valued parameter.
    """
    given = given_value(node, name)
    try:
        value = node.declare_parameter(name, default if by_type is None else by_type,
                                       desc).value
    except (InvalidParameterTypeException, InvalidParameterValueException,
            ParameterException) as exc:
        raise ParameterError(f'{node.get_name()}.{name}', default if given is None else given,
                             f'{expected} ({type(exc).__name__})') from None
    if value is None and by_type is None and isinstance(default, (list, tuple)):
        return []
    return value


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
    value = _declare(node, name, default, descriptor, expected,
                     by_type=Parameter.Type.STRING_ARRAY)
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
    named = any(given_value(node, name) not in (None, '', [''], [])
                for name in ARM_PARAMETERS)
    scenario = ANY_ARM if named else NODE_SCENARIO
    values = P.node_params([config_path(SYSTEM_FILE), scenario_path(scenario)], key)
    if key == P.OBSERVER:
        values.pop('rate_hz', None)
    if key == P.SIM and given_value(node, 'mode') in (None, 'realtime'):
        values['rate_hz'] = P.REALTIME_RATE
    return values


def declare_schema(node: Node, key: str) -> dict:
    """Declare every parameter of the node ``key``
    (:func:`~almega_fto_ros.core.node_params.node_schema`: its schema section, then its node-only
    parameters), with the packaged defaults (:func:`packaged_defaults`), and return the
    validated, completed values (``{dotted_name: value}``): the schema's by
    :func:`~almega_fto_ros.core.params.with_defaults`, the node-only ones by
    :func:`~almega_fto_ros.core.node_params.check_node_only` (rclpy checks types and ranges, not
    the choices of a string).

    Raises:
        ParameterError: On a value of the wrong type, range or choice.
    """
    values = {}
    packaged = packaged_defaults(node, key)
    for spec in N.node_schema(key):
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
            except ParameterError as exc:
                raise ParameterError(f'{node.get_name()}.{prefix}.type', kind,
                                     f'a disturbance type, {exc.expected}') from None
            for field, default in fields.items():
                values[f'{prefix}.{field}'] = _declare(
                    node, f'{prefix}.{field}', packaged.get(f'{prefix}.{field}', default),
                    ParameterDescriptor(description=f'{kind} disturbance field {field}',
                                        read_only=True, dynamic_typing=True),
                    'a number or list of numbers')
    schema = {s.name for s in P.SCHEMA[key]}
    values.update(P.with_defaults(key, {k: v for k, v in values.items()
                                        if k in schema or k.startswith('disturbance.')}))
    values.update(N.check_node_only(key, values))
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
    if given_value(node, 'model') is not None:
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


#: How a group of parameters changes at run time: given the values the node would run with
#: (its current ones with the request's) and the names the request changes, validate and
#: return the step that applies them (None: the node reads the values themselves), changing
#: nothing meanwhile; raise ParameterError to refuse the request.
Prepare = Callable[[Mapping[str, Any], frozenset], Optional[Callable[[], None]]]


def check_runtime_change(params, key: str, changeable: Iterable[str]) -> Dict[str, Any]:
    """Return the values of a run-time request for the node ``key`` checked one by one
    (``{name: value}``, as :func:`~almega_fto_ros.core.params.check_value` returns them), for
    the parameters of its schema (:func:`~almega_fto_ros.core.node_params.node_schema`; an array
    from the wire, ``array.array``, as a list); others
    (rclpy's ``use_sim_time``, QoS overrides) are left to rclpy.

    Raises:
        ParameterError: On a structural (read-only) parameter, one that is not in
            ``changeable`` (it defines the run: the node must be restarted), or a value of the
            wrong type, range, length or choice; named ``<node>.<parameter>``.
    """
    specs = {s.name: s for s in N.node_schema(key)}
    changeable = set(changeable)
    values = {}
    for p in params:
        spec = specs.get(p.name)
        if spec is None:
            continue
        value = list(p.value) if isinstance(p.value, (array.array, tuple)) else p.value
        if spec.read_only:
            raise ParameterError(f'{key}.{p.name}', value, 'unchanged: it is structural '
                                 f'(read-only; restart {key} to change it)')
        if p.name not in changeable:
            raise ParameterError(f'{key}.{p.name}', value, 'unchanged at run time: it '
                                 f'defines the run (restart {key} to change it)')
        values[p.name] = P.check_value(spec, value, prefix=f'{key}.')
    return values


#: The payload's parameters (a rule of ``fto_observer`` and ``effort_controller``).
PAYLOAD_NAMES = tuple(spec.name for spec in P.PAYLOAD_PARAMS)


def prepare_payload(key: str, apply: Callable[[Any], None]) -> Prepare:
    """Return the :data:`Prepare` rule of ``payload.*`` for the node ``key``: the payload of
    the values the node would run with, validated as a body (``Payload.from_values``: mass
    >= 0, inertia physically consistent; named ``<node>.payload.<field>``), then given to
    ``apply`` (it takes effect from the next state). ``payload.mass`` and ``payload.com``
    set in one ``SetParametersAtomically`` apply together; one ``ros2 param set`` each
    applies one at a time."""
    from ..core.scenario import payload_of

    def prepare(values, changed):
        try:
            payload = payload_of(values)
        except ParameterError as exc:
            raise ParameterError(f'{key}.{exc.name}', exc.value, exc.expected) from None
        return lambda: apply(payload)
    return prepare


class RuntimeParameters:
    """A node's run-time parameter changes, all or nothing: validated entirely, then applied.

    rclpy calls :meth:`validate` (an on-set-parameters callback) with the parameters of a
    request (a ``SetParametersAtomically`` call, or each parameter of a ``SetParameters``
    call alone, as ``ros2 param set`` and ``ros2 param load`` send them): every value is
    checked (:func:`check_runtime_change`), then every rule whose parameters the request
    changes validates the values the node would run with (:data:`Prepare`) and returns its
    apply step, all before anything changes. A refused request gets the
    :class:`~almega_fto_ros.errors.ParameterError` message as its reason (the parameter, the
    value and what was expected) and changes nothing. Once rclpy has stored the new values it
    calls :meth:`apply` (a post-set-parameters callback): the steps run and ``values`` (the
    node's parameter dict) takes the new values, so what ``ros2 param get`` reports is what
    the node computes with.

    A parameter of the node's schema without a rule is refused at run time (it defines the
    run); ``fixed`` refuses others (e.g. rclpy's ``use_sim_time``) with a reason.

    Args:
        node: The node; the two callbacks are registered on it.
        key: The node's schema (``P.OBSERVER``, ...), or None for a node outside it.
        values: The node's parameter values (``{name: value}``), updated in place.
        fixed: ``{name: expectation}`` of parameters outside the schema refused at run time.
    """

    def __init__(self, node: Node, key: Optional[str], values: Dict[str, Any],
                 fixed: Optional[Mapping[str, str]] = None) -> None:
        self.node = node
        self.key = key
        self.values = values
        self.fixed = dict(fixed or {})
        self.rules: List[Tuple[frozenset, Prepare]] = []
        self.pending: Optional[tuple] = None
        node.add_on_set_parameters_callback(self.validate)
        node.add_post_set_parameters_callback(self.apply)

    def rule(self, names: Iterable[str], prepare: Prepare) -> None:
        """Let the parameters ``names`` change at run time, validated and applied by
        ``prepare`` (:data:`Prepare`; ``lambda values, changed: None`` for values the node
        reads from ``values`` when it uses them)."""
        self.rules.append((frozenset(names), prepare))

    @property
    def changeable(self) -> frozenset:
        """The parameters that change at run time."""
        return frozenset().union(*(names for names, _ in self.rules))

    def check(self, params) -> Tuple[Dict[str, Any], List[Callable[[], None]]]:
        """Return the checked values of a request and the steps that apply them; nothing
        changes.

        Raises:
            ParameterError: If any parameter of the request is refused (see the class).
        """
        for p in params:
            if p.name in self.fixed:
                where = f'{self.node.get_name()}.{p.name}'
                raise ParameterError(where, p.value, self.fixed[p.name])
        changes = (check_runtime_change(params, self.key, self.changeable)
                   if self.key is not None else {})
        view = dict(self.values, **changes)
        changed = frozenset(changes)
        steps = [prepare(view, changed) for names, prepare in self.rules if names & changed]
        return changes, [step for step in steps if step is not None]

    def validate(self, params) -> SetParametersResult:
        """rclpy's on-set callback: check the whole request (:meth:`check`); keep what it
        applies for :meth:`apply`."""
        try:
            changes, steps = self.check(params)
        except ParameterError as exc:
            self.pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        self.pending = (params, changes, steps)
        return SetParametersResult(successful=True)

    def apply(self, params) -> None:
        """rclpy's post-set callback: apply what :meth:`validate` accepted for ``params``."""
        pending, self.pending = self.pending, None
        if pending is None or pending[0] is not params:
            # rclpy stores a request only after every on-set callback accepted it, and calls
            # this with the same list: not reached
            self.node.get_logger().error('parameters stored without validation: '
                                         f'{[p.name for p in params]}')
            return
        _, changes, steps = pending
        for step in steps:
            step()
        self.values.update(changes)
        if changes:
            self.node.get_logger().info('parameters changed: ' + ', '.join(
                f'{name}={value}' for name, value in changes.items()))
