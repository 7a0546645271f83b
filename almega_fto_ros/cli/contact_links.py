"""``contact_links``: where the arm was hit, on contacts at every link (the localization table).

Runs the ``contact_links`` study (:mod:`almega_fto_ros.core.analysis.contact_links`): for each
link from the third to the last, ``--points`` points of its collision surface at each speed of
``--omegas``, offline on the scenario's realistic plant; localizes the observer's estimate at
the peak of the true force and prints one row per contact and the summary against the
criteria (right link in >= 95 % of the observable contacts, point error median <= 2 cm and
95th percentile <= 5 cm, |F| within 10 % at the peak, the unobservable ones never reported as
a point).

The observer's model: ``identified`` (default) runs the real-arm path of docs/REAL_ARM.md
first: an excitation trajectory (``excite``'s optimizer: 4 harmonics, 10 s period) played
contact-free on the scenario's plant for ``--identification-duration`` seconds, the
recorded states (measured positions, velocities and effort, stamps with jitter, the dropped
ones missing) identified as ``identify`` does, and the identified URDF and friction given to
the observer; ``plant`` gives it the plant's true inertias and friction (what identification
recovers at best); ``nominal`` the URDF and the scenario's friction guess.

Examples::

    contact_links                                    # the Almega 16, 6 axes
    contact_links --scenario contact_links_panda     # the Panda (collision meshes)
    contact_links --observer-model plant             # the true plant's model instead
    contact_links --json out/contact_links.json

Exit status: 0 on success, 2 on a bad scenario, parameter or argument.
"""

import argparse
import json
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

from ..core import params as P
from ..core.analysis.contact_links import (case_overrides, contact_cases, evaluate_case,
                                           summary)
from ..core.closed_loop import run_closed_loop
from ..core.dynamics.model import RobotModel
from ..core.dynamics.urdf_io import body_inertias, urdf_with_inertials
from ..core.estimation.localization import ContactLocalizer
from ..core.identification import identify
from ..core.identification.excitation import optimize_excitation
from ..core.scenario import build_model, build_plant, load_scenario
from ..errors import ParameterError
from .config import run_command
from .excite import params_document


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='contact_links', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='contact_links', help='a contact_links scenario')
    ap.add_argument('--points', type=int, default=3, help='points per link (default 3)')
    ap.add_argument('--omegas', default='1.5,3.0',
                    help='reference frequencies [rad/s]: the two speeds (default 1.5,3.0)')
    ap.add_argument('--first-link', type=int, default=3,
                    help='1-based first link hit (default 3: the third)')
    ap.add_argument('--observer-model', choices=('identified', 'plant', 'nominal'),
                    default='identified',
                    help="the observer's model (default identified: excitation run on the "
                    'plant, then identify; plant: its true inertias and friction)')
    ap.add_argument('--identification-duration', type=float, default=30.0,
                    help='length of the contact-free excitation run [s] (default 30)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the point choice')
    ap.add_argument('--json', metavar='FILE', help='write the rows and the summary as JSON')
    ap.add_argument('--save', metavar='DIR',
                    help="write each run's series (q, q_true, tau_hat, the true force and "
                    'point) as DIR/case_K.npz')
    return ap.parse_args(argv)


def observer_model_overrides(sim_values: dict, obs_values: dict) -> dict:
    """Return the observer's overrides that give it the plant's inertias and friction."""
    nominal = build_model(obs_values)
    plant = build_plant(sim_values)
    urdf = urdf_with_inertials(nominal.urdf_xml, nominal, body_inertias(plant))
    friction = {k: v for k, v in sim_values.items() if k.startswith('friction.')}
    return {'robot_description': urdf, **friction}


def identified_observer_overrides(scenario: str, model: RobotModel, duration: float,
                                  seed: int = 0) -> tuple:
    """Identify the scenario's plant as on a real arm (module docstring); return (the
    observer's overrides: the identified URDF and friction, the :class:`Identification`,
    the excitation's condition number)."""
    traj = optimize_excitation(model, 4, restarts=1, max_iter=40, seed=seed)
    over = {P.SIM: {'duration': float(duration), 'contact.enabled': False}}
    r = run_closed_loop(load_scenario(scenario, over, extra_files=[params_document(traj)]))
    used = r.received
    result = identify(model, r.stamp[used], r.q[used], r.v[used], r.effort[used])
    return ({'robot_description': result.urdf_xml, **result.model.friction.to_params()},
            result, float(traj.info['condition']))


def observer_overrides(args: argparse.Namespace, sim_v: dict, obs_v: dict,
                       model: RobotModel) -> dict:
    """Return the observer's overrides of ``--observer-model`` (printing what was done)."""
    if args.observer_model == 'nominal':
        return {}
    if args.observer_model == 'plant':
        return observer_model_overrides(sim_v, obs_v)
    if not (np.isfinite(args.identification_duration) and args.identification_duration >= 10):
        raise ParameterError('--identification-duration', args.identification_duration,
                             'a duration >= 10 [s]')
    start = time.perf_counter()
    over, result, condition = identified_observer_overrides(
        args.scenario, model, args.identification_duration)
    print(f'identified on a {args.identification_duration:g} s excitation run (condition '
          f'number {condition:.3g}; {result.rank} base parameters; friction '
          f'{result.friction_model}) in {time.perf_counter() - start:.0f} s; holdout residual '
          f'RMS nominal {np.round(result.rms_holdout_nominal, 2).tolist()} -> identified '
          f'{np.round(result.rms_holdout, 2).tolist()} N·m')
    return over


