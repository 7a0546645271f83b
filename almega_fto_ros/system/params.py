"""The merged params file of a ``bringup`` run and the command line of every child.

One merged params file per run (:func:`child_commands`): the system params file, the
scenario, the ``--params-file`` layers and the ``--set`` overrides merged here ("later wins"
for every value), written without YAML aliases
(:class:`~almega_fto_ros.core.params.NoAliasDumper`), every child started from an argument
list (never through a shell) with that file. File paths given as parameters are checked
before any child starts (:func:`check_paths`, and the ``--record`` path in
:func:`recorder_params`): refused with one :class:`~almega_fto_ros.errors.ParameterError`
naming the parameter.

Recording (``--record PATH``, or ``--peer-recorder``): the simulator starts paused, released by
bringup once the graph shows the recorder ready (:func:`released_by_bringup`), and its first
state waits for the recorder's ``/joint_states`` subscription (``wait_subscribers`` + 1,
``start_settle`` >= :data:`RECORD_START_SETTLE`, :func:`recording_start_params`); the
recorder's section of the
params file makes the bag self-describing: its ``almega_fto_ros`` Metadata record holds the
keys of :data:`~almega_fto_ros.recording.run_config.METADATA_KEYS` (:func:`recorder_params`).
"""

import os
import re
import sys
from pathlib import Path
from typing import Dict, List, Optional

import yaml

from .. import __version__
from ..core import params as P
from ..core.node_params import node_schema
from ..core.params import REALTIME_RATE
from ..core.scenario import SYSTEM_FILE, parse_override, scenario_path
from ..errors import ParameterError, ScenarioError
from ..recording.run_config import params_yaml
from ..resources import config_path, resolve_package_uri
from .options import BringupOptions

NODES = {
    P.SIM: 'almega_fto_ros.nodes.sim_node',
    P.CONTROLLER: 'almega_fto_ros.nodes.controller_node',
    P.OBSERVER: 'almega_fto_ros.nodes.observer_node',
}
RECORDER = ('mcap_recorder', 'almega_fto_ros.nodes.recorder_node')
LIVE = ('live', 'almega_fto_ros.nodes.live_node')
#: Recorder discovery period under bringup [s] (the node's default is 0.5 s).
RECORD_DISCOVERY_PERIOD = 0.1
#: Smallest simulator start_settle with --record [s]: the peers' settle, as without the
#: recorder. It does not count from bringup's release (``start_settle_from_call`` false):
#: the release waits until a third process's graph shows the recorder's subscriptions, and
#: the publishers had matched them by then in every trial (bench/match_lag.py: 16 of 16).
RECORD_START_SETTLE = 0.5
#: The recorder's progress topic, and how often it reports in a lockstep run [states].
RECORDER_PROGRESS = 'mcap_recorder/progress'
RECORD_PROGRESS_EVERY = 5


def _schema_default(node: str, name: str):
    """Return the schema default of parameter ``name`` of ``node`` (node-only ones too)."""
    return next(s.default for s in node_schema(node) if s.name == name)


def _explicit(sets: List[str], node: str) -> set:
    """Return the parameter names that ``--set`` gives ``node`` (directly or via ``/**``)."""
    names = set()
    for text in sets:
        target, name, _ = parse_override(text, (RECORDER[0], LIVE[0]))
        if target in (node, '/**'):
            names.add(name)
    return names


def released_by_bringup(options: BringupOptions) -> bool:
    """Return whether bringup starts the simulator paused and releases it (``~/start``) once
    the recorder is ready: with ``--record`` or ``--peer-recorder``, unless ``--set`` gives
    ``almega_sim.start_paused`` (then the caller's call of ``~/start`` releases it)."""
    return bool(options.record or options.peer_recorder) and \
        'start_paused' not in _explicit(options.set, P.SIM)


