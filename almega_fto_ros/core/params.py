"""Parameter schema of the system, shared by the ROS nodes and the offline ``simulate`` tool.

One table declares every parameter once: name, default, description, constraints and whether
it is structural (read-only at run time). The nodes declare their ROS parameters from it
(:func:`~almega_fto_ros.core.node_params.node_schema`: their :data:`SCHEMA` section, then the
parameters only a node has, :mod:`~almega_fto_ros.core.node_params`: topics, QoS, timeouts,
the lockstep handshake); the offline tools read the same ROS ``--params-file`` YAML files and
fill in the same :data:`SCHEMA` defaults, so a lockstep ROS run and a ``simulate`` run of the
same files are configured identically.

Files are in the ROS 2 params format::

    /**:                      # every node
      ros__parameters:
        model: almega16_3axis
    almega_sim:
      ros__parameters:
        rate_hz: 1000.0
        disturbance:
          paper_sin: {type: sin, amplitude: [1.0, 1.0, 1.0]}

Nested mappings flatten to dotted names (``disturbance.paper_sin.type``), as rclpy does; later
files and later sections override earlier ones.
"""

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Union

import yaml

from ..errors import ParameterError, ScenarioError
from .contact_params import CONTACT_POINT_PARAMS, LOCALIZATION_PARAMS

