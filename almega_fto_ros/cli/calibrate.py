"""``calibrate``: collision thresholds per joint from a contact-free recording.

On a contact-free motion the observer's residual is the phantom external torque (model error
and sensor noise). Its peak per joint over the recording, times a margin, is the contact
threshold; the collision threshold is a further factor above it
(:mod:`almega_fto_ros.offline.thresholds`)::

    contact_i   = max(margin * peak_i, floor)
    collision_i = collision_ratio * contact_i

The residual is taken over the whole recording by default (``--from 0``): the detector
runs from the first state, start-up transients included. (``--percentile P`` uses the P-th
percentile of |residual| instead of the peak, for long
recordings with rare outliers that a user accepts as false alarms.) The recording is replayed
exactly as ``replay`` does (same options: bag, topic, joints, configuration, scored part).
Writes a ROS 2 params file with the observer, its gains and the thresholds, which
``simulate``, ``bringup``, ``replay`` (``--params-file``) and ``fto_observer``
(``--ros-args --params-file``) load as they are. Thresholds are valid for the observer, gains
and model they were measured with: change one and calibrate again.

Example::

    calibrate free_motion.mcap --params-file out/ident/identified.yaml --out thresholds.yaml

Exit status: 0 on success; 2 on bad input (as ``replay``) or an existing output without
``--overwrite``.
"""

import argparse
import sys
from pathlib import Path
from typing import List, Optional

import yaml

from ..errors import ParameterError
from ..offline.replay import replay
from ..offline.thresholds import params_tree, thresholds
from .config import run_command
from .replay import add_stream_arguments, stream_options


def add_threshold_arguments(ap: argparse.ArgumentParser) -> None:
    """Add ``--margin``, ``--collision-ratio`` and ``--floor`` (calibrate and tune)."""
    ap.add_argument('--margin', type=float, default=1.5,
                    help='contact threshold = margin x residual peak (default 1.5)')
    ap.add_argument('--collision-ratio', type=float, default=1.5,
                    help='collision threshold = ratio x contact threshold (default 1.5)')
    ap.add_argument('--floor', type=float, default=0.5,
                    help='smallest contact threshold [N·m] (default 0.5)')


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='calibrate', description=__doc__.split('\n\n')[0])
    add_stream_arguments(ap, default_from='0')
    ap.add_argument('--observer', default='', help='observer form (default: configured)')
    add_threshold_arguments(ap)
    ap.add_argument('--percentile', type=float,
                    help='use this percentile of |residual| instead of the peak (e.g. 99.99)')
    ap.add_argument('--out', required=True, help='the params YAML to write')
    ap.add_argument('--overwrite', action='store_true', help='replace an existing --out')
    return ap.parse_args(argv)


def run(args: argparse.Namespace) -> int:
    """Calibrate; return the exit status."""
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise ParameterError('--out', str(out), 'a file that does not exist (or --overwrite)')
    rep = replay(stream_options(args))
    residual = rep.result.tau_hat[rep.scored]
    peak, contact, collision = thresholds(residual, args.margin, args.collision_ratio,
                                          args.floor, args.percentile)
    names = list(rep.stream.joint_names)
    which = 'peak' if args.percentile is None else f'p{args.percentile:g}'
    print(f'{rep.observer} over {len(residual)} contact-free states of {args.bag} '
          f'({rep.stream.t[rep.scored][0]:.2f}..{rep.stream.t[rep.scored][-1]:.2f} s)')
    print(f"{'joint':<16} {which + ' [N·m]':>12} {'contact [N·m]':>14} {'collision [N·m]':>16}")
    for j, name in enumerate(names):
        print(f'{name:<16} {peak[j]:12.4g} {contact[j]:14.4g} {collision[j]:16.4g}')
    tree = params_tree(rep, contact, collision)
    header = (f'# Collision thresholds by calibrate from {Path(args.bag).name}: {rep.observer}, '
              f'contact = max({args.margin:g} x {which}, {args.floor:g} N·m), collision = '
              f'{args.collision_ratio:g} x contact.\n# Residual {which} per joint [N·m]: '
              + ', '.join(f'{n} {p:.4g}' for n, p in zip(names, peak)) + '\n')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.partial')
    tmp.write_text(header + yaml.safe_dump(tree, sort_keys=False))
    tmp.replace(out)
    print(f'thresholds written to {out}')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('calibrate', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
