"""``tune``: observer, gains and collision thresholds chosen on a contact-free recording.

Every candidate of a grid (by default the GMO with K0 in {25, 50, 100, 200, 400} and the
momentum FTO with alpha in {0.6, ..., 1.0} x (K1, K2) in {(100, 2500), (200, 1e4),
(400, 4e4)}: 20 candidates) is replayed over the recording with the configured model, as
``replay`` does (same options: bag, topic, joints, torque, configuration). For each:

- thresholds from the first part of the recording (``--from`` .. ``--split``, default the
  first half), by calibrate's rule: ``contact = max(margin x peak, floor)``, ``collision =
  ratio x contact``;
- false positives (collision-level flags) on the rest (``--split`` .. ``--to``), which the
  thresholds never saw;
- the detection delay of reference contacts replayed on the same motion (the torque lowered by
  the contact's torque: equivalent to an external torque on the arm): a step of ``+-step``
  N·m on each joint, and a force of ``force`` N at the tool along each of ``--force-dirs``,
  each at ``--starts`` instants of the validation part, watched for ``--window`` seconds.

The chosen candidate: no false positive, every reference contact detected, the smallest worst
delay (ties: the larger margin, collision threshold / validation peak). The whole table is
printed, sorted by worst delay (``*`` the chosen, ``x`` not admissible). See
:mod:`almega_fto_ros.core.analysis.tuning` for the method. Writes the chosen observer, gains and
thresholds as a params YAML (calibrate's layout: ``--params-file`` of ``simulate``,
``bringup``, ``replay`` and ``fto_observer``), ``--json`` the table, ``--plot DIR`` the delay
against the contact threshold of every candidate.

Grid: ``--grid SPEC`` (repeatable; replaces the default), ``SPEC = OBSERVER:GAIN=V1,V2,...``
with more axes after ``:`` and gains varied together as ``G1/G2=V1/W1,V2/W2``; gains left out
are the configured ones. The default is ``--grid gmo:K0=25,50,100,200,400 --grid
fto_momentum:alpha=0.6,0.7,0.8,0.9,1.0:K1/K2=100/2500,200/1e4,400/4e4``.

Examples::

    tune free_motion.mcap --params-file out/ident/identified.yaml --out tuned.yaml
    tune run.mcap --grid gmo:K0=50,100 --grid fto_momentum:alpha=1:K1/K2=200/1e4 \\
        --step 15 --force-dirs=-x --out tuned.yaml --json tune.json --plot out/tune

Exit status: 0 on success; 1 if no candidate is admissible (the table, ``--json`` and
``--plot`` are still written, the YAML is not); 2 on bad input (as ``replay``) or an existing
output without ``--overwrite``.
"""

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from ..core.analysis import tuning as T
from ..errors import ParameterError
from ..offline.tune import (FIGURE, ms_text, plot, prepare, to_dict, TuneOptions,
                            write_params)
