"""``replay``: any observer and the collision detector over the joint states of a recorded bag.

The bag is a rosbag2 MCAP (``bringup --record``, ``simulate --out run.mcap``, ``ros2 bag
record -s mcap`` on any robot). Its JointState messages (``--topic``, mapped by joint name)
go through the same pipeline as ``fto_observer`` (:mod:`almega_fto_ros.core.estimation.stream`):
the step h from the stamps, gaps bridged up to ``max_gap`` seconds, restarts detected, the effort
converted with ``effort_scale``/``effort_offset``. So replaying a bag gives exactly what
``fto_observer`` publishes for the same messages.

Configuration (as ``simulate``): ``--scenario``, ``--params-file`` (repeatable, e.g. the output
of ``identify`` and ``calibrate``), ``--set NODE.PARAM=VALUE``. Without ``--scenario`` the
bag's own parameters are used when it carries them (bags of ``bringup --record`` and
``simulate --out``), else the packaged ``any_arm`` scenario (the system file's defaults,
which fit any number of joints: no friction, no thresholds). The observer's nominal rate (the
on-grid step rule and gap counting) is ``--rate``, by default the median step of the stamps
rounded to 1 Hz.

Printed (and written with ``--json FILE``), over the scored part (``--from``/``--to``): per
joint the residual's RMS, max and 99.9th percentile (the phantom torque when the motion is
contact-free), and, when the bag has the ground truth (our simulator's
``/almega_sim/true_disturbance``), the estimation error ``tau_hat - tau_d``. ``--out BAG``
writes the estimates as the observer's topics; ``--plot DIR`` writes figures.

Examples::

    replay run.mcap
    replay franka.mcap --params-file panda.yaml --set fto_observer.observer=gmo --from 70%
    replay run.mcap --params-file out/ident/identified.yaml --json residual.json

Exit status: 0 on success; 2 on bad input (no such bag, topic or joints, bad parameters).
"""

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from ..core.estimation.kernel import describe as describe_kernel
from ..errors import ParameterError
from ..offline.replay import figures, plot, replay, ReplayOptions, tables, write_estimates
from .config import add_config_arguments, run_command


def add_stream_arguments(ap: argparse.ArgumentParser, default_from: str = '0.5s') -> None:
    """Add the options that select the recorded stream and its scored part."""
    ap.add_argument('bag', help='MCAP file or rosbag2 directory')
    ap.add_argument('--topic', default='/joint_states', help='JointState topic')
    ap.add_argument('--joints', default='',
                    help="comma-separated joints (default: the observer's joint_names, else "
                         "the bag's)")
    ap.add_argument('--torque', default='effort',
                    help="'effort' (JointState.effort) or a Float64MultiArray command topic "
                         '(zero-order hold), e.g. /effort_controller/commands')
    ap.add_argument('--rate', type=float,
                    help='nominal state rate [Hz] (default: from the stamps)')
    ap.add_argument('--from', dest='t_from', default=default_from,
                    help='start of the scored part, with its unit: seconds (12s, 1500ms) or a '
                         'percentage of the recording (70%%); a bare number other than 0 is '
                         f'refused (0.7: 0.7s or 70%%?); default {default_from}')
    ap.add_argument('--to', dest='t_to', default='',
                    help='end of the scored part (same forms; default the end)')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_config_arguments(ap, default_scenario=None)


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n\n')[0])
    add_stream_arguments(ap)
    ap.add_argument('--observer', default='', help='observer form (default: configured)')
    ap.add_argument('--json', help='write the figures as JSON')
    ap.add_argument('--out', help='write the estimates as the observer topics to this MCAP')
    ap.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    ap.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    return ap.parse_args(argv)


def stream_options(args: argparse.Namespace) -> ReplayOptions:
    """Return the replay's options of a command line of :func:`add_stream_arguments`."""
    return ReplayOptions(
        bag=args.bag, topic=args.topic,
        joints=[j.strip() for j in args.joints.split(',') if j.strip()], torque=args.torque,
        rate=args.rate, t_from=args.t_from, t_to=args.t_to, progress=not args.no_progress,
        observer=getattr(args, 'observer', ''), scenario=args.scenario,
        params_file=list(args.params_file), system_file=args.system_file, set=list(args.set))


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse existing outputs before any work (nothing is overwritten without --overwrite)."""
    for name in ('json', 'out'):
        value = getattr(args, name, None)
        if value and Path(value).exists() and not args.overwrite:
            raise ParameterError(f'--{name}', value, 'a path that does not exist (or '
                                 '--overwrite)')


def run(args: argparse.Namespace) -> int:
    """Replay the bag; return the exit status."""
    check_outputs(args)
    rep = replay(stream_options(args))
    fig = figures(rep)
    s = rep.stream
    n_states = len(s.t)
    print(f'bag {args.bag}: {n_states} states of {args.topic} over {s.t[-1]:.3f} s; joints '
          f'{list(s.joint_names)}; torque from {args.torque}')
    if s.skipped:
        print('skipped: ' + ', '.join(f'{k} {v}' for k, v in sorted(s.skipped.items())))
    c = rep.result.counters
    print(f'observer {rep.observer} at nominal {rep.rate_hz:g} Hz: {c["updates"]} updates, '
          f'{c["gaps"]} gaps ({c["states_missed"]} states missing), {c["gap_resets"]} gap '
          f'resets, {c["restarts_detected"]} restarts, {c["stamp_outliers"]} outlier stamps')
    wall, cpu = max(rep.seconds, 1e-9), max(rep.cpu_seconds, 1e-9)
    print(f'bag read to last estimate: {rep.seconds:.2f} s ({s.t[-1] / wall:.0f}x real time; '
          f'{rep.cpu_seconds:.2f} s of CPU, {s.t[-1] / cpu:.0f}x); {describe_kernel()}')
    print(f'scored: {fig["samples"]} states')
    col = fig['collision']
    if col['detector'] == 'off':
        print('detector off: no collision thresholds for this arm (run calibrate)')
    else:
        print('detector: ' + '; '.join(
            f"{level} level entered {v['events']} time(s), {v['flagged_s']:.3f} s flagged"
            for level, v in col['levels'].items()))
    for table in tables(rep, fig):
        print()
        print(table.to_text())
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2))
        print(f'\nfigures written to {args.json}')
    if args.out:
        path = write_estimates(rep, Path(args.out), args.overwrite)
        print(f'estimates written to {path}')
    if args.plot:
        files = plot(rep, Path(args.plot))
        print(f'{len(files)} figure(s) written to {args.plot}/')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('replay', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
