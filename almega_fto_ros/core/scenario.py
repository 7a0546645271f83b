"""Scenarios: the system params file plus a scenario file, turned into core objects.

A scenario is a ROS 2 params file under ``config/scenarios/`` layered over the system file
``config/almega_fto.yaml``. The same builders configure the ROS nodes (from their declared
parameters) and the offline ``simulate`` run, so both see identical objects.
"""

import math
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterator, List, Mapping, Optional, Sequence, Tuple

from ..errors import AlmegaFtoError, JointCountError, ParameterError, ScenarioError
from ..resources import config_path, resolve_package_uri, share_dir
from . import params as P
from .sim.contact import contact_from_params
from .control.controller import Reference, TrackingController
from .sim.disturbances import Sum, disturbance_from_params
from .dynamics.model import Friction, RobotModel, as_vector
from .dynamics.payload import Payload
from .sim.plant import part_cycle, plant_model
from .control.reaction import ReactionConfig, ReactiveController
from .sim.simulator import (EffortSensor, JointStops, SensorNoise, Simulator,
                            StreamTiming)

SYSTEM_FILE = 'almega_fto'
#: The scenario of an arm that is not the Almega: the system file's defaults alone.
ANY_ARM = 'any_arm'


def list_scenarios() -> List[str]:
    """Return the names of the packaged scenarios."""
    return sorted(p.stem for p in (share_dir() / 'config' / 'scenarios').glob('*.yaml'))


def scenario_path(name_or_path: str) -> Path:
    """Resolve a packaged scenario name or a file path.

    Raises:
        ScenarioError: If it is neither an existing file nor a packaged scenario.
    """
    path = Path(name_or_path)
    if path.suffix in ('.yaml', '.yml') and path.is_file():
        return path
    try:
        return config_path(f'scenarios/{name_or_path}')
    except ScenarioError:
        raise ScenarioError(f"unknown scenario '{name_or_path}': expected a params file or "
                            f'one of {list_scenarios()}') from None


def build_model(values: dict) -> RobotModel:
    """Build the robot model and its friction from a node's (completed) parameters.

    Raises:
        ModelError: If the URDF cannot be loaded or lacks the joints or frames.
        ParameterError: On invalid friction parameters.
    """
    joints = values['joint_names'] or None
    kwargs = dict(base_frame=values['base_frame'], tool_frame=values['tool_frame'])
    if values['robot_description']:
        model = RobotModel.from_urdf_xml(values['robot_description'], joints or [], **kwargs)
    elif values['urdf_path']:
        model = RobotModel.from_urdf_file(resolve_package_uri(values['urdf_path']), joints,
                                          **kwargs)
    else:
        model = RobotModel.from_name(values['model'], joints, **kwargs)
    model.set_gravity(values['gravity'])
    model.friction = Friction.from_values(values, model.n)
    payload = payload_of(values)
    if payload is not None and not payload.is_zero:
        model.set_payload(payload)
    return model


def payload_of(values: Mapping) -> Optional[Payload]:
    """Return the :class:`Payload` of ``payload.*`` parameters (None when the node has none:
    ``almega_sim``, whose plant carries ``plant.payload.*`` and ``plant.part.*``).

    Raises:
        ParameterError: Naming ``payload.mass``, ``payload.com`` or ``payload.inertia``.
    """
    if 'payload.mass' not in values:
        return None
    return Payload.from_values(values['payload.mass'], values['payload.com'],
                               values['payload.inertia'])


def plant_substeps(values: dict) -> int:
    """Return the integrator steps per control interval of ``almega_sim`` parameters.

    ``substeps``, raised so that no integrator step is longer than ``max_substep`` (default
    1 ms): at 250 Hz one RK4 step of 4 ms does not resolve the friction's tanh near q_dot = 0
    (stiffness F_c / eps, 400-800 N·m·s/rad) nor a high-gain loop's saturated swings, and the
    plant's own numerical error then reads as a phantom torque; at 1 kHz nothing changes.
    """
    substeps = int(values['substeps'])
    if values['max_substep'] > 0:
        needed = math.ceil(1.0 / (values['rate_hz'] * values['max_substep']) - 1e-9)
        substeps = max(substeps, needed)
    return substeps


