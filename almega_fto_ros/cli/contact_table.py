"""``contact_table``: the contact scenario with each reaction strategy at two arm speeds.

Runs the scenario offline (as ``simulate``) for every strategy x speed, prints a Markdown table
of the contact metrics against the ISO/TS 15066 limits of the modelled body region, and with
``--plot FILE`` writes a figure of the contact force vs time per strategy (the fast speed).

The speed is the fundamental of axis 1's reference q_1 = sin(omega t): ``--omegas 1.0,0.5``
sets ``effort_controller.reference.omega`` and the matching initial velocity of axis 1.

Examples::

    contact_table                                   # contact.yaml, omega 1.0 and 0.5 rad/s
    contact_table --scenario contact_almega16 --plot docs/contact_force_6axis.png

Exit status: 0 on success, 2 on a bad scenario, parameter or argument.
"""

import argparse
import sys
from typing import List, Optional

import numpy as np

from ..core import params as P
from ..core.closed_loop import run_closed_loop
from ..core.sim.contact import contact_from_params, contact_metrics
from ..core.control.reaction import STRATEGIES
from ..core.scenario import load_scenario
from ..errors import ParameterError
from .config import run_command


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='contact_table', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='contact', help='a scenario with a contact body')
    ap.add_argument('--omegas', default='1.0,0.5',
                    help='comma-separated speeds of axis 1 [rad/s] (first: the figure)')
    ap.add_argument('--strategies', default=','.join(STRATEGIES),
                    help='comma-separated reaction strategies')
    ap.add_argument('--plot', metavar='FILE', help='write the force-vs-time figure (PNG)')
    return ap.parse_args(argv)


def _floats(text: str) -> List[float]:
    try:
        values = [float(x) for x in text.split(',') if x.strip()]
    except ValueError:
        raise ParameterError('--omegas', text, 'comma-separated speeds [rad/s]') from None
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise ParameterError('--omegas', text, 'speeds > 0 [rad/s]')
    return values


def run(args: argparse.Namespace) -> int:
    """Run every strategy x speed; print the table; return the exit status."""
    omegas = _floats(args.omegas)
    strategies = [s.strip() for s in args.strategies.split(',') if s.strip()]
    for s in strategies:
        if s not in STRATEGIES:
            raise ParameterError('--strategies', s, f'any of {list(STRATEGIES)}')
    base = load_scenario(args.scenario)
    body = contact_from_params(base.values[P.SIM])
    if body is None:
        raise ParameterError('--scenario', args.scenario, 'a scenario with contact.enabled')
    region = body.limits
    n = len(base.values[P.SIM]['initial_velocity']) if isinstance(
        base.values[P.SIM]['initial_velocity'], list) else 1
    print(f'scenario {base.name}; region: {region.label if region else "none"}, '
          f'k = {body.stiffness / 1e3:g} N/mm')
    print('| strategy | omega [rad/s] | peak force [N] | peak / transient limit [%] | '
          'impulse [N·s] | duration [s] | penetration [mm] | detection delay [ms] | '
          'flag-to-reaction [ms] |')
    print('|---|---|---|---|---|---|---|---|---|')
    curves = {}
    for omega in omegas:
        for strategy in strategies:
            v0 = [omega] + [0.0] * (n - 1)
            scenario = load_scenario(args.scenario, {
                P.CONTROLLER: {'reaction.strategy': strategy, 'reference.omega': omega},
                P.SIM: {'initial_velocity': v0}})
            r = run_closed_loop(scenario)
            m = contact_metrics(r.t, r.contact_force, r.penetration, r.collision,
                                r.reaction_delay)
            share = 100.0 * m.peak_force / region.transient_force if region else np.nan
            print(f'| {strategy} | {omega:g} | {m.peak_force:.0f} | {share:.0f} | '
                  f'{m.impulse:.3g} | {m.duration:.3f} | {m.penetration * 1e3:.2f} | '
                  f'{m.detection_delay * 1e3:.0f} | {m.reaction_delay * 1e3:.0f} |',
                  flush=True)
            if omega == omegas[0]:
                curves[strategy] = (r.t, r.contact_force)
    if region is not None:
        print(f'ISO/TS 15066 limits of the region: quasi-static {region.quasi_static_force:g} N,'
              f' transient {region.transient_force:g} N')
    if args.plot:
        from .plotting import plot_contact_strategies
        limits = {} if region is None else {
            f'transient limit {region.transient_force:g} N': region.transient_force,
            f'quasi-static limit {region.quasi_static_force:g} N': region.quasi_static_force}
        path = plot_contact_strategies(args.plot, curves, limits,
                                       f'{base.name}: contact force, omega = {omegas[0]:g} '
                                       'rad/s')
        print(f'figure written to {path}')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('contact_table', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