def recorder_topics(options: BringupOptions) -> Optional[List[str]]:
    """Return the recorder's ``topics`` (``--set mcap_recorder.topics=[...]``) fully
    qualified in the system's namespace; None when it records every topic."""
    topics = None
    for text in options.set:
        node, name, value = parse_override(text, (RECORDER[0], LIVE[0]))
        if node == RECORDER[0] and name == 'topics':
            topics = list(value or []) or None
    if topics is None:
        return None
    ns = options.namespace.rstrip('/')
    return [t if t.startswith('/') else f'{ns}/{t}' for t in topics]


def recording_start_params(sim_values: Dict[str, object], sets: List[str]) -> None:
    """Make the simulator wait for the recorder before its first state (in place).

    The recorder subscribes to a topic only once it has a publisher, so it cannot be ready
    before the nodes exist; what guarantees that the bag holds every sample is the simulator's
    start handshake. With ``--record``, unless ``--set`` gives them:

    - ``wait_subscribers`` is the configured value + 1 (the recorder is one more
      ``/joint_states`` subscriber), so the first state waits for the recorder;
    - ``start_settle`` is at least :data:`RECORD_START_SETTLE`.

    An explicit ``wait_subscribers`` below that count is kept, with a warning on stderr.

    Args:
        sim_values: ``almega_sim``'s merged parameters (modified).
        sets: The ``--set`` texts.
    """
    wait_default = _schema_default(P.SIM, 'wait_subscribers')
    explicit = _explicit(sets, P.SIM)
    base = int(sim_values.get('wait_subscribers', wait_default))
    if 'wait_subscribers' not in explicit:
        sim_values['wait_subscribers'] = base + 1
    elif base < wait_default + 1:
        print(f'bringup: warning: --record with almega_sim.wait_subscribers={base}: the '
              'simulator may start before the recorder subscribed to /joint_states and the '
              f'bag miss the first samples (with --record the default is '
              f'{wait_default + 1})', file=sys.stderr, flush=True)
    if 'start_settle' not in explicit:
        sim_values['start_settle'] = max(
            float(sim_values.get('start_settle', _schema_default(P.SIM, 'start_settle'))),
            RECORD_START_SETTLE)


def lockstep_record_gate(sim_values: Dict[str, object],
                         recorder_values: Dict[str, object]) -> None:
    """Make a lockstep run wait for the recorder too (in place): the recorder reports its
    progress every :data:`RECORD_PROGRESS_EVERY` states and the simulator gates on it
    (``lockstep_gates``), so the bag of a lockstep run is complete on a busy machine; its first
    progress waits until the simulator's gate matched (``progress_readers`` 1)."""
    gates = [g for g in sim_values.get('lockstep_gates', ['']) if g]
    if RECORDER_PROGRESS not in gates:
        gates.append(RECORDER_PROGRESS)
    sim_values['lockstep_gates'] = gates
    recorder_values['progress_every'] = RECORD_PROGRESS_EVERY
    # the first progress waits until the simulator's gate matched (nodes/lockstep.py)
    recorder_values['progress_readers'] = 1