SIM, CONTROLLER, OBSERVER = 'almega_sim', 'effort_controller', 'fto_observer'
#: Default real-time rate of the simulator [Hz] (bringup, and a node started alone): what three
#: rclpy processes sustain on two cores with margin (docs/ROS.md, "Rates and CPU"); lockstep runs
#: at the params file's rate (1 kHz).
REALTIME_RATE = 250.0
#: The live view's WebSocket defaults (``live`` node, ``bringup --live``): Foxglove's port, and
#: the loopback address only (the protocol has no authentication).
LIVE_PORT = 8765
LIVE_HOST = '127.0.0.1'
NODES = (SIM, CONTROLLER, OBSERVER)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter.

    Attributes:
        name: Dotted parameter name.
        default: Default value; its Python type is the parameter's type.
        description: What it is, with units.
        read_only: Structural: cannot change at run time.
        choices: Allowed values (strings), if restricted.
        minimum: Inclusive lower bound for numbers.
        maximum: Inclusive upper bound for numbers.
        per_joint: A number (broadcast to every joint) or a list of one number per joint;
            the default is a number. Lengths are checked where the joint count is known.
    """

    name: str
    default: Any
    description: str
    read_only: bool = False
    choices: Optional[Sequence[str]] = None
    minimum: Optional[float] = None
    maximum: Optional[float] = None
    per_joint: bool = False


COMMON = [
    ParamSpec('model', 'almega16_3axis', 'Packaged robot model (almega16 = six axes, '
              'almega16_3axis = the paper research model, wrist locked); ignored when '
              'robot_description or urdf_path is set. The controller and the observer take '
              'the URDF from the robot_description topic when none of the three is given',
              True, choices=('almega16', 'almega16_3axis')),
    ParamSpec('robot_description', '', 'URDF text (ROS convention); overrides urdf_path and '
              'model', True),
    ParamSpec('urdf_path', '', 'URDF file; overrides model', True),
    ParamSpec('joint_names', [''], 'Actuated joints in command order, base to tip (empty: the '
              "packaged model's joints, or the URDF's movable joints from the root to "
              'tool_frame); other movable joints are locked at zero', True),
    ParamSpec('gravity', [0.0, 0.0, -9.81], 'Gravity vector in the base frame [m/s^2] (an '
              'arm on a wall or a ceiling: its direction in base_frame)', True),
    ParamSpec('base_frame', 'base_link', 'Link the wrench is expressed in', True),
    ParamSpec('tool_frame', 'tool0', 'Tool point link', True),
    ParamSpec('friction.coulomb', 0.0, 'Coulomb friction F_c per joint, eq. (2) [N·m]'),
    ParamSpec('friction.viscous', 0.0, 'Viscous friction F_v per joint, eq. (2) [N·m·s/rad]'),
    ParamSpec('friction.epsilon', 0.01, 'Velocity scale of the smooth sgn, tanh(v/eps) [rad/s]',
              minimum=1e-9),
    ParamSpec('friction.model', 'coulomb_viscous', 'Friction model (core/dynamics/friction.py): '
              'coulomb_viscous (eq. (2)), stribeck, sigmoid (Gaz et al. 2019); friction.viscous '
              'and friction.offset add to each', True,
              choices=('coulomb_viscous', 'stribeck', 'sigmoid')),
    ParamSpec('friction.static', 0.0, 'Stribeck static (breakaway) friction F_s per joint [N·m]'),
    ParamSpec('friction.stribeck_velocity', 0.1, 'Stribeck velocity v_s per joint [rad/s]'),
    ParamSpec('friction.phi1', 0.0, 'Sigmoid friction level phi1 per joint [N·m]'),
    ParamSpec('friction.phi2', 1.0, 'Sigmoid friction steepness phi2 per joint [s/rad]'),
    ParamSpec('friction.phi3', 0.0, 'Sigmoid friction shift phi3 per joint [rad/s]'),
    ParamSpec('friction.offset', 0.0, 'Constant friction torque per joint [N·m] (adds to any '
              'model)'),
    ParamSpec('rate_hz', 1000.0, 'Control and sample rate [Hz]', True, minimum=1.0,
              maximum=20000.0),
]

SIM_PARAMS = [
    ParamSpec('substeps', 1, 'Integrator steps per control interval (at least; see '
              'max_substep)', True, minimum=1, maximum=1000),
    ParamSpec('max_substep', 0.001, 'Longest integrator step [s]: the substeps are raised to '
              'ceil(1 / (rate_hz * max_substep)) (0: substeps as given)', True, minimum=0.0,
              maximum=1.0),
    ParamSpec('integrator', 'rk4', 'Fixed-step integrator', True, choices=('rk4', 'euler')),
    ParamSpec('duration', 10.0, 'Run length for simulate/bringup [s] (0: run until stopped)',
              minimum=0.0),
    ParamSpec('initial_position', 0.0, 'Initial joint positions [rad]', True),
    ParamSpec('initial_velocity', 0.0, 'Initial joint velocities [rad/s]', True),
    ParamSpec('enforce_joint_limits', True, 'Model the mechanical stops at the URDF limits '
              '(their torque counts as disturbance)', True),
    ParamSpec('joint_stops.stiffness', 2.0e4, 'Stop stiffness [N·m/rad]', True, minimum=0.0),
    ParamSpec('joint_stops.damping', 2.0e2, 'Stop damping [N·m·s/rad]', True, minimum=0.0),
    ParamSpec('noise.enabled', False, 'Add sensor noise to the published state', True),
    ParamSpec('noise.position_resolution', 6.0e-6, 'Encoder quantum on the joint [rad]', True,
              minimum=0.0),
    ParamSpec('noise.velocity_stddev', 1.0e-3, 'Velocity noise standard deviation [rad/s]',
              True, minimum=0.0),
    ParamSpec('noise.seed', 0, 'Noise seed', True, minimum=0),
    ParamSpec('plant.urdf_path', '', "The plant's own URDF (a real arm differs from the "
              "nominal model); empty: the nodes' model", True),
    ParamSpec('plant.inertia_perturbation', 0.0, 'Relative perturbation of each body of the '
              'plant: mass and rotational inertia scaled by a factor drawn uniformly in '
              '[1 - p, 1 + p] [-]', True, minimum=0.0, maximum=0.9),
    ParamSpec('plant.com_perturbation', 0.0, 'Shift of each body\'s centre of mass of the '
              'plant, drawn uniformly in [-d, d] per axis [m]', True, minimum=0.0),
    ParamSpec('plant.seed', 0, 'Seed of the plant perturbation', True, minimum=0),
    ParamSpec('plant.payload.mass', 0.0, 'Payload at the tool frame that the nominal model '
              'lacks [kg]', True, minimum=0.0),
    ParamSpec('plant.payload.com', [0.0, 0.0, 0.0], 'Payload centre of mass in the tool '
              'frame [m]', True),
    ParamSpec('plant.payload.radius', 0.05, 'Payload modelled as a solid sphere of this '
              'radius (rotational inertia 2/5 m r^2) [m]', True, minimum=0.0),
    ParamSpec('plant.part.mass', 0.0, 'A part the plant picks and places (core/sim/plant.py): '
              'its mass [kg] (0: none); held, it is no disturbance', True, minimum=0.0),
    ParamSpec('plant.part.com', [0.0, 0.0, 0.0], "The part's centre of mass in the tool "
              'frame [m]', True),
    ParamSpec('plant.part.inertia', [0.0] * 6, "The part's inertia about its centre of mass: "
              'Ixx, Iyy, Izz, Ixy, Ixz, Iyz [kg·m^2]', True),
    ParamSpec('plant.part.times', [0.0], 'Pick, place, pick, place, ... times [s], '
              'increasing: the part is held from each pick to the next place', True),
    ParamSpec('effort_sensor.noise_stddev', 0.0, 'Torque sensor: standard deviation of '
              'additive Gaussian noise on the reported effort [N·m]', True, minimum=0.0),
    ParamSpec('effort_sensor.resolution', 0.0, 'Torque sensor quantum [N·m] (0: none)', True,
              minimum=0.0),
    ParamSpec('effort_sensor.bias', 0.0, 'Torque sensor bias per joint [N·m]', True),
    ParamSpec('effort_sensor.scale', 1.0, 'Torque sensor scale per joint: effort = scale * '
              'torque + bias + noise [-]', True),
    ParamSpec('effort_sensor.seed', 1, 'Seed of the torque sensor noise', True, minimum=0),
    ParamSpec('timing.stamp_jitter', 0.0, 'Standard deviation of the error of the state '
              'stamps (the plant runs on its own regular clock) [s]', True, minimum=0.0),
    ParamSpec('timing.drop_probability', 0.0, 'Probability that a gap in the logged state '
              'stream starts at a sample [-]', True, minimum=0.0, maximum=0.5),
    ParamSpec('timing.max_dropped', 8, 'Longest run of dropped samples of one gap (drawn '
              'uniformly from 1 to this)', True, minimum=1),
    ParamSpec('timing.late_command_probability', 0.0, 'Probability that a stall of '
              'the commands starts at a step (the plant holds the last command, as in real '
              'time when an answer comes after the next tick) [-]', True, minimum=0.0,
              maximum=0.5),
    ParamSpec('timing.max_late_steps', 25, 'Longest command stall (drawn uniformly from 1 to '
              'this) [steps]', True, minimum=1),
    ParamSpec('timing.seed', 2, 'Seed of the stamp jitter, the drops and the command stalls',
              True, minimum=0),
    ParamSpec('disturbances', [''], 'Names of the active disturbance profiles; each is '
              'configured under disturbance.<name>.* (type: sin, constant, step, pulse, '
              'tool_force, tool_weight: a weight counted as external torque; a part the arm '
              'holds is plant.part.*)', True),
]

CONTROLLER_PARAMS = [
    ParamSpec('reference.type', 'sin', 'Reference type (fourier: the excitation trajectory '
              'of `excite`)', True, choices=('sin', 'constant', 'fourier')),
    ParamSpec('reference.harmonics', 0, 'Harmonics H per joint of the fourier reference', True,
              minimum=0),
    ParamSpec('reference.fourier_a', [0.0], 'Fourier sine coefficients a_il, n*H numbers, '
              'joint by joint [rad/s]', True),
    ParamSpec('reference.fourier_b', [0.0], 'Fourier cosine coefficients b_il, n*H numbers, '
              'joint by joint [rad/s]', True),
    ParamSpec('reference.amplitude', 1.0, 'Reference amplitude per joint [rad]', True),
    ParamSpec('reference.omega', 1.0, 'Reference angular frequency [rad/s]', True),
    ParamSpec('reference.phase', 0.0, 'Reference phase [rad]', True),
    ParamSpec('reference.offset', 0.0, 'Reference offset per joint [rad]', True),
    ParamSpec('reference.rest_times', [0.0, 0.0], 'Rest phases of the reference: start, end '
              'pairs [s] (the motion slows to a stop, holds, starts again; a pair of equal '
              'times is none)', True),
    ParamSpec('reference.rest_ramp', 0.5, 'Slow-down and start-up time of a rest phase [s]',
              True, minimum=1e-3),
    ParamSpec('kp', 2.0e4, 'Proportional gain per joint [N·m/rad]'),
    ParamSpec('kd', 1.0e3, 'Derivative gain per joint [N·m·s/rad]'),
    ParamSpec('ki', 0.0, 'Integral gain per joint [N·m/(rad·s)]'),
    ParamSpec('feedforward', True, 'Add M(q) q_ddot_d + C(q, q_dot) q_dot_d'),
    ParamSpec('computed_torque', False, 'Inertia-weighted gains: tau = M (q_ddot_d + kp e + kd '
              'e_dot) + C q_dot + G (kp [1/s^2], kd [1/s])', True),
    ParamSpec('compensate_disturbance', False, 'tau = tau_ctrl - tau_hat_d (paper Fig. 2)'),
]

#: The payload at the tool in the observer's and controller's model (core/dynamics/payload.py).
PAYLOAD_PARAMS = [
    ParamSpec('payload.mass', 0.0, 'Payload at tool_frame (a tool, a held part) added to the '
              'body carrying tool_frame [kg] (0: none)', minimum=0.0),
    ParamSpec('payload.com', [0.0, 0.0, 0.0], 'Payload centre of mass in tool_frame [m]'),
    ParamSpec('payload.inertia', [0.0] * 6, 'Payload inertia about its centre of mass: Ixx, '
              'Iyy, Izz, Ixy, Ixz, Iyz [kg·m^2] (positive semi-definite, triangle inequalities)'),
]

OBSERVER_PARAMS = [
    ParamSpec('observer', 'fto_momentum', 'Observer form', True,
              choices=('gmo', 'fto_full', 'fto_reduced', 'fto_momentum')),
    ParamSpec('K0', 100.0, 'GMO gain per joint, eq. (6) [1/s]'),
    ParamSpec('K1', 200.0, 'FTO gain K1 per joint, eq. (13)/(18)/(24)'),
    ParamSpec('K2', 1.0e4, 'FTO gain K2 per joint, eq. (14)/(19)/(25)'),
    ParamSpec('K3', 1.0e6, 'Full-order FTO gain K3 per joint, eq. (15)'),
    ParamSpec('alpha', 0.7, 'FTO power alpha: 1/2 < alpha <= 1 (full order: 2/3 < alpha <= 1)',
              minimum=0.5, maximum=1.0),
    ParamSpec('max_gap', 0.05, 'Re-initialise the observer instead of bridging a gap in the '
              'state stamps longer than this [s] (core/estimation/stream.py)', minimum=1e-6),
    ParamSpec('effort_scale', 1.0, 'Torque from the input per joint: tau = effort_scale * '
              'effort + effort_offset (e.g. motor current x torque constant x gear ratio) [-]'),
    ParamSpec('effort_offset', 0.0, 'Offset of the torque input per joint [N·m]'),
    ParamSpec('velocity_filter', 0.002, 'States without velocities: time constant of the '
              'low-pass on the position difference [s] (lag h/2 + this; '
              'core/estimation/stream.py)',
              True, minimum=0.0),
    ParamSpec('collision.contact_threshold', 0.0, 'Contact level per joint [N·m]; 0: none for '
              'this arm (the detector is off until calibrate gives them)'),
    ParamSpec('collision.collision_threshold', 0.0, 'Collision level per joint [N·m]; 0: none '
              'for this arm (the detector is off until calibrate gives them)'),
    ParamSpec('collision.hysteresis_ratio', 0.8, 'Leave a level below ratio x threshold',
              minimum=0.01, maximum=1.0),
    ParamSpec('collision.min_duration', 0.002, 'Time above a threshold before it counts [s]',
              minimum=0.0),
    ParamSpec('wrench.damping', 0.05, 'Damped-least-squares factor lambda near singularities',
              minimum=0.0),
    *(ParamSpec(n, d, text, True, minimum=m) for n, d, text, m in LOCALIZATION_PARAMS),
    ParamSpec('payload.estimate_window', 1.0, '~/estimate_payload: rest time [s]', minimum=0.01),
    ParamSpec('payload.still_speed', 0.01, '~/estimate_payload: still below [rad/s]', minimum=0.0),
    ParamSpec('payload.estimate_apply', True, '~/estimate_payload: apply it as payload.*'),
]

_PER_JOINT_NAMES = {
    'friction.coulomb', 'friction.viscous', 'initial_position', 'initial_velocity',
    'reference.amplitude', 'reference.offset', 'kp', 'kd', 'ki', 'K0', 'K1', 'K2', 'K3',
    'collision.contact_threshold', 'collision.collision_threshold', 'friction.static',
    'friction.stribeck_velocity', 'friction.phi1', 'friction.phi2', 'friction.phi3',
    'friction.offset', 'effort_sensor.bias', 'effort_sensor.scale', 'effort_scale',
    'effort_offset',
}
COMMON, SIM_PARAMS, CONTROLLER_PARAMS, OBSERVER_PARAMS = (
    [replace(s, per_joint=True) if s.name in _PER_JOINT_NAMES else s for s in group]
    for group in (COMMON, SIM_PARAMS, CONTROLLER_PARAMS, OBSERVER_PARAMS))

#: The observer takes its step from the stamps; its rate_hz is the nominal grid (gap counting,
#: the exact steps of a lockstep run) and 0 learns it from the stamps (core/estimation/stream.py).
OBSERVER_RATE = ParamSpec('rate_hz', 0.0, 'Nominal state rate [Hz]: gap counting and exact '
                          'on-grid steps; 0: learned from the stamps', True, minimum=0.0)
SCHEMA: Dict[str, List[ParamSpec]] = {
    SIM: COMMON + SIM_PARAMS,
    CONTROLLER: COMMON + CONTROLLER_PARAMS + PAYLOAD_PARAMS,
    OBSERVER: ([OBSERVER_RATE if s.name == 'rate_hz' else s for s in COMMON] + OBSERVER_PARAMS
               + PAYLOAD_PARAMS),
}


def flatten(tree: dict, prefix: str = '') -> dict:
    """Flatten nested mappings to dotted names, as rclpy reads a params file."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


