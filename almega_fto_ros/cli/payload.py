"""``payload``: the mass, centre of mass and inertia of a part held during a recording.

Examples::

    almega-fto payload run.mcap --params-file out/ident/identified.yaml --start 20s \\
        --end 50s --out payload.yaml
    almega-fto payload franka.mcap --urdf panda.urdf --joints panda_joint1,...,panda_joint7 \\
        --tool-frame panda_hand_tcp --out payload.yaml --json payload.json

Reads the joint states of the bag (``--topic``: q, q_dot and the effort as the joint torque)
between ``--start`` and ``--end`` (``12s``, ``1500ms``, ``70%``; default the whole
recording), takes the arm's model as ``identify`` takes its nominal one (the bag's own
``fto_observer`` parameters, then ``--params-file`` files: give the ``identified.yaml`` of
``identify``, then ``--set``; ``--urdf``/``--model`` and the frame options win), subtracts
the arm's torque (inertias and friction) from the measured one and fits the 10 inertial
parameters of a body at ``tool_frame`` to the rest
(:mod:`almega_fto_ros.core.identification.payload_fit`): weighted least squares over the
directions the motion determines, then the physically consistent fit (mass > 0, inertia
positive definite within the triangle inequalities). A declared ``payload.*`` of the
parameters is the prior of what the motion does not determine. Prints the values, their
standard deviations and what is not determined.

Writes ``--out FILE``, a ROS 2 params file with ``payload.mass``, ``payload.com`` and
``payload.inertia`` for ``fto_observer`` and ``effort_controller``; layer it after the arm's
params file for ``replay``, ``calibrate`` and the nodes. ``--json FILE`` also writes the
estimate with its uncertainty.

Exit status: 0 on success; 2 on bad input (a bag without the topic or the joints, no model,
a too short segment, a motion that does not determine the mass, an existing output without
``--overwrite``), with a one-line ``payload: error: ...`` on stderr.
"""

import argparse
import sys
from typing import List, Optional

from ..offline.payload import fit, PayloadOptions, read_inputs, write_results
from ..core.identification.payload_fit import describe
from .config import run_command
from .identify import _joint_list


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='payload', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', help='the recording: an MCAP bag (file or rosbag2 directory)')
    ap.add_argument('--out', required=True, metavar='FILE', help='params file to write')
    ap.add_argument('--start', default='', help="start of the segment: '12s', '1500ms' or "
                    "'70%%' (default: the recording's)")
    ap.add_argument('--end', default='', help="end of the segment (default: the recording's)")
    ap.add_argument('--topic', default='/joint_states', help='joint-state topic')
    ap.add_argument('--joints', default='',
                    help="comma-separated actuated joints, base to tip (default: the model's)")
    src = ap.add_mutually_exclusive_group()
    src.add_argument('--model', help='packaged arm model (e.g. almega16_3axis)')
    src.add_argument('--urdf', help='arm model from a URDF file')
    ap.add_argument('--tool-frame', default=None, help='the link the payload is fixed to')
    ap.add_argument('--base-frame', default=None, help='base frame link')
    ap.add_argument('--params-file', action='append', default=[], metavar='FILE',
                    help="params file giving the arm's model (the identified.yaml of "
                         'identify), repeatable, later wins')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a parameter (YAML value) after the files')
    ap.add_argument('--cutoff', type=float, default=20.0,
                    help='cut-off of the zero-phase filter [Hz]')
    ap.add_argument('--json', default='', metavar='FILE', help='also write the estimate as JSON')
    ap.add_argument('--overwrite', action='store_true', help='replace existing output files')
    return ap.parse_args(argv)


def options(args: argparse.Namespace) -> PayloadOptions:
    """Return the fit's options of a parsed command line."""
    return PayloadOptions(
        bag=args.bag, out=args.out, topic=args.topic, start=args.start, end=args.end,
        joints=_joint_list(args.joints), model=args.model, urdf=args.urdf,
        base_frame=args.base_frame, tool_frame=args.tool_frame,
        params_file=list(args.params_file), set=list(args.set), cutoff=args.cutoff,
        json=args.json, overwrite=args.overwrite)


def run(args: argparse.Namespace) -> int:
    """Fit the payload described by ``args``; return the exit status."""
    inputs = read_inputs(options(args))
    t = inputs.t
    print(f'bag {args.bag}: {args.topic}, {t.size} states from {t[0]:.3f} to {t[-1]:.3f} s'
          + (f' (skipped: {", ".join(f"{k} {n}" for k, n in inputs.skipped.items())})'
             if inputs.skipped else ''))
    print(f"arm model: {inputs.source}; joints {list(inputs.model.joint_names)}; payload at "
          f'{inputs.model.tool_frame}')
    est = fit(inputs)
    print(describe(est))
    print(f'{est.poses} data rows; condition number {est.condition:.4g}; residual RMS per joint '
          f"[N·m] {', '.join(f'{r:.3g}' for r in est.rms)}")
    paths = write_results(inputs, est)
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('payload', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
