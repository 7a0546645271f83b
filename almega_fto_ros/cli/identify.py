"""``identify``: the inertias and friction of an arm from a contact-free recording (a bag).

Examples::

    python -m almega_fto_ros.cli.identify run.mcap --out out/ident --model almega16_3axis
    python -m almega_fto_ros.cli.identify run.mcap --out out/ident \\
        --set /**.urdf_path=panda.urdf --set /**.tool_frame=panda_link8
    python -m almega_fto_ros.cli.identify run.mcap --out out/ident \\
        --urdf panda.urdf --joints panda_joint1,...,panda_joint7 --tool-frame panda_hand_tcp

Reads the joint states of the bag (``--topic``, default ``/joint_states``: q, q_dot and the
effort as the joint torque), takes the nominal model from the ``fto_observer`` parameters: the
bag's own (``params_yaml`` metadata, as ``bringup --record`` and the offline runs write it),
then ``--params-file`` files, then ``--set`` (as every other command takes them; a foreign
bag needs the model and the joints there), the shorthands ``--urdf``/``--model``,
``--joints``, ``--base-frame``, ``--tool-frame`` winning over all; runs
:func:`~almega_fto_ros.core.identification.identify` (the last ``--holdout`` of the recording
is kept out of the fit), and prints the
rank and condition number, the friction models, and the residual before (nominal model) and
after (identified model) on the holdout part: of the inverse dynamics, and of the observer
(``--observer``, the "phantom torque" it estimates on contact-free data).

Writes ``DIR/<robot>_identified.urdf`` (:func:`~almega_fto_ros.core.dynamics.urdf_io.
urdf_with_inertials`) and ``DIR/identified.yaml``, a ROS 2 params file with the sections
``fto_observer`` and ``effort_controller`` (not ``almega_sim``: that is the plant), each with
``urdf_path`` (the absolute path of the written URDF), ``joint_names``, ``base_frame``,
``tool_frame`` and every ``friction.*`` parameter; layer it after the system params file.
Both files are written to temporary names and renamed at the end: nothing half-written.

Exit status: 0 on success; 2 on bad input (a bag without the topic or the joints, a too short
or not exciting recording, no feasible fit, an existing output without ``--overwrite``), with
a one-line ``identify: error: ...`` on stderr.
"""

import argparse
import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import yaml

from ..errors import AlmegaFtoError, ParameterError
from ..core.params import NoAliasDumper
from ..core.identification import Identification, identify, observer_residual
from .config import run_command

#: Observers the residual can be reported for.
RESIDUAL_OBSERVERS = ('gmo', 'fto_momentum')
#: The params-file sections written (never the plant's ``almega_sim``).
SECTIONS = ('fto_observer', 'effort_controller')
#: Name of the params file written.
PARAMS_FILE = 'identified.yaml'


class UsageError(AlmegaFtoError):
    """A command-line input that cannot be used (reported as ``identify: error: ...``)."""


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='identify', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', help='the recording: an MCAP bag (file or rosbag2 directory)')
    ap.add_argument('--out', required=True, metavar='DIR', help='output directory')
    ap.add_argument('--topic', default='/joint_states', help='joint-state topic')
    ap.add_argument('--joints', default='',
                    help='comma-separated actuated joints, base to tip (default: the nominal '
                         "model's, else the bag's)")
    src = ap.add_mutually_exclusive_group()
    src.add_argument('--model', help='packaged nominal model (e.g. almega16_3axis)')
    src.add_argument('--urdf', help='nominal model from a URDF file')
    ap.add_argument('--tool-frame', default=None,
                    help="tool frame link (default: tool0, or the bag parameters' with the "
                         'model from the bag)')
    ap.add_argument('--base-frame', default=None,
                    help="base frame link (default: base_link, or the bag parameters' with the "
                         'model from the bag)')
    ap.add_argument('--holdout', type=float, default=0.3,
                    help='fraction of the recording (its end) kept out of the fit')
    ap.add_argument('--params-file', action='append', default=[], metavar='FILE',
                    help='params file (ROS 2 format) whose fto_observer and /** parameters give '
                         'the nominal model (urdf_path, robot_description or model, '
                         'joint_names, base_frame, tool_frame, friction.*), layered over the '
                         "bag's own parameters (repeatable; later wins)")
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a parameter (YAML value) after the files, as the other '
                         'commands take it, e.g. /**.urdf_path=my_arm.urdf or '
                         '/**.tool_frame=flange; --model, --urdf, --joints, --base-frame and '
                         '--tool-frame are shorthands that win over both')
    ap.add_argument('--observer', default='gmo', choices=RESIDUAL_OBSERVERS,
                    help='observer whose residual is reported (gmo: K0 = 100 /s unless the '
                         'bag parameters set it)')
    ap.add_argument('--overwrite', action='store_true', help='replace existing output files')
    return ap.parse_args(argv)


def _joint_list(text: str) -> List[str]:
    """Return the joints of a comma-separated list (empty for '')."""
    return [j.strip() for j in text.split(',') if j.strip()]