#: One layer of parameters: a ROS 2 params file, or its content already as a mapping
#: (``{node: {'ros__parameters': {...}}}``, e.g. a bag's recorded parameters).
ParamsLayer = Union[str, os.PathLike, Mapping[str, Any]]


class NoAliasDumper(yaml.SafeDumper):
    """A safe YAML dumper that writes a value given to several nodes out each time.

    ``yaml.safe_dump`` writes a list object used twice (``--set /**.joint_names=[...]`` gives
    every node the same list) as an anchor and an alias, which rcl's params-file parser refuses
    ("Will not support aliasing"): every node would fail to start.
    """

    def ignore_aliases(self, data: Any) -> bool:
        """Never use anchors and aliases."""
        return True


def read_params_file(path: ParamsLayer) -> Dict[str, dict]:
    """Read a ROS 2 params file (or a layer given as its mapping) into
    ``{section: {dotted_name: value}}``.

    Sections keep their file order; ``/**`` is the wildcard section; a leading ``/`` of a
    node name is dropped.

    Raises:
        ScenarioError: If the file cannot be read or is not a params file (a mapping layer:
            if it is not one).
    """
    if isinstance(path, Mapping):
        return params_sections(path, 'the params layer')
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ScenarioError(f'cannot read params file {path}: {exc}') from None
    return params_sections(data, str(path))


