"""Identify: the inertias and friction of an arm from a contact-free recording (a bag).

The steps of the ``identify`` command, taking :class:`IdentifyOptions`:

1. :func:`read_inputs` reads the bag's joint states (q, q_dot and the effort as the joint
   torque) and settles the nominal model: the ``fto_observer`` parameters of the bag's own
   run configuration (``params_yaml``), then the options' params files, then their
   ``NODE.PARAM=VALUE`` overrides, the options' ``urdf``/``model``, ``joints``,
   ``base_frame`` and ``tool_frame`` winning over all (:func:`nominal_model`). Existing
   outputs are refused there, before any work, unless ``overwrite``.
2. :func:`fit` runs :func:`~almega_fto_ros.core.identification.identify` (the last
   ``holdout`` of the recording kept out of the fit) and the observer's residual before
   (nominal model) and after (identified model) on the holdout part
   (:func:`~almega_fto_ros.core.identification.observer_residual`); :func:`report` is its
   table as text.
3. :func:`write_results` writes ``DIR/<robot>_identified.urdf``
   (:func:`~almega_fto_ros.core.dynamics.urdf_io.urdf_with_inertials`) and
   ``DIR/identified.yaml``, a ROS 2 params file with the sections ``fto_observer`` and
   ``effort_controller`` (not ``almega_sim``: that is the plant), each with ``urdf_path``
   (the absolute path of the written URDF), ``joint_names``, ``base_frame``, ``tool_frame``
   and every ``friction.*`` parameter (:func:`params_document`). Both files are written to
   temporary names and renamed at the end: nothing half-written.

Inputs that cannot be used raise :class:`UsageError` (or the core's
:class:`~almega_fto_ros.errors.ParameterError`, ``ModelError``, ``IdentificationError``).
"""

import os
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import yaml

from ..core import params as P
from ..core.dynamics.model import RobotModel
from ..core.identification import (Identification, identify, observer_residual,
                                   ObserverResidual)
from ..core.scenario import build_model, observer_gains, overrides_from
from ..errors import AlmegaFtoError, ParameterError, ScenarioError
from ..recording.run_config import run_parameters
from ..recording.samples import JointStream, read_joint_stream
from ..resources import resolve_package_uri

#: Observers the residual can be reported for.
RESIDUAL_OBSERVERS = ('gmo', 'fto_momentum')
#: The params-file sections written (never the plant's ``almega_sim``).
SECTIONS = ('fto_observer', 'effort_controller')
#: Name of the params file written.
PARAMS_FILE = 'identified.yaml'


class UsageError(AlmegaFtoError):
    """An input of the identification that cannot be used: no nominal model, joints the bag
    lacks, an output that exists or cannot be written (the command reports it as
    ``identify: error: ...``)."""


@dataclass
class IdentifyOptions:
    """What to identify from and where to write it (the options of ``identify``).

    Attributes:
        bag: The recording: an MCAP bag (file or rosbag2 directory).
        out: Output directory.
        topic: The JointState topic.
        joints: Actuated joints, base to tip (empty: the nominal model's, else the bag's).
        model: Packaged nominal model (e.g. ``almega16_3axis``); exclusive with ``urdf``.
        urdf: Nominal model from a URDF file (a path or ``package://`` URI).
        base_frame: Base frame link (None: ``base_link``, or the parameters' with the model
            from them).
        tool_frame: Tool frame link (None: ``tool0``, or the parameters' with the model from
            them).
        holdout: Fraction of the recording (its end) kept out of the fit, in (0, 0.9] [-].
        params_file: Params files (ROS 2 format) whose ``fto_observer`` and ``/**``
            parameters give the nominal model, layered over the bag's own (later wins).
        set: ``NODE.PARAM=VALUE`` overrides (YAML values), applied after the files.
        observer: Observer whose residual is reported (:data:`RESIDUAL_OBSERVERS`).
        overwrite: Replace existing output files.
    """

    bag: str
    out: str
    topic: str = '/joint_states'
    joints: List[str] = field(default_factory=list)
    model: Optional[str] = None
    urdf: Optional[str] = None
    base_frame: Optional[str] = None
    tool_frame: Optional[str] = None
    holdout: float = 0.3
    params_file: List[str] = field(default_factory=list)
    set: List[str] = field(default_factory=list)
    observer: str = 'gmo'
    overwrite: bool = False