def build_simulator(values: dict, model: RobotModel) -> Simulator:
    """Build the plant simulator from ``almega_sim`` parameters (``model``: its own copy)."""
    names = values['disturbances']
    groups = P.disturbance_groups(values)
    missing = [d for d in names if d not in groups]
    if missing:
        raise ParameterError('disturbances', names,
                             f'names configured under disturbance.<name>.*; missing {missing}')
    parts = [disturbance_from_params(d, groups[d], model.n) for d in names]
    noise = None
    if values['noise.enabled']:
        noise = SensorNoise(values['noise.position_resolution'], values['noise.velocity_stddev'],
                            values['noise.seed'])
    effort = None
    if (values['effort_sensor.noise_stddev'] or values['effort_sensor.resolution']
            or values['effort_sensor.bias'] != 0.0 or values['effort_sensor.scale'] != 1.0):
        effort = EffortSensor(values['effort_sensor.noise_stddev'],
                              values['effort_sensor.resolution'],
                              as_vector('effort_sensor.bias', values['effort_sensor.bias'],
                                        model.n),
                              as_vector('effort_sensor.scale', values['effort_sensor.scale'],
                                        model.n),
                              values['effort_sensor.seed'])
    timing = None
    if (values['timing.stamp_jitter'] or values['timing.drop_probability']
            or values['timing.late_command_probability']):
        timing = StreamTiming(values['timing.stamp_jitter'], values['timing.drop_probability'],
                              values['timing.max_dropped'], values['timing.seed'],
                              values['timing.late_command_probability'],
                              values['timing.max_late_steps'])
    return Simulator(model, 1.0 / values['rate_hz'], plant_substeps(values),
                     values['integrator'], Sum(parts), values['enforce_joint_limits'],
                     JointStops(values['joint_stops.stiffness'], values['joint_stops.damping']),
                     noise, effort, timing, contact_from_params(values), part_cycle(values))


def build_plant(values: dict) -> RobotModel:
    """Build the simulator's plant model from ``almega_sim`` parameters (core/sim/plant.py).

    The nominal model of the parameters, then ``plant.urdf_path`` (same joints and frames)
    and the ``plant.*`` perturbation and payload; the friction is the simulator's.
    """
    nominal = build_model(values)
    urdf_model = None
    if values['plant.urdf_path']:
        urdf_model = RobotModel.from_urdf_file(resolve_package_uri(values['plant.urdf_path']),
                                               nominal.joint_names,
                                               base_frame=values['base_frame'],
                                               tool_frame=values['tool_frame'])
        urdf_model.set_gravity(values['gravity'])
    return plant_model(values, nominal, urdf_model)


def build_reference(values: dict, n: int) -> Reference:
    """Build the reference trajectory q_d(t) from ``effort_controller`` parameters."""
    return Reference.from_params(n, values['reference.type'], values['reference.amplitude'],
                                 values['reference.omega'], values['reference.phase'],
                                 values['reference.offset'],
                                 harmonics=values['reference.harmonics'],
                                 fourier_a=values['reference.fourier_a'],
                                 fourier_b=values['reference.fourier_b'],
                                 rest_times=values['reference.rest_times'],
                                 rest_ramp=values['reference.rest_ramp'])


def build_controller(values: dict, model: RobotModel) -> TrackingController:
    """Build the tracking controller from ``effort_controller`` parameters."""
    ref = build_reference(values, model.n)
    return TrackingController(model, ref, values['kp'], values['kd'], values['ki'],
                              values['feedforward'], values['compensate_disturbance'],
                              computed_torque=values['computed_torque'])


def build_reactive_controller(values: dict, model: RobotModel) -> ReactiveController:
    """Build the tracking controller with its collision reaction (``reaction.*``)."""
    return ReactiveController(build_controller(values, model),
                              ReactionConfig.from_params(values, model.n))


#: Gains each observer form takes.
OBSERVER_GAINS = {
    'gmo': ('K0',),
    'fto_full': ('K1', 'K2', 'K3', 'alpha'),
    'fto_reduced': ('K1', 'K2', 'alpha'),
    'fto_momentum': ('K1', 'K2', 'alpha'),
}


def observer_gains(values: dict, name: str) -> dict:
    """Return the gain keyword arguments of observer ``name`` from parameters."""
    if name not in OBSERVER_GAINS:
        raise ParameterError('observer', name, f'one of {sorted(OBSERVER_GAINS)}')
    return {g: values[g] for g in OBSERVER_GAINS[name]}


def build_observer(values: dict, model: RobotModel, name: Optional[str] = None):
    """Build the observer named by ``observer`` (or ``name``) from ``fto_observer`` parameters."""
    from .estimation.observers import make_observer
    name = name or values['observer']
    return make_observer(name, model, **observer_gains(values, name))


#: The thresholds of a detector that is off: no finite residual reaches them.
OFF_THRESHOLD = sys.float_info.max


def thresholds_set(values: dict) -> bool:
    """Return whether ``fto_observer`` parameters give collision thresholds for the arm.

    Both levels 0 (the schema default, a value a detector refuses) mean none: an arm nobody
    has calibrated yet. One of the two alone is an error, reported by the detector.
    """
    return not all(_all_zero(values[f'collision.{level}_threshold'])
                   for level in ('contact', 'collision'))