def lockstep_readers(options: BringupOptions,
                     merged: Dict[str, dict]) -> Dict[str, Dict[str, int]]:
    """Return ``{node: {output: readers}}``: how many readers each lockstep writer must have
    matched before the first message of a session (the nodes' ``lockstep_readers``,
    :mod:`almega_fto_ros.nodes.lockstep`).

    The readers bringup starts or knows of, from the merged parameters: of the simulator's
    ``true_disturbance`` the recorder and bringup's :class:`~almega_fto_ros.system.watch.Watch`
    (always), of its ``clock`` and (a contact body) ``contact_*`` the recorder (``/joint_states``
    has ``wait_subscribers``); of
    ``effort_controller/commands`` the simulator (its ``command_topic``), the observer with
    ``torque_source: command``, the recorder; of ``fto_observer/external_joint_torques`` the
    simulator (``lockstep_wait_observer``), the controller when it needs the estimate
    (``compensate_disturbance``, the reflex), the recorder and bringup's status line (its
    :class:`~almega_fto_ros.system.watch.Watch`, unless ``--no-status``); of
    ``fto_observer/collision`` the controller with a reaction (``reaction.*``), the recorder
    and the status line; of the observer's ``external_torque`` and ``external_wrench`` the
    recorder. The recorder counts with ``--record`` (on the topics it records) or
    ``--peer-recorder``. Not counted: the live view (it subscribes while a client watches),
    the other host's status line (``--only``), a tool of the user's.

    Args:
        options: The run's options.
        merged: ``{node: {'ros__parameters': values}}`` of the three nodes.
    """
    ns = options.namespace.rstrip('/')
    sim, ctrl, obs = (merged[node]['ros__parameters'] for node in NODES)

    def value(values: dict, node: str, name: str):
        return values.get(name, _schema_default(node, name))

    def full(name: str) -> str:
        return name if name.startswith('/') else f'{ns}/{name}'
    recorded = recorder_topics(options)

    def recorder(topic: str) -> bool:
        return bool(options.record or options.peer_recorder) and (
            recorded is None or topic in recorded)
    status = not options.no_status
    commands, estimate, collision, torque, wrench = (full(f'{node}/{output}') for node, output in (
        (P.CONTROLLER, 'commands'), (P.OBSERVER, 'external_joint_torques'),
        (P.OBSERVER, 'collision'), (P.OBSERVER, 'external_torque'),
        (P.OBSERVER, 'external_wrench')))
    strategy = value(ctrl, P.CONTROLLER, 'reaction.strategy')
    wants_estimate = bool(value(ctrl, P.CONTROLLER, 'compensate_disturbance')) or \
        strategy == 'reflex'
    takes_flag = strategy != 'none' or bool(value(ctrl, P.CONTROLLER, 'reaction.service')) \
        or bool(value(ctrl, P.CONTROLLER, 'reaction.stop_topic'))
    contact = bool(value(sim, P.SIM, 'contact.enabled'))
    readers = {
        P.SIM: {
            'true_disturbance': (recorder(full(f'{P.SIM}/true_disturbance')), True),
            'clock': (recorder('/clock' if not ns else f'{ns}/clock'),),
            **{output: (recorder(full(f'{P.SIM}/{output}')),) for output in (
                'contact_wrench', 'contact_point', 'contact_penetration') if contact}},
        P.CONTROLLER: {'commands': (
            full(value(sim, P.SIM, 'command_topic')) == commands,
            value(obs, P.OBSERVER, 'torque_source') == 'command'
            and full(value(obs, P.OBSERVER, 'command_topic')) == commands,
            recorder(commands))},
        P.OBSERVER: {
            'external_joint_torques': (
                bool(value(sim, P.SIM, 'lockstep_wait_observer'))
                and full(value(sim, P.SIM, 'estimate_topic')) == estimate,
                wants_estimate and full(value(ctrl, P.CONTROLLER, 'estimate_topic')) == estimate,
                recorder(estimate), status),
            'external_torque': (recorder(torque),),
            'external_wrench': (recorder(wrench),),
            'collision': (
                takes_flag and full(value(ctrl, P.CONTROLLER, 'reaction.flag_topic')) == collision,
                recorder(collision), status)},
    }
    return {node: {output: sum(map(bool, who)) for output, who in outputs.items()}
            for node, outputs in readers.items()}


