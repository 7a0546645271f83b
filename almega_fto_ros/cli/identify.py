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
``--joints``, ``--base-frame``, ``--tool-frame`` winning over all
(:mod:`almega_fto_ros.offline.identify`); runs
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
import sys
from typing import List, Optional

from ..offline.identify import (fit, IdentifyOptions, read_inputs, report, RESIDUAL_OBSERVERS,
                                write_results)
from .config import run_command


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


def options(args: argparse.Namespace) -> IdentifyOptions:
    """Return the identification's options of a parsed command line."""
    return IdentifyOptions(
        bag=args.bag, out=args.out, topic=args.topic, joints=_joint_list(args.joints),
        model=args.model, urdf=args.urdf, base_frame=args.base_frame,
        tool_frame=args.tool_frame, holdout=args.holdout, params_file=list(args.params_file),
        set=list(args.set), observer=args.observer, overwrite=args.overwrite)


def run(args: argparse.Namespace) -> int:
    """Run the identification described by ``args``; return the exit status."""
    inputs = read_inputs(options(args))
    t, model = inputs.t, inputs.model
    skipped = getattr(inputs.stream, 'skipped', {}) or {}
    print(f'bag {args.bag}: {args.topic}, {t.size} states over {t[-1] - t[0]:.3g} s'
          + (f' (skipped: {", ".join(f"{k} {n}" for k, n in skipped.items())})'
             if skipped else ''))
    print(f'nominal model: {inputs.source}; joints {list(model.joint_names)}')
    done = fit(inputs)
    print(report(done.result, done.before, done.after, args.observer, done.gains))
    for warning in done.result.warnings:
        print(f'note: {warning}')
    urdf_path, params_path = write_results(done)
    print(f'identified in {done.seconds:.1f} s; wrote {urdf_path} and {params_path}')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('identify', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