@dataclass
class IdentifyInputs:
    """A recording and the nominal model it is identified against.

    Attributes:
        options: The options.
        stream: The bag's joint states.
        model: The nominal model.
        source: Where the nominal model came from (printed).
        observer_values: The completed ``fto_observer`` parameters (None: none given).
        t: Stamps [s], shape (N,).
        q: Joint positions in the model's joint order [rad], shape (N, n).
        v: Joint velocities [rad/s], shape (N, n).
        tau: Joint torques (the effort) [N·m], shape (N, n).
        urdf_path: The URDF to write.
        params_path: The params file to write.
    """

    options: IdentifyOptions
    stream: JointStream
    model: RobotModel
    source: str
    observer_values: Optional[dict]
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    urdf_path: Path
    params_path: Path


@dataclass
class IdentifyRun:
    """An identification and the observer's residuals it is judged by.

    Attributes:
        inputs: What it was identified from.
        result: The identification.
        seconds: Wall time of the identification [s].
        gains: The observer's gains used for the residuals.
        before: The observer's residual with the nominal model on the holdout.
        after: The same with the identified model.
    """

    inputs: IdentifyInputs
    result: Identification
    seconds: float
    gains: dict
    before: ObserverResidual
    after: ObserverResidual


def _observer_values(recorded: Optional[Dict[str, dict]], files: List[str] = (),
                     sets: List[str] = ()) -> Optional[dict]:
    """Return the completed ``fto_observer`` parameters of the bag (``recorded``:
    :func:`~almega_fto_ros.recording.run_config.run_parameters`), the params files and the
    ``--set`` overrides (later wins), or None if none of them gives any.

    Raises:
        ScenarioError: A params file that does not exist or cannot be read.
        ParameterError: A ``--set`` that is not ``node.param=value``, or an invalid value.
    """
    values = dict((recorded or {}).get(P.OBSERVER, {}))
    for path in files:
        if not Path(path).is_file():
            raise ScenarioError(f'params file {path} does not exist')
    values.update(P.node_params(list(files), P.OBSERVER))
    overrides = overrides_from(sets)
    values.update(overrides.get('/**', {}))
    values.update(overrides.get(P.OBSERVER, {}))
    if not values:
        return None
    known = {s.name for s in P.SCHEMA[P.OBSERVER]}
    return P.with_defaults(P.OBSERVER, {k: v for k, v in values.items() if k in known})


def nominal_model(options: IdentifyOptions, bag_joints: List[str],
                  observer_values: Optional[dict]) -> Tuple[RobotModel, str]:
    """Return (nominal model, where it came from) per the options or the bag.

    Raises:
        UsageError: If no source gives a model (no model/urdf and no usable parameters).
        ModelError, ParameterError: From loading the model.
    """
    joints = list(options.joints)
    from_bag = not (options.urdf or options.model)
    frames = {'base_frame': 'base_link', 'tool_frame': 'tool0'}
    configured = bool(options.params_file or options.set)
    if (from_bag or configured) and observer_values is not None:
        frames = dict(base_frame=observer_values['base_frame'],
                      tool_frame=observer_values['tool_frame'])
    if options.base_frame:
        frames['base_frame'] = options.base_frame
    if options.tool_frame:
        frames['tool_frame'] = options.tool_frame
    if options.urdf:
        return (RobotModel.from_urdf_file(resolve_package_uri(options.urdf),
                                          joints or bag_joints, **frames),
                f'URDF {options.urdf}')
    if options.model:
        return (RobotModel.from_name(options.model, joints or None, **frames),
                f'packaged model {options.model}')
    if observer_values is None:
        raise UsageError('the bag carries no nominal model (no params_yaml metadata with '
                         'fto_observer parameters): give it with --params-file FILE or --set '
                         '/**.urdf_path=URDF (or the shorthands --urdf, --model)')
    values = dict(observer_values, **frames)
    if joints:
        values['joint_names'] = joints
    try:
        model = build_model(values)
    except AlmegaFtoError as exc:
        raise UsageError(f'the parameters do not give a model ({exc}): give it with '
                         '--params-file FILE or --set /**.urdf_path=URDF (or --urdf, --model)'
                         ) from None
    source = values['urdf_path'] or values['model']
    return model, f'the parameters ({source})'


def robot_name(urdf_xml: str) -> str:
    """Return the URDF's robot name (``robot`` if it has none)."""
    try:
        name = ET.fromstring(urdf_xml.encode('utf-8')).get('name') or 'robot'
    except ET.ParseError:
        name = 'robot'
    return ''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)


