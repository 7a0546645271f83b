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
:mod:`almega_fto_ros.core.tuning` for the method. Writes the chosen observer, gains and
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
from functools import partial
import json
import math
import sys
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import yaml

from ..core import tuning as T
from ..core.model import as_vector
from ..errors import ParameterError
from ..recording.samples import JointStream, parse_time_bound
from .calibrate import add_threshold_arguments, thresholds
from .config import run_command
from .replay import add_stream_arguments
from .replay import load as replay_load

#: The figure ``--plot`` writes.
FIGURE = 'tune_delay_vs_threshold.png'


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


def load(args: argparse.Namespace) -> Tuple[JointStream, dict, object, str]:
    """Read the bag and configure the model as ``replay`` does.

    Returns:
        (the stream, the observer's completed parameters with ``rate_hz`` set, the model,
        a label of the configuration: the scenario and the params files).
    """
    stream, scenario, values, model = replay_load(args)
    label = ' + '.join([scenario.name] + [Path(f).name for f in args.params_file])
    return stream, values, model, label


def recording(stream: JointStream, values: dict, convert: bool) -> T.Recording:
    """Return the stream as a :class:`~.tuning.Recording`, the effort converted to torque."""
    n = len(stream.joint_names)
    tau = stream.effort
    if convert:
        scale = as_vector('effort_scale', values['effort_scale'], n)
        offset = as_vector('effort_offset', values['effort_offset'], n)
        if not (np.all(scale == 1.0) and np.all(offset == 0.0)):
            tau = scale * tau + offset
    return T.Recording(list(stream.joint_names), stream.stamp_ns, stream.t, stream.q,
                       stream.v, tau)


def parts_of(args: argparse.Namespace, t: np.ndarray) -> T.Parts:
    """Return the threshold and validation parts of ``--from``, ``--split``, ``--to``."""
    duration = float(t[-1])
    t_from = parse_time_bound(args.t_from, duration) if args.t_from else 0.0
    t_to = min(parse_time_bound(args.t_to, duration), duration) if args.t_to else duration
    split = str(args.split).strip()
    if split.endswith('%'):
        t_split = t_from + parse_time_bound(split, max(t_to - t_from, 0.0))
    else:
        t_split = parse_time_bound(split, duration)
    return T.split_parts(t, t_from, t_split, t_to)


def ms_text(seconds: float) -> str:
    """Return a delay [s] as milliseconds, ``never`` if infinite, ``-`` if none."""
    if math.isnan(seconds):
        return '-'
    return 'never' if seconds == math.inf else f'{1e3 * seconds:.1f}'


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


def _number(x: float) -> Optional[float]:
    return float(x) if math.isfinite(x) else None


def to_dict(tuning: T.TuningResult, joint_names: List[str]) -> dict:
    """Return the table as JSON-ready data (delays [s]; never detected: null)."""
    rows = []
    for i, r in enumerate(tuning.results):
        rows.append({
            'label': r.candidate.label, 'observer': r.candidate.observer,
            'gains': r.candidate.gains, 'chosen': i == tuning.chosen,
            'admissible': r.admissible, 'peak': r.peak.tolist(),
            'contact_threshold': r.contact.tolist(), 'collision_threshold': r.collision.tolist(),
            'validation_peak': r.validation_peak.tolist(), 'margin': _number(r.margin),
            'false_positives': r.false_positives, 'contact_alarms': r.contact_alarms,
            'first_false_positive_s': r.first_false_positive,
            'worst_delay_s': _number(r.worst()), 'worst_step_delay_s': _number(r.worst('step')),
            'worst_tool_delay_s': _number(r.worst('tool')), 'undetected': r.undetected,
            'seconds': r.seconds,
            'contacts': [{'label': o.label, 'kind': o.kind, 't_start': o.t_start,
                          'delay_s': _number(o.delay),
                          'contact_delay_s': _number(o.contact_delay)} for o in r.outcomes]})
    best = tuning.best
    return {'joints': list(joint_names), 'chosen': best.candidate.label if best else None,
            'parts': {'k_from': tuning.parts.k_from, 'k_split': tuning.parts.k_split,
                      'k_end': tuning.parts.k_end},
            'seconds': tuning.seconds, 'cache_hits': tuning.cache_hits, 'candidates': rows}