def params_sections(data: Any, where: str) -> Dict[str, dict]:
    """Return ``{section: {dotted_name: value}}`` of a decoded params file (see
    :func:`read_params_file`); ``where`` names the file in the error.

    Raises:
        ScenarioError: If ``data`` is not a mapping of node sections, each with a
            ``ros__parameters`` mapping.
    """
    if not isinstance(data, Mapping):
        raise ScenarioError(f'{where} is not a ROS params file (expected a mapping of nodes)')
    sections: Dict[str, dict] = {}
    for node, body in data.items():
        if not isinstance(body, Mapping) or not isinstance(body.get('ros__parameters'),
                                                           Mapping):
            raise ScenarioError(f"{where}: section '{node}' has no 'ros__parameters' mapping")
        name = node if node == '/**' else str(node).lstrip('/')
        sections.setdefault(name, {}).update(flatten(dict(body['ros__parameters'])))
    return sections


def node_params(files: Iterable[ParamsLayer], node: str,
                overrides: Optional[dict] = None) -> dict:
    """Return the flat parameter values a node gets from the layers (later layers win).

    Each layer is a params file or its mapping (:data:`ParamsLayer`). Within a layer the
    wildcard section and the node's own section apply in file order, as rcl does.
    ``overrides`` (``{name: value}``) apply last. Values not set anywhere are left out
    (callers take the schema defaults).
    """
    values = {}
    for path in files:
        for section, params in read_params_file(path).items():
            if section in ('/**', node):
                values.update(params)
    values.update(overrides or {})
    return values