def _all_zero(value) -> bool:
    """Return whether a per-joint value is 0 (a number, or a list of zeros)."""
    items = value if isinstance(value, (list, tuple)) else [value]
    return all(isinstance(x, (int, float)) and x == 0 for x in items)


def build_detector(values: dict, n: int):
    """Build the collision detector from ``fto_observer`` parameters (compiled when the
    kernel is, :mod:`.estimation.kernel`).

    Without thresholds (:func:`thresholds_set`) the detector is built off: its levels are
    :data:`OFF_THRESHOLD`, so it never flags, and the estimates are unaffected.
    """
    from .estimation.kernel import detector_class
    if not thresholds_set(values):
        return detector_class().from_params(
            n, contact=OFF_THRESHOLD, collision=OFF_THRESHOLD,
            hysteresis_ratio=values['collision.hysteresis_ratio'],
            min_duration=values['collision.min_duration'])
    return detector_class().from_params(
        n, contact=values['collision.contact_threshold'],
        collision=values['collision.collision_threshold'],
        hysteresis_ratio=values['collision.hysteresis_ratio'],
        min_duration=values['collision.min_duration'])


@dataclass
class Scenario:
    """A loaded scenario: the files it came from and each node's completed parameters.

    Attributes:
        name: Scenario name (file stem, or the name given with a layer that is a mapping).
        files: The params files among its layers, in the order they apply (a layer given as
            a mapping is not a file: it is left out).
        values: ``{node: {parameter: value}}`` with schema defaults filled in.
        layers: Every layer in the order it applies, as ``(label, layer)``: the label says
            where a value came from in an error (``scenario paper_table1 (PATH)``,
            ``params file PATH``, ``--set``), the layer is a file, a params mapping or, for
            ``--set``, the overrides ``{node: {parameter: value}}``.
    """

    name: str
    files: List[Path]
    values: Dict[str, dict] = field(default_factory=dict)
    layers: List[Tuple[str, object]] = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        """Return the control rate [Hz]."""
        return self.values[P.SIM]['rate_hz']

    @property
    def duration(self) -> float:
        """Return the run length [s]."""
        return self.values[P.SIM]['duration']

    def origin(self, name: str, value) -> Optional[str]:
        """Return the label of the last layer that sets parameter ``name`` to ``value`` (for
        any node, or ``/**``), or None when no layer does (a schema default)."""
        for label, layer in reversed(self.layers):
            sections = (layer if label == OVERRIDES_LABEL
                        else P.read_params_file(layer)).values()
            if any(name in params and _same(params[name], value) for params in sections):
                return label
        return None

    def explain(self, exc: AlmegaFtoError) -> AlmegaFtoError:
        """Return ``exc`` with the layer its value came from, and for a per-joint list of
        another arm's length from a packaged scenario the fix; other errors unchanged."""
        if not isinstance(exc, ParameterError) or getattr(exc, 'origin', None):
            return exc
        origin = self.origin(exc.name.split('.', 1)[-1] if exc.name.split('.', 1)[0]
                             in P.NODES else exc.name, exc.value)
        if origin is None:
            return exc
        expected = f'{exc.expected}; the value comes from {origin}'
        if isinstance(exc, JointCountError):
            if origin.startswith('scenario ') and not origin.startswith(
                    ('scenario file ', f'scenario {ANY_ARM} ')):
                count = len(exc.value) if isinstance(exc.value, (list, tuple)) else '?'
                expected += (f", whose per-joint values are the Almega's ({count} joints) and "
                             f'this arm has {exc.joints}: use --scenario {ANY_ARM} (no per-joint '
                             'values), then the arm\'s own from `almega-fto identify` and '
                             '`almega-fto calibrate` (--params-file)')
            else:
                expected += f': give {exc.joints} values there, one per joint of the arm'
            explained = JointCountError(exc.name, exc.value, expected, exc.joints)
        else:
            explained = ParameterError(exc.name, exc.value, expected)
        explained.origin = origin
        return explained

    @contextmanager
    def naming_layers(self) -> Iterator[None]:
        """Re-raise a :class:`ParameterError` of the block with its layer (:meth:`explain`)."""
        try:
            yield
        except ParameterError as exc:
            raise self.explain(exc) from exc


def _same(a, b) -> bool:
    """Return whether two parameter values are equal (False where == is not a truth)."""
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


#: The name of a scenario given as a mapping, when the caller gives none.
MAPPING_SCENARIO = 'params'
#: The label of the overrides among a scenario's layers (what ``--set`` gives).
OVERRIDES_LABEL = '--set'