def run(args: argparse.Namespace) -> int:
    """Run the study; print the table; return the exit status."""
    try:
        omegas = [float(x) for x in args.omegas.split(',') if x.strip()]
    except ValueError:
        raise ParameterError('--omegas', args.omegas, 'comma-separated frequencies') from None
    if not omegas or not all(np.isfinite(w) and w > 0 for w in omegas):
        raise ParameterError('--omegas', args.omegas, 'frequencies > 0 [rad/s]')
    if args.points < 1:
        raise ParameterError('--points', args.points, 'an integer >= 1')
    base = load_scenario(args.scenario)
    sim_v, ctl_v, obs_v = (base.values[k] for k in P.NODES)
    model = build_model(obs_v)
    if not 1 <= args.first_link <= model.n:
        raise ParameterError('--first-link', args.first_link, f'a link in 1..{model.n}')
    start = time.perf_counter()
    localizer = ContactLocalizer(model)
    setup = time.perf_counter() - start
    obs_over = observer_overrides(args, sim_v, obs_v, model)
    q0 = np.asarray(ctl_v['reference.offset'], dtype=float) * np.ones(model.n)
    cases = contact_cases(localizer, q0, range(args.first_link - 1, model.n), args.points,
                          omegas, args.seed)
    threshold = np.asarray(obs_v['collision.contact_threshold'], dtype=float) * np.ones(
        model.n)
    print(f'scenario {base.name}: {model.n} joints, {len(cases)} contacts, observer model '
          f'{args.observer_model}; surfaces sampled in {setup:.1f} s')
    print('| link | point (link frame) [m] | speed [m/s] | peak |F| [N] | observable | '
          'estimate | link right | point error [cm] | |F| error [%] | residual [N·m] |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    results, rows = [], []
    for case in cases:
        over, t_c, speed = case_overrides(model, case, q0)
        over[P.OBSERVER] = obs_over
        r = run_closed_loop(load_scenario(args.scenario, over))
        if args.save:
            Path(args.save).mkdir(parents=True, exist_ok=True)
            np.savez(Path(args.save) / f'case_{len(results)}.npz', q=r.q, q_true=r.q_true,
                     tau_hat=r.tau_hat[r.primary], force=r.contact_force,
                     point=r.contact_point, joint=case.joint, link=case.link,
                     local=case.point, normal=case.normal, omega=case.omega, speed=speed)
        res = evaluate_case(case, localizer, r.q, r.q_true, r.tau_hat[r.primary],
                            r.contact_force, r.contact_point, threshold, speed)
        results.append(res)
        est = res.estimate
        kind = 'not detected' if est is None else f'{est.kind} ({", ".join(est.links)})'
        print(f'| {case.link} | {np.round(case.point, 3).tolist()} | {speed:.3f} | '
              f'{np.linalg.norm(res.true_force):.0f} | {"yes" if res.observable else "no"} | '
              f'{kind} | {"yes" if res.link_right else "no"} | {res.point_error * 100:.2f} | '
              f'{res.force_error * 100:.1f} | '
              f'{float("nan") if est is None else est.residual:.2f} |', flush=True)
        rows.append({'link': case.link, 'joint': case.joint, 'point': case.point.tolist(),
                     'speed': speed, 'peak_force': float(np.linalg.norm(res.true_force)),
                     'observable': res.observable, 'detected': res.detected,
                     'kind': None if est is None else est.kind,
                     'estimated_link': None if est is None else est.link,
                     'estimated_links': [] if est is None else est.links,
                     'link_wrong': res.link_wrong,
                     'link_right': res.link_right, 'point_error': res.point_error,
                     'force_error': res.force_error, 'omega': case.omega,
                     'normal': case.normal.tolist()})
    s = summary(results)
    print()
    print(f"observable: {s['observable']} of {s['contacts']}; of those: right link "
          f"{s['link_right']:.0f} % (target >= 95 %), reported as a point "
          f"{s['observable_point']}, point error median {s['point_median'] * 100:.2f} cm "
          f"(<= 2), 95th percentile {s['point_p95'] * 100:.2f} cm (<= 5), |F| within 10 % "
          f"{s['force_within_10']:.0f} %")
    print(f"unobservable: {s['unobservable']}, reported as a point: "
          f"{s['unobservable_as_point']}; wrong points (> 5 cm) over all contacts: "
          f"{s['wrong_points']} (target 0); wrong links (the true one not listed): "
          f"{s['wrong_links']} (target 0); ambiguous (the true link listed with others): "
          f"{s['ambiguous_observable']} observable, {s['ambiguous']} in all; right link over "
          f"all {s['detected']} detected contacts: {s['link_right_all']:.0f} %")
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'scenario': base.name, 'observer_model': args.observer_model,
                       'rows': rows, 'summary': s}, fh, indent=1)
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('contact_links', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