def schema_params(node: str, values: Mapping[str, Any]) -> dict:
    """Return the schema's parameters of ``node`` among flat ``values`` (and the dynamic
    ``disturbance.<name>.*`` of the simulator): node-only ones (``mode``,
    ``wait_subscribers``, ...) and other nodes' are left out."""
    names = {spec.name for spec in SCHEMA[node]}
    return {k: v for k, v in values.items()
            if k in names or (node == SIM and k.startswith('disturbance.'))}


def with_defaults(node: str, values: dict) -> dict:
    """Return ``values`` completed with the schema defaults of ``node``, validated.

    Dynamic names (``disturbance.<name>.*``) pass through unchecked here; their builder
    validates them.

    Raises:
        ParameterError: On an unknown parameter, a value of the wrong type, outside its range
            or not among its choices.
    """
    specs = {s.name: s for s in SCHEMA[node]}
    out = {name: check_value(spec, spec.default) for name, spec in specs.items()}
    for name, value in values.items():
        if name.startswith('disturbance.') and node == SIM:
            out[name] = value
            continue
        if name not in specs:
            if any(name in {s.name for s in SCHEMA[other]} for other in NODES):
                continue  # belongs to another node (e.g. from the /** section)
            raise ParameterError(f'{node}.{name}', value,
                                 f'a parameter of {node}: {sorted(specs)}')
        out[name] = check_value(specs[name], value, prefix=f'{node}.')
    return out