def recorder_params(options: BringupOptions, merged: Dict[str, dict], scenario: str,
                    system: str) -> Dict[str, object]:
    """Return the ``mcap_recorder`` parameters of a ``--record`` run.

    The bag is made self-describing: its ``almega_fto_ros`` Metadata record gets the keys of
    :data:`~almega_fto_ros.recording.run_config.METADATA_KEYS`, among them ``params_yaml``, the
    merged parameters of the three nodes exactly as they were given (ROS params-file YAML,
    :func:`~almega_fto_ros.recording.run_config.params_yaml`), from which ``report`` rebuilds
    the reference, the events and the primary observer (its reader:
    :func:`~almega_fto_ros.recording.run_config.run_parameters`).

    Args:
        options: The run's options.
        merged: ``{node: {'ros__parameters': values}}`` of the three nodes.
        scenario: The scenario file.
        system: The system params file.

    Returns:
        The recorder's parameters (``output``, ``overwrite``, ``discovery_period``,
        ``metadata`` as ``key=value`` strings).

    Raises:
        ParameterError: The output exists and ``--overwrite`` was not given.
    """
    path = Path(options.record)
    if path.is_dir():
        raise ParameterError('--record', str(path), 'a file path, not a directory')
    if path.exists() and not options.overwrite:
        raise ParameterError('--record', str(path), 'a path that does not exist yet '
                             '(or --overwrite)')
    blocking = next((p for p in path.parents if p.exists()), None)
    if blocking is not None and not blocking.is_dir():
        raise ParameterError('--record', str(path), f'a file in a directory ({blocking} is '
                             'not a directory)')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError('--record', str(path), 'a file in a directory that exists or can '
                             f'be created ({exc.strerror}: {exc.filename})') from None
    nodes = {node: merged[node] for node in NODES}
    sim = merged[P.SIM]['ros__parameters']
    observer = merged[P.OBSERVER]['ros__parameters'].get(
        'observer', _schema_default(P.OBSERVER, 'observer'))
    metadata = {
        'scenario': Path(scenario).stem,
        'scenario_file': str(scenario),
        'system_params_file': str(system),
        'mode': options.mode,
        'rate_hz': repr(float(sim.get('rate_hz', _schema_default(P.SIM, 'rate_hz')))),
        'duration': repr(float(options.duration)),
        'observer': str(observer),
        'params_yaml': params_yaml(nodes),
        'created_by': f'bringup (almega_fto_ros {__version__})',
    }
    return {'output': str(path), 'overwrite': bool(options.overwrite),
            'discovery_period': RECORD_DISCOVERY_PERIOD,
            'metadata': [f'{key}={value}' for key, value in metadata.items()]}


def check_paths(merged: Dict[str, dict]) -> None:
    """Refuse a ``urdf_path`` that is not a readable file, before any child starts.

    Args:
        merged: ``{node: {'ros__parameters': values}}`` of the nodes.

    Raises:
        ParameterError: Naming the node's parameter and the path.
    """
    for node, section in merged.items():
        path = section['ros__parameters'].get('urdf_path')
        if not path or section['ros__parameters'].get('robot_description'):
            continue  # robot_description wins over urdf_path (core.scenario.build_model)
        if not isinstance(path, str):
            raise ParameterError(f'{node}.urdf_path', path, 'a file path (string)')
        try:
            path = resolve_package_uri(path)
        except ScenarioError as exc:
            raise ParameterError(f'{node}.urdf_path', path, str(exc)) from None
        if not os.path.isfile(path) or not os.access(path, os.R_OK):
            why = 'no such file' if not os.path.exists(path) else 'not a readable file'
            raise ParameterError(f'{node}.urdf_path', path, f'a readable URDF file ({why})')


#: A ROS namespace: one or more ``/token`` (letters, digits, underscores; no leading digit).
NAMESPACE_RE = re.compile(r'^(/[A-Za-z_][A-Za-z0-9_]*)+$')


def live_params(options: BringupOptions) -> Dict[str, object]:
    """Return the ``live`` node's parameters of a ``--live`` run (port, host; discovery as
    fast as the recorder's under bringup).

    Raises:
        ParameterError: A port outside 0..65535.
    """
    if not 0 <= int(options.live) <= 65535:
        raise ParameterError('--live', options.live, 'a TCP port in 0..65535 (0: any free port)')
    return {'port': int(options.live), 'host': options.live_host,
            'discovery_period': RECORD_DISCOVERY_PERIOD}