def _layer_label(kind: str, layer: P.ParamsLayer, name: str) -> str:
    """Return how an error names a layer: ``scenario NAME (PATH)``, ``params file PATH``,
    ``system file PATH``, or ``the parameters of NAME`` for a mapping (a bag's)."""
    if isinstance(layer, Mapping):
        return f'the parameters of {name}'
    if kind == 'scenario':
        packaged = Path(layer).parent == share_dir() / 'config' / 'scenarios'
        return f'scenario {Path(layer).stem} ({layer})' if packaged else f'scenario file {layer}'
    return f'{kind} {layer}'


def load_scenario(scenario: P.ParamsLayer = 'paper_table1',
                  overrides: Optional[Dict[str, dict]] = None,
                  system_file: Optional[str] = None,
                  extra_files: Sequence[P.ParamsLayer] = (),
                  name: Optional[str] = None) -> Scenario:
    """Load a scenario layered over the system params file.

    Args:
        scenario: Packaged scenario name, a params file path, or the parameters themselves as
            a params-file mapping (``{node: {'ros__parameters': {...}}}``).
        overrides: ``{node: {parameter: value}}`` applied last (``'/**'`` for every node).
        system_file: The system params file (default: the packaged ``almega_fto.yaml``).
        extra_files: Layers over the scenario, in order (params files, e.g. the output of
            ``identify`` and ``calibrate``, or mappings); later layers win, as in ROS.
        name: The scenario's name (default: the scenario file's stem, or
            :data:`MAPPING_SCENARIO` for a mapping).

    Raises:
        ScenarioError: If a file cannot be found or read, or a mapping is not a params tree.
        ParameterError: If a value is invalid.
    """
    base = scenario if isinstance(scenario, Mapping) else scenario_path(str(scenario))
    layers: List[P.ParamsLayer] = [Path(system_file) if system_file
                                   else config_path(SYSTEM_FILE), base]
    for extra in extra_files:
        if not isinstance(extra, Mapping):
            extra = Path(extra)
            if not extra.is_file():
                raise ScenarioError(f'params file {extra} does not exist')
        layers.append(extra)
    overrides = overrides or {}
    if name is None:
        name = MAPPING_SCENARIO if isinstance(base, Mapping) else base.stem
    kinds = ['system file', 'scenario'] + ['params file'] * (len(layers) - 2)
    labelled = [(_layer_label(k, layer, name), layer) for k, layer in zip(kinds, layers)]
    if overrides:
        labelled.append((OVERRIDES_LABEL, overrides))
    loaded = Scenario(name, [layer for layer in layers if isinstance(layer, Path)], {},
                      labelled)
    with loaded.naming_layers():
        for node in P.NODES:
            node_over = {**overrides.get('/**', {}), **overrides.get(node, {})}
            loaded.values[node] = P.with_defaults(node, P.node_params(layers, node, node_over))
    return loaded


def parse_override(text: str, extra_nodes: tuple = ()) -> tuple:
    """Parse ``node.param=value`` (value in YAML syntax) into (node, param, value).

    Args:
        text: The override.
        extra_nodes: Node names accepted besides the three of the schema (bringup's
            ``mcap_recorder`` and ``live``).

    Raises:
        ParameterError: If the text is not of that form or the node is unknown.
    """
    import yaml
    if '=' not in text:
        raise ParameterError('--set', text, 'node.parameter=value')
    key, raw = text.split('=', 1)
    node, _, name = key.partition('.')
    if node not in P.NODES + tuple(extra_nodes) + ('/**',) or not name:
        raise ParameterError('--set', text, 'node.parameter=value with node one of '
                             f'{P.NODES + tuple(extra_nodes)}')
    return node, name, yaml.safe_load(raw)


def overrides_from(texts: Sequence[str]) -> Dict[str, dict]:
    """Return ``{node: {param: value}}`` of ``--set`` texts (:func:`parse_override`), later
    texts winning.

    Raises:
        ParameterError: On a text that is not ``node.param=value``.
    """
    overrides: Dict[str, dict] = {}
    for text in texts:
        node, name, value = parse_override(text)
        overrides.setdefault(node, {})[name] = value
    return overrides


def initial_state(values: dict, n: int):
    """Return (q0 [rad], v0 [rad/s]) from ``almega_sim`` parameters."""
    return (as_vector('initial_position', values['initial_position'], n),
            as_vector('initial_velocity', values['initial_velocity'], n))


__all__ = ['Scenario', 'load_scenario', 'build_model', 'build_plant', 'build_simulator',
           'build_reference', 'build_controller', 'build_reactive_controller',
           'build_observer', 'build_detector', 'payload_of',
           'list_scenarios', 'overrides_from', 'parse_override', 'initial_state',
           'thresholds_set']