from .calibrate import add_threshold_arguments
from .config import run_command
from .replay import add_stream_arguments, stream_options


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='tune', description=__doc__.split('\n\n')[0])
    add_stream_arguments(ap, default_from='0')
    ap.add_argument('--grid', action='append', metavar='SPEC',
                    help='candidates: OBSERVER:GAIN=V1,V2[:G1/G2=V1/W1,...] (repeatable; '
                         'default: ' + ' '.join(T.DEFAULT_GRID) + ')')
    add_threshold_arguments(ap)
    ap.add_argument('--split', default='50%',
                    help='end of the threshold part, start of the validation part: seconds '
                         'or a percentage of --from..--to (default 50%%)')
    ap.add_argument('--step', type=float, default=20.0,
                    help='reference joint-torque step [N·m], both signs (default 20)')
    ap.add_argument('--force', type=float, default=150.0,
                    help='reference tool force [N] (default 150; 0: none)')
    ap.add_argument('--force-dirs', default=','.join(T.DEFAULT_DIRECTIONS),
                    help='tool-force directions, signed base axes (default x,-x,y,-y; '
                         'write --force-dirs=-x for one starting with a minus)')
    ap.add_argument('--starts', type=int, default=5,
                    help='start instants per reference contact (default 5)')
    ap.add_argument('--window', type=float, default=0.3,
                    help='time a reference contact is watched [s] (default 0.3)')
    ap.add_argument('--out', required=True, help='the params YAML to write')
    ap.add_argument('--json', help='write the table as JSON')
    ap.add_argument('--plot', metavar='DIR', help=f'write {FIGURE} into DIR')
    ap.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    return ap.parse_args(argv)


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse existing outputs before any work (nothing is overwritten without --overwrite)."""
    paths = [('--out', args.out), ('--json', args.json)]
    if args.plot:
        paths.append(('--plot', str(Path(args.plot) / FIGURE)))
    for name, value in paths:
        if value and Path(value).exists() and not args.overwrite:
            raise ParameterError(name, value, 'a path that does not exist (or --overwrite)')


def table_text(tuning: T.TuningResult) -> str:
    """Return the table: candidate, thresholds per joint, false positives, worst delays."""
    def joined(values) -> str:
        return '/'.join(f'{x:.3g}' for x in values)
    contact = [joined(r.contact) for r in tuning.results]
    collision = [joined(r.collision) for r in tuning.results]
    wl = max([len('candidate')] + [len(r.candidate.label) for r in tuning.results])
    wc = max([len('contact [N·m]')] + [len(x) for x in contact])
    wk = max([len('collision [N·m]')] + [len(x) for x in collision])
    head = (f"{'#':>3} {'':2}{'candidate':<{wl}} {'contact [N·m]':<{wc}} "
            f"{'collision [N·m]':<{wk}} {'FP':>3} {'alarms':>6} {'step [ms]':>9} "
            f"{'tool [ms]':>9} {'margin':>6}")
    lines = [head, '-' * len(head)]
    for i, r in enumerate(tuning.results):
        mark = '*' if i == tuning.chosen else (' ' if r.admissible else 'x')
        lines.append(f'{i + 1:>3} {mark:2}{r.candidate.label:<{wl}} {contact[i]:<{wc}} '
                     f'{collision[i]:<{wk}} {r.false_positives:>3} {r.contact_alarms:>6} '
                     f'{ms_text(r.worst("step")):>9} {ms_text(r.worst("tool")):>9} '
                     f'{r.margin:>6.2f}')
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Tune; return the exit status."""
    check_outputs(args)
    options = TuneOptions(args.grid or T.DEFAULT_GRID, args.margin, args.collision_ratio,
                          args.floor, args.split, args.step, args.force,
                          args.force_dirs.split(','), args.starts, args.window)
    setup = prepare(stream_options(args), options)
    rec, values, parts, candidates = (setup.recording, setup.values, setup.parts,
                                      setup.candidates)
    names = list(rec.joint_names)
    t = rec.t
    print(f'bag {args.bag}: {len(rec)} states over {t[-1]:.3f} s; joints {names}; model '
          f'from {setup.label}; nominal {values["rate_hz"]:g} Hz')
    print(f'thresholds from {t[parts.k_from]:.2f}..{t[parts.k_split - 1]:.2f} s, false '
          f'positives on {t[parts.k_split]:.2f}..{t[parts.k_end - 1]:.2f} s; '
          f'{len(candidates)} candidates')

    def progress(i: int, total: int, r: T.CandidateResult) -> None:
        print(f'  [{i + 1:>2}/{total}] {r.candidate.label:<42} {r.seconds:5.2f} s',
              flush=True)

    tuning = T.tune(rec, setup.model, values, candidates, parts, setup.settings, progress)
    kinds = {c.kind for c in tuning.contacts}
    print(f'\n{len(tuning.contacts) // max(args.starts, 1)} reference contacts x '
          f'{args.starts} starts ({", ".join(sorted(kinds))}), {args.window:g} s windows; '
          f'{tuning.seconds:.1f} s in all')
    print(table_legend(args))
    print(table_text(tuning))
    if args.json:
        data = to_dict(tuning, names)
        data['settings'] = {k: getattr(args, k) for k in (
            'margin', 'collision_ratio', 'floor', 'split', 'step', 'force', 'force_dirs',
            'starts', 'window')}
        data['bag'] = str(args.bag)
        Path(args.json).write_text(json.dumps(data, indent=2))
        print(f'table written to {args.json}')
    if args.plot:
        path = plot(tuning, Path(args.plot), f'tune: {Path(args.bag).name}')
        print(f'figure written to {path}')
    best = tuning.best
    if best is None:
        fp = sum(r.false_positives > 0 for r in tuning.results)
        missed = sum(r.undetected > 0 for r in tuning.results)
        print(f'tune: no admissible candidate: {fp} with false positives (a larger --margin?), '
              f'{missed} missing a reference contact (thresholds above what it reaches: a '
              'better model, see identify, or a larger --step/--force); no params written',
              file=sys.stderr)
        return 1
    print(f'\nchosen: {best.candidate.label}: worst delay {ms_text(best.worst())} ms, '
          f'margin {best.margin:.2f}')
    path = write_params(tuning, values, options, args.bag, Path(args.out), names)
    print(f'params written to {path}')
    return 0


def table_legend(args: argparse.Namespace) -> str:
    """Return the line that explains the table's columns."""
    return (f'FP: collision-level flags on the validation part; alarms: contact-level ones; '
            f'step/tool: worst delay of the +-{args.step:g} N·m steps / {args.force:g} N tool '
            'forces (never: one not detected); margin: min collision threshold / validation '
            'peak; *: chosen, x: not admissible')


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('tune', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