def selected(options: BringupOptions, available: List[str]) -> List[str]:
    """Return the children a run starts: ``--only``'s names, or every available one.

    Args:
        options: The run's options (``only``: comma-separated node names, or None).
        available: The children this run can start, in start order.

    Raises:
        ParameterError: An unknown name, or one whose option is missing (``mcap_recorder``
            without ``--record``, ``live`` without ``--live``).
    """
    only = options.only
    if not only:
        return list(available)
    names = [n.strip() for n in only.split(',') if n.strip()]
    known = list(NODES) + [RECORDER[0], LIVE[0]]
    for name in names:
        if name not in known:
            raise ParameterError('--only', only, f'comma-separated names of {known}')
        if name not in available:
            option = '--record' if name == RECORDER[0] else '--live'
            raise ParameterError('--only', only, f'{name} only with {option}')
    if not names:
        raise ParameterError('--only', only, f'comma-separated names of {known}')
    for name, option in ((RECORDER[0], '--record'), (LIVE[0], '--live')):
        if name in available and name not in names:  # the option would do nothing
            raise ParameterError('--only', only, f'{name} among them with {option} (or no '
                                 f'{option} on this host)')
    return [n for n in available if n in names]


def check_namespace(namespace: str) -> str:
    """Return ``namespace`` absolute (``left_arm`` -> ``/left_arm``; '' stays '').

    Raises:
        ParameterError: If it is not a valid ROS namespace.
    """
    if not namespace or namespace == '/':
        return ''
    absolute = namespace if namespace.startswith('/') else '/' + namespace
    if not NAMESPACE_RE.match(absolute):
        raise ParameterError('--namespace', namespace, 'a ROS namespace such as /left_arm '
                             '(tokens of letters, digits and underscores, not starting with '
                             'a digit, separated by /)')
    return absolute