def plot(tuning: T.TuningResult, directory: Path, title: str) -> Path:
    """Write the worst delay against the mean contact threshold of every candidate.

    Each point is numbered as its row of the table (listed on the right); log delay axis,
    never-detected contacts on the dashed line above the others.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.ticker
    import matplotlib.pyplot as plt
    directory.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.5), gridspec_kw={'width_ratios': [1, 1, 0.6]})
    finite = [1e3 * r.worst(k) for r in tuning.results for k in ('step', 'tool')
              if math.isfinite(r.worst(k))]
    top = 1.5 * max(finite) if finite else 1.0
    low = 0.8 * min(finite) if finite else 0.5
    colors = {'gmo': 'tab:blue', 'fto_momentum': 'tab:orange', 'fto_reduced': 'tab:green',
              'fto_full': 'tab:red'}
    for ax, kind in zip(axes[:2], ('step', 'tool')):
        for i, r in enumerate(tuning.results):
            delay = r.worst(kind)
            if math.isnan(delay):
                continue
            x = float(np.mean(r.contact))
            y = 1e3 * delay if math.isfinite(delay) else top
            color = colors.get(r.candidate.observer, 'tab:gray')
            ax.scatter([x], [y], marker='o' if math.isfinite(delay) else '^', s=40,
                       facecolors=color if r.admissible else 'none', edgecolors=color,
                       zorder=3)
            if i == tuning.chosen:
                ax.scatter([x], [y], s=220, facecolors='none', edgecolors='k', zorder=4)
            ax.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3),
                        textcoords='offset points')
        ax.axhline(top, color='0.6', lw=0.6, ls='--')
        ax.set_yscale('log')
        ax.set_ylim(low, 1.3 * top)
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(f'reference {"joint steps" if kind == "step" else "tool forces"}')
        ax.set_xlabel('mean contact threshold [N·m]')
        ax.grid(True, which='both', lw=0.3)
    axes[0].set_ylabel('worst detection delay [ms] (dashed: never detected)')
    axes[2].axis('off')
    listing = [f'{i + 1:>2} {"*" if i == tuning.chosen else " "} {r.candidate.label}'
               for i, r in enumerate(tuning.results)]
    axes[2].text(0.0, 1.0, '\n'.join(listing), va='top', family='monospace', fontsize=7,
                 transform=axes[2].transAxes)
    fig.suptitle(title + '\nfilled: admissible (no false positive, every contact detected); '
                 'hollow: not; ringed: chosen; blue: GMO, orange: momentum FTO', fontsize=9)
    fig.tight_layout()
    out = directory / FIGURE
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_params(tuning: T.TuningResult, values: dict, args: argparse.Namespace,
                 names: List[str]) -> Path:
    """Write the chosen candidate's params YAML (atomically) and return its path."""
    best = tuning.best
    out = Path(args.out)
    header = (f'# Chosen by tune from {Path(args.bag).name} among {len(tuning.results)} '
              f'candidates: {best.candidate.label}.\n# Thresholds: contact = max('
              f'{args.margin:g} x peak, {args.floor:g} N·m) over the first part, collision = '
              f'{args.collision_ratio:g} x contact; no false positive on the validation part; '
              f'worst delay {ms_text(best.worst("step"))} ms (steps of {args.step:g} N·m), '
              f'{ms_text(best.worst("tool"))} ms (tool force of {args.force:g} N).\n'
              '# Residual peak per joint [N·m]: '
              + ', '.join(f'{n} {p:.4g}' for n, p in zip(names, best.peak)) + '\n')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.partial')
    tmp.write_text(header + yaml.safe_dump(T.params_tree(best, values), sort_keys=False))
    tmp.replace(out)
    return out


def run(args: argparse.Namespace) -> int:
    """Tune; return the exit status."""
    check_outputs(args)
    rule = partial(thresholds, margin=args.margin, collision_ratio=args.collision_ratio,
                   floor=args.floor)
    rule(np.zeros((1, 1)))      # refuse a bad margin, ratio or floor before reading the bag
    settings = T.TuningSettings(rule, args.step, args.force,
                                [d for d in args.force_dirs.split(',') if d.strip()],
                                args.starts, args.window)
    stream, values, model, scenario = load(args)
    candidates = T.parse_grid(args.grid or T.DEFAULT_GRID, values)
    rec = recording(stream, values, args.torque == 'effort')
    parts = parts_of(args, rec.t)
    names = list(rec.joint_names)
    t = rec.t
    print(f'bag {args.bag}: {len(rec)} states over {t[-1]:.3f} s; joints {names}; model '
          f'from {scenario}; nominal {values["rate_hz"]:g} Hz')
    print(f'thresholds from {t[parts.k_from]:.2f}..{t[parts.k_split - 1]:.2f} s, false '
          f'positives on {t[parts.k_split]:.2f}..{t[parts.k_end - 1]:.2f} s; '
          f'{len(candidates)} candidates')

    def progress(i: int, total: int, r: T.CandidateResult) -> None:
        print(f'  [{i + 1:>2}/{total}] {r.candidate.label:<42} {r.seconds:5.2f} s',
              flush=True)

    tuning = T.tune(rec, model, values, candidates, parts, settings, progress)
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
    print(f'params written to {write_params(tuning, values, args, names)}')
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