def check_value(spec: ParamSpec, value, prefix: str = ''):
    """Validate one value against its spec; return it (ints promoted to float where needed).

    Raises:
        ParameterError: On a wrong type, range or choice.
    """
    name = prefix + spec.name
    default = spec.default
    if spec.per_joint:
        items = value if isinstance(value, (list, tuple)) else [value]
        if not items or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                for x in items):
            raise ParameterError(name, value, 'a number or a list of numbers (one per joint)')
        return [float(x) for x in items] if isinstance(value, (list, tuple)) else float(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParameterError(name, value, 'true or false')
    elif isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(name, value, f'a number ({type(default).__name__})')
        if isinstance(default, int) and not isinstance(value, int):
            raise ParameterError(name, value, 'an integer')
        value = type(default)(value)
        if spec.minimum is not None and value < spec.minimum:
            raise ParameterError(name, value, f'>= {spec.minimum}')
        if spec.maximum is not None and value > spec.maximum:
            raise ParameterError(name, value, f'<= {spec.maximum}')
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ParameterError(name, value, 'a string')
        if spec.choices is not None and value not in spec.choices:
            raise ParameterError(name, value, f'one of {list(spec.choices)}')
    elif isinstance(default, list) and default and isinstance(default[0], float):
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in value):
            raise ParameterError(name, value, 'a list of finite numbers')
        value = [float(x) for x in value]
    elif isinstance(default, list):
        if not isinstance(value, (list, tuple)) or not all(isinstance(x, str) for x in value):
            raise ParameterError(name, value, 'a list of strings')
        value = [x for x in value if x]
    return value


