"""``compare``: the observers side by side on the same data, as a Markdown table.

Closed-loop runs of ``paper_table1`` (10 s), ``paper_step`` (Table 1 plus a 20 N·m step at
5 s) and ``noise`` (Table 1 with sensor noise) are recorded once; every observer then replays the
same samples (q, q_dot, applied torque), so all see identical inputs. Per observer: RMS and
max error on sin t (after the 0.5 s transient), 2 % settling after the step ("-" when the
error never stays within 2 %), the errors with noise, and the wall-clock cost of ``update()``
(median, µs).

Usage::

    python -m almega_fto_ros.cli.compare [--noise-duration 20] [--out out/compare.md]
"""

import argparse
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

from ..core.analysis import metrics
from ..core import params as P
from ..core.closed_loop import run_closed_loop
from ..core.estimation.observers import make_observer
from ..core.scenario import build_model, load_scenario, observer_gains

#: The rows: (label, observer, alpha).
ROWS = [
    ('GMO', 'gmo', None),
    ('momentum FTO', 'fto_momentum', 1.0),
    ('momentum FTO', 'fto_momentum', 0.7),
    ('reduced FTO', 'fto_reduced', 1.0),
    ('reduced FTO', 'fto_reduced', 0.7),
    ('full FTO', 'fto_full', 1.0),
    ('full FTO', 'fto_full', 0.8),
]


def replay(name: str, alpha: Optional[float], values: dict, res):
    """Run one observer over a recorded run; return (estimates, µs per update array)."""
    gains = observer_gains(values, name)
    if alpha is not None:
        gains['alpha'] = alpha
    obs = make_observer(name, build_model(values), **gains)
    hat = np.zeros_like(res.q)
    cost = np.zeros(len(res.t) - 1)
    obs.reset(res.q[0], res.v[0])
    dt = float(res.t[1] - res.t[0])
    for k in range(1, len(res.t)):
        t0 = time.perf_counter_ns()
        hat[k] = obs.update(res.q[k], res.v[k], res.tau[k], dt)
        cost[k - 1] = (time.perf_counter_ns() - t0) / 1e3
    return hat, cost


def main(argv: Optional[List[str]] = None) -> int:
    """Run the comparison and print (and write) the table."""
    ap = argparse.ArgumentParser(prog='compare', description=__doc__.split('\n\n')[0])
    ap.add_argument('--noise-duration', type=float, default=20.0,
                    help='length of the noisy run [s] (default 20)')
    ap.add_argument('--out', help='also write the Markdown table to this file')
    args = ap.parse_args(argv)
    clean_sc = load_scenario('paper_table1')
    clean = run_closed_loop(clean_sc, ['gmo'])
    stepped = run_closed_loop(load_scenario('paper_step'), ['gmo'])
    noisy_sc = load_scenario('noise', {P.SIM: {'disturbances': ['paper_sin']}})
    noisy = run_closed_loop(noisy_sc, ['gmo'], duration=args.noise_duration)
    values = clean_sc.values[P.OBSERVER]
    step = np.full(clean.q.shape[1], 20.0)
    lines = ['| observer | alpha | RMS error, sin t [N·m] | max [N·m] | 2 % settling, '
             '20 N·m step [ms] | RMS error with noise [N·m] | max with noise [N·m] | '
             'update cost, median [µs] |', '|' + '---|' * 8]
    for label, name, alpha in ROWS:
        hat, cost = replay(name, alpha, values, clean)
        st = metrics.estimation_error_stats(clean.t, clean.tau_d, hat, t_from=0.5)
        shat, _ = replay(name, alpha, values, stepped)
        settle = metrics.settling_time(stepped.t, stepped.tau_d, shat, 5.0, step).max()
        settle_text = f'{settle * 1e3:.1f}' if np.isfinite(settle) and settle < 1.0 else '-'
        nhat, _ = replay(name, alpha, values, noisy)
        nst = metrics.estimation_error_stats(noisy.t, noisy.tau_d, nhat, t_from=0.5)
        lines.append(f'| {label} | {"-" if alpha is None else f"{alpha:g}"} | '
                     f'{st.rms.max():.3g} | {st.max_abs.max():.3g} | {settle_text} | '
                     f'{nst.rms.max():.3g} | {nst.max_abs.max():.3g} | '
                     f'{np.median(cost):.0f} |')
    table = '\n'.join(lines)
    print(f'3-axis model, 1 kHz, gains K0 = {values["K0"]}, K1 = {values["K1"]}, '
          f'K2 = {values["K2"]}, K3 = {values["K3"]}; worst joint per column; noisy run '
          f'{args.noise_duration:g} s.')
    print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