def child_commands(options: BringupOptions, workdir: str) -> Dict[str, List[str]]:
    """Return the command line of every child (writes an overrides file into workdir).

    ``options.only`` (``--only``) keeps a part of them (the other part runs on another host).
    With ``options.namespace`` every child runs in it (``-r __ns:=NS``, and ``/clock`` remapped
    to ``NS/clock`` so that two lockstep systems keep their own simulation time) and the
    params file's sections are the nodes' fully qualified names (``/left_arm/almega_sim``).
    """
    namespace = options.namespace
    system = options.system_file or str(config_path(SYSTEM_FILE))
    scenario = str(scenario_path(options.scenario))
    for extra in options.params_file:
        if not os.path.isfile(extra):
            raise ParameterError('--params-file', extra, 'an existing params file')
    per_node: Dict[str, Dict[str, object]] = {node: {} for node in NODES}
    rate = options.rate or (REALTIME_RATE if options.mode == 'realtime' else None)
    for node in NODES:
        per_node[node]['mode'] = options.mode
        if rate:
            per_node[node]['rate_hz'] = float(rate)
    if options.mode == 'lockstep' and options.duration:
        per_node[P.SIM]['duration'] = float(options.duration)
    extra: Dict[str, Dict[str, object]] = {RECORDER[0]: {}, LIVE[0]: {}}
    for text in options.set:
        node, name, value = parse_override(text, tuple(extra))
        if node in extra:  # the recorder's and the live view's own parameters
            extra[node][name] = value
            continue
        targets = NODES if node == '/**' else [node]
        for t in targets:
            per_node[t][name] = value
    for node, option in ((RECORDER[0], 'record'), (LIVE[0], 'live')):
        if extra[node] and getattr(options, option) is None:
            raise ParameterError('--set', f'{node}.{next(iter(extra[node]))}',
                                 f'{node} parameters only with --{option}')
    # One merged params file per run: rcl keeps a parameter's first value when a later params
    # file gives it another type (a per-joint list over a scalar), and `-p name:=value` loses
    # to params files here; merging ourselves gives "later wins" for every value.
    merged = {}
    for node in NODES:
        values = P.node_params([system, scenario, *options.params_file], node, per_node[node])
        merged[node] = {'ros__parameters': values}
    if options.mode == 'lockstep':
        # every output with every sample (the run waits for its consumers anyway): a lockstep
        # bag has one message per state on each per-sample topic
        merged[P.OBSERVER]['ros__parameters'].setdefault('output_rate_hz', 0.0)
    check_paths(merged)
    if options.mode == 'lockstep':
        # each lockstep writer holds its first message until it matched these readers: a
        # reader that sees the writer is not yet one the writer sees (nodes/lockstep.py)
        for node, counts in lockstep_readers(options, merged).items():
            if 'lockstep_readers' not in _explicit(options.set, node):
                merged[node]['ros__parameters']['lockstep_readers'] = [
                    f'{output}={n}' for output, n in counts.items() if n] or ['']
    if options.peer_recorder:
        # the recorder runs on another host (its own `bringup --only ... --record`): the
        # simulator waits for it exactly as for a local one
        recording_start_params(merged[P.SIM]['ros__parameters'], options.set)
        if options.mode == 'lockstep':
            lockstep_record_gate(merged[P.SIM]['ros__parameters'], {})
    if released_by_bringup(options):
        # released once the graph shows the recorder's subscriptions: the publishers have
        # matched them by then (start_settle_from_call), the peers' settle may be over
        merged[P.SIM]['ros__parameters']['start_paused'] = True
        if 'start_settle_from_call' not in _explicit(options.set, P.SIM):
            merged[P.SIM]['ros__parameters']['start_settle_from_call'] = False
    if options.record:
        # The recorder's own section (output, discovery, the self-describing metadata) goes
        # into the same file: a YAML string array carries multi-line values intact, a `-p`
        # argument would not (and loses to --params-file anyway).
        recording_start_params(merged[P.SIM]['ros__parameters'], options.set)
        merged[RECORDER[0]] = {'ros__parameters': {
            **recorder_params(options, merged, scenario, system), **extra[RECORDER[0]]}}
        if options.mode == 'lockstep':
            lockstep_record_gate(merged[P.SIM]['ros__parameters'],
                                 merged[RECORDER[0]]['ros__parameters'])
    if options.live is not None:
        merged[LIVE[0]] = {'ros__parameters': {**live_params(options), **extra[LIVE[0]]}}
    params_file = os.path.join(workdir, 'params.yaml')
    with open(params_file, 'w') as f:
        yaml.dump({f'{namespace}/{node}' if namespace else node: section
                   for node, section in merged.items()}, f, Dumper=P.NoAliasDumper)
    ros_args = ['--ros-args', '--params-file', params_file]
    if namespace:  # the whole system moves, its simulation time too (conversions.in_namespace)
        ros_args += ['-r', f'__ns:={namespace}', '-r', f'/clock:={namespace}/clock']
    modules = dict(NODES)
    if options.record:
        modules[RECORDER[0]] = RECORDER[1]
    if options.live is not None:
        modules[LIVE[0]] = LIVE[1]
    return {node: [sys.executable, '-m', modules[node], *ros_args]
            for node in selected(options, list(modules))}


__all__ = ['NAMESPACE_RE', 'check_namespace', 'LIVE', 'live_params', 'NODES', 'selected',
           'REALTIME_RATE', 'RECORDER',
           'RECORD_DISCOVERY_PERIOD', 'RECORD_PROGRESS_EVERY', 'RECORD_START_SETTLE',
           'RECORDER_PROGRESS', 'check_paths', 'child_commands', 'lockstep_readers',
           'lockstep_record_gate',
           'recorder_params', 'recorder_topics', 'recording_start_params',
           'released_by_bringup']