def disturbance_groups(values: dict) -> Dict[str, dict]:
    """Group ``disturbance.<name>.<field>`` values by name: ``{name: {field: value}}``."""
    groups: Dict[str, dict] = {}
    for key, value in values.items():
        if key.startswith('disturbance.'):
            parts = key.split('.')
            if len(parts) != 3:
                raise ParameterError(key, value, 'disturbance.<name>.<field>')
            groups.setdefault(parts[1], {})[parts[2]] = value
    return groups


# --- The contact body (almega_sim) and the collision reaction (effort_controller) ----------
# core/sim/contact.py and core/control/reaction.py; appended to the two nodes' schemas.
CONTACT_PARAMS = [
    ParamSpec('contact.enabled', False, 'A spring-damper obstacle the arm can run into '
              '(core/sim/contact.py); its force is part of the true disturbance', True),
    ParamSpec('contact.shape', 'plane', 'Obstacle shape', True, choices=('plane', 'sphere')),
    ParamSpec('contact.position', [0.0, 0.0, 0.0], 'A point of the plane, or the sphere '
              'centre, base frame [m]', True),
    ParamSpec('contact.normal', [0.0, 0.0, 1.0], "The plane's outward normal, base axes [-]",
              True),
    ParamSpec('contact.radius', 0.1, "The sphere's radius [m]", True, minimum=1e-6),
    ParamSpec('contact.region', 'lower_arm', 'ISO/TS 15066 body region (Annex A): its '
              'spring constant when contact.stiffness is 0, its force limits in the metrics '
              "('' : none)", True, choices=('', 'lower_arm', 'upper_arm', 'hand', 'chest')),
    ParamSpec('contact.stiffness', 0.0, "Contact stiffness k [N/m] (0: the region's, "
              'ISO/TS 15066 Table A.3)', True, minimum=0.0),
    ParamSpec('contact.damping', 200.0, 'Contact damping d [N·s/m]', True, minimum=0.0),
    *(ParamSpec(name, default, text, True) for name, default, text in CONTACT_POINT_PARAMS),
]

REACTION_PARAMS = [
    ParamSpec('reaction.strategy', 'none', "What the controller does on the observer's "
              'collision flag: none, stop (hold the position at the flag), float (gravity '
              'and friction compensation only, tau = G + tau_f - D q_dot), reflex (tau = G + '
              'tau_f + K_R tau_hat_ext - D q_dot for reflex_duration, then hold)', True,
              choices=('none', 'stop', 'float', 'reflex')),
    ParamSpec('reaction.latched', True, 'Stay in the reaction until ~/reset (false: resume '
              'tracking once the flag has been clear for resume_delay)', True),
    ParamSpec('reaction.resume_delay', 0.5, 'Unlatched: time the flag must stay clear before '
              'tracking resumes [s]', True, minimum=0.001),
    ParamSpec('reaction.reflex_gain', 1.0, 'K_R per joint: retract torque per unit of the '
              'estimated external torque [-]', True, per_joint=True),
    ParamSpec('reaction.damping', 0.0, 'Joint damping D during float and reflex [N·m·s/rad]',
              True, per_joint=True),
    ParamSpec('reaction.reflex_duration', 0.2, 'Reflex length, then hold [s]', True, minimum=1e-3),
    ParamSpec('reaction.flag_topic', 'fto_observer/collision', 'Collision flag (Bool)', True),
    ParamSpec('reaction.service', '', 'Real arm: a service called on the rising edge of the '
              "flag (a driver's stop, a controller switch; '' : none)", True),
    ParamSpec('reaction.service_type', 'trigger', 'Its type: std_srvs/srv/Trigger or '
              'std_srvs/srv/SetBool', True, choices=('trigger', 'set_bool')),
    ParamSpec('reaction.service_value', True, 'SetBool: the data field of the request', True),
    ParamSpec('reaction.service_timeout', 0.5, 'Real arm: the service absent after a '
              'collision, or a call unanswered, this long is reported [s]', True, minimum=1e-3),
    ParamSpec('reaction.stop_topic', '', 'Real arm: a topic on which std_msgs/Empty is '
              "published on the rising edge of the flag ('' : none)", True),
]
SCHEMA[SIM] = SCHEMA[SIM] + CONTACT_PARAMS
SCHEMA[CONTROLLER] = SCHEMA[CONTROLLER] + REACTION_PARAMS