def _observer_values(recorded: Optional[Dict[str, dict]], files: List[str] = (),
                     sets: List[str] = ()) -> Optional[dict]:
    """Return the completed ``fto_observer`` parameters of the bag (``recorded``:
    :func:`~almega_fto_ros.recording.run_config.run_parameters`), the params files and the
    ``--set`` overrides (later wins), or None if none of them gives any.

    Raises:
        ScenarioError: A params file that does not exist or cannot be read.
        ParameterError: A ``--set`` that is not ``node.param=value``, or an invalid value.
    """
    from ..core import params as P
    from ..errors import ScenarioError
    from ..core.scenario import overrides_from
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


def nominal_model(args: argparse.Namespace, bag_joints: List[str],
                  observer_values: Optional[dict]):
    """Return (nominal model, where it came from) per the command line or the bag.

    Raises:
        UsageError: If no source gives a model (no --model/--urdf and no usable params_yaml).
        ModelError, ParameterError: From loading the model.
    """
    from ..core.dynamics.model import RobotModel
    joints = _joint_list(args.joints)
    from_bag = not (args.urdf or args.model)
    frames = {'base_frame': 'base_link', 'tool_frame': 'tool0'}
    configured = bool(getattr(args, 'params_file', None) or getattr(args, 'set', None))
    if (from_bag or configured) and observer_values is not None:
        frames = dict(base_frame=observer_values['base_frame'],
                      tool_frame=observer_values['tool_frame'])
    if args.base_frame:
        frames['base_frame'] = args.base_frame
    if args.tool_frame:
        frames['tool_frame'] = args.tool_frame
    if args.urdf:
        from ..resources import resolve_package_uri
        return (RobotModel.from_urdf_file(resolve_package_uri(args.urdf), joints or bag_joints,
                                          **frames),
                f'URDF {args.urdf}')
    if args.model:
        return (RobotModel.from_name(args.model, joints or None, **frames),
                f'packaged model {args.model}')
    if observer_values is None:
        raise UsageError('the bag carries no nominal model (no params_yaml metadata with '
                         'fto_observer parameters): give it with --params-file FILE or --set '
                         '/**.urdf_path=URDF (or the shorthands --urdf, --model)')
    from ..core.scenario import build_model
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
    return '\n'.join(header) + '\n' + yaml.dump(doc, Dumper=NoAliasDumper, sort_keys=False,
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
        from ..core.scenario import observer_gains
        return observer_gains(observer_values, name)
    return {'K0': 100.0} if name == 'gmo' else {}


def report(result: Identification, before, after, observer: str, gains: dict) -> str:
    """Return the printed table of the residuals before and after, per joint."""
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


def run(args: argparse.Namespace) -> int:
    """Run the identification described by ``args``; return the exit status."""
    from ..recording.run_config import run_parameters
    from ..recording.samples import read_joint_stream
    if not (0.0 <= args.holdout <= 0.9):
        raise ParameterError('--holdout', args.holdout, 'a fraction in [0, 0.9]')
    if args.holdout == 0.0:
        raise ParameterError('--holdout', args.holdout,
                             'a fraction > 0 (the residuals are reported on the holdout)')
    out_dir = Path(args.out).resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f'--out {args.out} is not a directory')
    joints = _joint_list(args.joints)
    stream = read_joint_stream(args.bag, topic=args.topic, joints=joints or None,
                               torque='effort')
    recorded = run_parameters(stream.metadata, args.bag)
    try:
        observer_values = _observer_values(recorded, args.params_file, args.set)
    except AlmegaFtoError:
        if not (args.model or args.urdf) or args.params_file or args.set:
            raise
        observer_values = None
    model, source = nominal_model(args, list(stream.joint_names), observer_values)
    names = list(stream.joint_names)
    missing = [j for j in model.joint_names if j not in names]
    if missing:
        raise UsageError(f'topic {args.topic} of {args.bag} has no joint(s) {missing} (it has '
                         f'{names})')
    cols = [names.index(j) for j in model.joint_names]
    t = np.asarray(stream.t, dtype=float)
    q, v, tau = (np.asarray(x, dtype=float)[:, cols]
                 for x in (stream.q, stream.v, stream.effort))
    urdf_path, params_path = output_paths(out_dir, robot_name(model.urdf_xml))
    check_outputs((urdf_path, params_path), args.overwrite)
    skipped = getattr(stream, 'skipped', {}) or {}
    print(f'bag {args.bag}: {args.topic}, {t.size} states over {t[-1] - t[0]:.3g} s'
          + (f' (skipped: {", ".join(f"{k} {n}" for k, n in skipped.items())})'
             if skipped else ''))
    print(f'nominal model: {source}; joints {list(model.joint_names)}')
    clock = time.perf_counter()
    result = identify(model, t, q, v, tau, holdout=args.holdout)
    seconds = time.perf_counter() - clock
    gains = _observer_gains(args.observer, observer_values)
    before = observer_residual(model, t, q, v, tau, args.observer, t_from=result.t_split,
                               **gains)
    after = observer_residual(result.model, t, q, v, tau, args.observer,
                              t_from=result.t_split, **gains)
    print(report(result, before, after, args.observer, gains))
    for warning in result.warnings:
        print(f'note: {warning}')
    write_outputs({urdf_path: result.urdf_xml,
                   params_path: _yaml_text(result, urdf_path, str(args.bag))})
    print(f'identified in {seconds:.1f} s; wrote {urdf_path} and {params_path}')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('identify', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