def params_document(result: Identification, urdf_path: Path) -> dict:
    """Return the params-file tree of the identified model (module docstring)."""
    model = result.model
    friction = {}
    for key, value in model.friction.to_params().items():
        friction[key.split('.', 1)[1]] = value
    body = {
        'robot_description': '',
        'urdf_path': str(urdf_path),
        'joint_names': list(model.joint_names),
        'base_frame': model.base_frame,
        'tool_frame': model.tool_frame,
        'friction': friction,
    }
    return {section: {'ros__parameters': body} for section in SECTIONS}


def _yaml_text(result: Identification, urdf_path: Path, bag: str) -> str:
    """Return the params file's text: a provenance header and the sections."""
    header = [f'# Identified by almega_fto_ros identify from {bag}',
              f'# ({time.strftime("%Y-%m-%d %H:%M:%S")}): {result.rank} base parameters, '
              f'condition number {result.condition:.4g}; friction model '
              f'{result.friction_model}.',
              '# Layer it after the system params file (fto_observer and effort_controller '
              'only;',
              '# the plant, almega_sim, keeps its own). robot_description is cleared so that '
              'urdf_path applies.']
    doc = params_document(result, urdf_path)
    return '\n'.join(header) + '\n' + yaml.dump(doc, Dumper=P.NoAliasDumper, sort_keys=False,
                                                default_flow_style=None, width=99)


def output_paths(out_dir: Path, robot: str) -> Tuple[Path, Path]:
    """Return (URDF path, params path) in ``out_dir``."""
    return out_dir / f'{robot}_identified.urdf', out_dir / PARAMS_FILE


def check_outputs(paths, overwrite: bool) -> None:
    """Raise UsageError if an output exists and ``overwrite`` is not given."""
    existing = [str(p) for p in paths if p.exists()]
    if existing and not overwrite:
        raise UsageError(f'{", ".join(existing)} exist(s); use --overwrite to replace')


def write_outputs(files: Dict[Path, str]) -> None:
    """Write each text to a temporary file next to its path, then rename them all.

    Raises:
        UsageError: If a file cannot be written (nothing is left half-written).
    """
    temps = []
    umask = os.umask(0)
    os.umask(umask)
    try:
        for path, text in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', dir=path.parent)
            temps.append(tmp)
            with os.fdopen(fd, 'w', encoding='utf-8') as handle:
                handle.write(text)
            os.chmod(tmp, 0o666 & ~umask)      # mkstemp's 0600 -> what open() would give
        for (path, _), tmp in zip(files.items(), temps):
            os.replace(tmp, path)
    except OSError as exc:
        for tmp in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise UsageError(f'cannot write {exc.filename or "the outputs"}: '
                         f'{exc.strerror or exc}') from None


def _observer_gains(name: str, observer_values: Optional[dict]) -> dict:
    """Return the observer's gains: the bag's fto_observer values, else the defaults."""
    if observer_values is not None:
        return observer_gains(observer_values, name)
    return {'K0': 100.0} if name == 'gmo' else {}


def read_arm_recording(options) -> tuple:
    """Read the joint states of a recording and settle the arm's nominal model: the steps
    ``identify`` and ``payload`` share.

    Args:
        options: The command's options (``bag``, ``topic``, ``joints``, ``params_file``,
            ``set``, ``model``, ``urdf``, ...: :class:`IdentifyOptions` or the payload's).

    Returns:
        ``(stream, model, source, observer_values, cols)``: the joint stream, the nominal
        :class:`RobotModel` and where it came from, the observer's parameter values (None when
        the recording has none and a model was named), and the stream's column of each of the
        model's joints.

    Raises:
        UsageError: No nominal model, or joints the bag lacks.
        AlmegaFtoError: A bag that cannot be read, a params file that does not exist.
    """
    stream = read_joint_stream(options.bag, topic=options.topic,
                               joints=list(options.joints) or None, torque='effort')
    recorded = run_parameters(stream.metadata, options.bag)
    try:
        observer_values = _observer_values(recorded, options.params_file, options.set)
    except AlmegaFtoError:
        if not (options.model or options.urdf) or options.params_file or options.set:
            raise
        observer_values = None
    model, source = nominal_model(options, list(stream.joint_names), observer_values)
    names = list(stream.joint_names)
    missing = [j for j in model.joint_names if j not in names]
    if missing:
        raise UsageError(f'topic {options.topic} of {options.bag} has no joint(s) {missing} '
                         f'(it has {names})')
    return stream, model, source, observer_values, [names.index(j) for j in model.joint_names]


def read_inputs(options: IdentifyOptions) -> IdentifyInputs:
    """Read the recording and settle the nominal model and the outputs (step 1 of the module
    docstring).

    Raises:
        ParameterError: A holdout outside (0, 0.9], or an invalid parameter value.
        UsageError: An output directory that is a file, no nominal model, joints the bag
            lacks, or an existing output without ``overwrite``.
        AlmegaFtoError: A bag that cannot be read, a params file that does not exist.
    """
    if not (0.0 <= options.holdout <= 0.9):
        raise ParameterError('--holdout', options.holdout, 'a fraction in [0, 0.9]')
    if options.holdout == 0.0:
        raise ParameterError('--holdout', options.holdout,
                             'a fraction > 0 (the residuals are reported on the holdout)')
    out_dir = Path(options.out).resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f'--out {options.out} is not a directory')
    stream, model, source, observer_values, cols = read_arm_recording(options)
    t = np.asarray(stream.t, dtype=float)
    q, v, tau = (np.asarray(x, dtype=float)[:, cols]
                 for x in (stream.q, stream.v, stream.effort))
    urdf_path, params_path = output_paths(out_dir, robot_name(model.urdf_xml))
    check_outputs((urdf_path, params_path), options.overwrite)
    return IdentifyInputs(options=options, stream=stream, model=model, source=source,
                          observer_values=observer_values, t=t, q=q, v=v, tau=tau,
                          urdf_path=urdf_path, params_path=params_path)


def fit(inputs: IdentifyInputs) -> IdentifyRun:
    """Identify the model and the observer's residuals before and after (step 2).

    Raises:
        IdentificationError: A too short or not exciting recording, or no feasible fit.
    """
    x = inputs
    observer = x.options.observer
    clock = time.perf_counter()
    result = identify(x.model, x.t, x.q, x.v, x.tau, holdout=x.options.holdout)
    seconds = time.perf_counter() - clock
    gains = _observer_gains(observer, x.observer_values)
    before = observer_residual(x.model, x.t, x.q, x.v, x.tau, observer,
                               t_from=result.t_split, **gains)
    after = observer_residual(result.model, x.t, x.q, x.v, x.tau, observer,
                              t_from=result.t_split, **gains)
    return IdentifyRun(inputs=x, result=result, seconds=seconds, gains=gains, before=before,
                       after=after)


def report(result: Identification, before, after, observer: str, gains: dict) -> str:
    """Return the table of the residuals before and after, per joint, as text."""
    gain_text = ', '.join(f'{k} = {np.asarray(v).ravel()[0]:g}' for k, v in gains.items())
    pairs = zip(result.model.joint_names, result.friction_per_joint)
    best = ', '.join(f'{j} {m}' for j, m in pairs)
    lines = [f'base parameters: {result.rank}; condition number {result.condition:.4g} '
             f'(with the friction columns {result.condition_with_friction:.4g})',
             f'friction model (written for every joint): {result.friction_model}; each '
             f'joint on its own fits best: {best}',
             f'residual RMS on the holdout (t >= {result.t_split:.3f} s) [N·m]: inverse '
             f'dynamics, and the {observer} estimate ({gain_text or "default gains"})',
             f'  {"joint":24s} {"ID before":>10s} {"ID after":>10s} {"obs before":>11s} '
             f'{"obs after":>10s} {"ratio":>7s}']
    for i, j in enumerate(result.model.joint_names):
        ratio = before.rms[i] / after.rms[i] if after.rms[i] > 0 else float('inf')
        lines.append(f'  {j:24s} {result.rms_holdout_nominal[i]:10.4g} '
                     f'{result.rms_holdout[i]:10.4g} {before.rms[i]:11.4g} '
                     f'{after.rms[i]:10.4g} {ratio:6.1f}x')
    return '\n'.join(lines)


def write_results(run: IdentifyRun) -> Tuple[Path, Path]:
    """Write the identified URDF and params file (step 3); return their paths.

    Raises:
        UsageError: If a file cannot be written (nothing is left half-written).
    """
    x = run.inputs
    write_outputs({x.urdf_path: run.result.urdf_xml,
                   x.params_path: _yaml_text(run.result, x.urdf_path, str(x.options.bag))})
    return x.urdf_path, x.params_path
