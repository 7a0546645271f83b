"""``simulate``: the closed loop without ROS, for fast batch runs, metrics and figures.

Examples::

    simulate                                   # the paper's Table 1 scenario
    simulate --scenario paper_step --observers all --plot out/figures
    simulate --set fto_observer.alpha=0.7 --out run.npz
    simulate --list
    simulate --scenario pick --tell-payload 0    # a cell program sets payload.* at each pick
    simulate --scenario pick --estimate-payload 8.6,23.6   # estimated at rest after each pick

Exit status: 0 on success, 2 on a bad scenario, parameter or argument.
"""

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np

from ..core import params as P
from ..core.closed_loop import run_closed_loop
from ..core.analysis.evaluation import evaluate, events_from_params
from ..core.scenario import OBSERVER_GAINS, list_scenarios
from ..errors import ParameterError
from .config import add_config_arguments, run_command, scenario_from_args


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='simulate', description=__doc__.split('\n\n')[0])
    ap.add_argument('--observers', default='',
                    help="comma-separated observer forms, or 'all' (first = primary; default: "
                         'the configured fto_observer.observer)')
    ap.add_argument('--duration', type=float, help='run length [s] (default: the scenario)')
    add_config_arguments(ap)
    ap.add_argument('--tell-payload', type=float, metavar='LAG',
                    help="tell fto_observer and effort_controller the plant's part "
                         '(plant.part.*) at each pick and place, LAG seconds after it (0: '
                         'from the state the part appears in), as a cell program sets '
                         'payload.*; default: never told')
    ap.add_argument('--estimate-payload', metavar='T1,T2,...', default='',
                    help='estimate the payload at rest at these times [s] from the last '
                         "second of the primary observer's estimate (as fto_observer's "
                         '~/estimate_payload) and declare it to the observers from the next '
                         'state; exclusive with --tell-payload')
    ap.add_argument('--out', help='write the time series (.npz, .csv, or .mcap: a bag with the '
                                  "ROS system's topics, as bringup --record writes)")
    ap.add_argument('--export-plant', metavar='DIR',
                    help="write the simulator's TRUE plant (URDF with its inertials, and a "
                         'params file with its friction for fto_observer) into DIR: the '
                         'floor an identified model is compared with')
    ap.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    ap.add_argument('--json', help='write the metrics tables as JSON')
    ap.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    ap.add_argument('--list', action='store_true', help='list the packaged scenarios and exit')
    return ap.parse_args(argv)


def observer_list(text: str, configured: str) -> List[str]:
    """Return the observers named on the command line, primary first.

    Raises:
        ParameterError: On an unknown observer name.
    """
    if not text:
        return [configured]
    if text == 'all':
        return [configured] + [o for o in OBSERVER_GAINS if o != configured]
    names = [s.strip() for s in text.split(',') if s.strip()]
    for name in names:
        if name not in OBSERVER_GAINS:
            raise ParameterError('--observers', name, f"'all' or any of {list(OBSERVER_GAINS)}")
    return names


def model_label(values: dict) -> str:
    """Return which model a node's parameters select (robot_description, urdf_path, model)."""
    if values['robot_description']:
        return 'from robot_description'
    return values['urdf_path'] or values['model']


def plant_label(values: dict) -> str:
    """Return how the simulator's plant differs from the nominal model ('' if it does not)."""
    parts = []
    if values['plant.urdf_path']:
        parts.append(f"URDF {values['plant.urdf_path']}")
    if values['plant.inertia_perturbation'] or values['plant.com_perturbation']:
        parts.append(f"inertials perturbed ±{values['plant.inertia_perturbation']:g}, COM "
                     f"±{values['plant.com_perturbation']:g} m (seed {values['plant.seed']})")
    if values['plant.payload.mass']:
        parts.append(f"payload {values['plant.payload.mass']:g} kg")
    if values['friction.model'] != 'coulomb_viscous':
        parts.append(f"{values['friction.model']} friction")
    return '; '.join(parts)


def print_part_cycle(sim_values: dict, result) -> None:
    """Print the plant's part cycle, what the observer was told, and the collision flag after
    the first pick (its first rise and the time flagged before the first event)."""
    from ..core.sim.plant import part_cycle
    cycle = part_cycle(sim_values)
    if cycle is None:
        return
    times = ', '.join(f"{'pick' if i % 2 == 0 else 'place'} {t:g} s"
                      for i, t in enumerate(cycle.times))
    print(f'part {cycle.part.mass:g} kg at {cycle.part.com.tolist()} m in the tool frame: '
          f'{times}')
    told = ', '.join(f'{p.mass:g} kg after the state at {t:.3f} s' for t, p in result.payloads)
    print(f"payload told: {told or 'never'}")
    held = np.array([cycle.held(t - 1e-9) for t in result.t])   # the state after a pick on
    if held.any():
        rms = np.sqrt(np.mean((result.q_des - result.q_true)[held] ** 2, axis=0))
        print('tracking error while the part is held, rms per joint [mrad]: '
              + ' '.join(f'{x * 1e3:.3g}' for x in rms))
    if result.collision is not None:
        first = cycle.times[0]
        events = events_from_params(sim_values, len(result.joint_names))
        end = min([ev.t_start for ev in events] + [float(result.t[-1])])
        window = (result.t >= first) & (result.t < end)
        flagged = result.collision[window]
        rise = result.t[window][flagged][0] - first if flagged.any() else float('nan')
        dt = float(result.t[1] - result.t[0]) if len(result.t) > 1 else 0.0
        what = (f'flagged {np.count_nonzero(flagged) * dt:.3f} s, first {rise * 1e3:.0f} ms '
                'after the pick' if flagged.any() else 'never flagged')
        print(f'collision flag from the first pick to the first event ({first:g}-{end:g} s): '
              f'{what}')


def export_plant(scenario, directory: Path, overwrite: bool = False) -> List[Path]:
    """Write the plant's URDF and a params file that gives it to ``fto_observer``.

    Returns:
        The two files (``plant.urdf``, ``plant.yaml``).

    Raises:
        ParameterError: A file exists and ``overwrite`` is false.
    """
    import yaml

    from ..core.scenario import build_plant
    from ..core.dynamics.urdf_io import body_inertias, urdf_with_inertials
    sim_v = scenario.values[P.SIM]
    plant = build_plant(sim_v)
    urdf, params = directory / 'plant.urdf', directory / 'plant.yaml'
    for f in (urdf, params):
        if f.exists() and not overwrite:
            raise ParameterError('--export-plant', str(f), 'a file that does not exist (or '
                                 '--overwrite)')
    directory.mkdir(parents=True, exist_ok=True)
    urdf.write_text(urdf_with_inertials(plant.urdf_xml, plant, body_inertias(plant)))
    body = {'urdf_path': str(urdf.resolve()), 'robot_description': '',
            'joint_names': list(plant.joint_names), 'base_frame': plant.base_frame,
            'tool_frame': plant.tool_frame}
    body.update(plant.friction.to_params())
    # effort = scale tau + bias  =>  tau = effort / scale - bias / scale
    bias = np.broadcast_to(np.asarray(sim_v['effort_sensor.bias'], float), (plant.n,))
    scale = np.broadcast_to(np.asarray(sim_v['effort_sensor.scale'], float), (plant.n,))
    body['effort_scale'] = [float(1.0 / x) for x in scale]
    body['effort_offset'] = [float(-b / x) for b, x in zip(bias, scale)]
    tree = {P.OBSERVER: {'ros__parameters': body}}
    params.write_text(f'# The TRUE plant of scenario {scenario.name} (simulate --export-plant): '
                      'its inertials, friction and effort sensor bias/scale.\n'
                      + yaml.safe_dump(tree, sort_keys=False))
    return [urdf, params]


def run(args: argparse.Namespace) -> int:
    """Run the simulation described by ``args``; return the exit status."""
    if args.list:
        print('\n'.join(list_scenarios()))
        return 0
    scenario = scenario_from_args(args)
    observers = observer_list(args.observers, scenario.values[P.OBSERVER]['observer'])
    teller = None
    if args.tell_payload is not None:
        from ..core.closed_loop import TellPartCycle
        from ..core.scenario import payload_of
        from ..core.sim.plant import part_cycle
        cycle = part_cycle(scenario.values[P.SIM])
        if cycle is None:
            raise ParameterError('--tell-payload', args.tell_payload,
                                 'a scenario whose plant picks a part (plant.part.mass > 0)')
        teller = TellPartCycle(cycle, args.tell_payload,
                               payload_of(scenario.values[P.OBSERVER]))
    if args.estimate_payload:
        if teller is not None:
            raise ParameterError('--estimate-payload', args.estimate_payload,
                                 'no --tell-payload with it (one declares the part)')
        from ..core.identification.payload_rest import EstimateAtRest
        try:
            times = [float(x) for x in args.estimate_payload.split(',') if x.strip()]
        except ValueError:
            raise ParameterError('--estimate-payload', args.estimate_payload,
                                 'comma-separated times [s], e.g. 8.6,23.6') from None
        teller = EstimateAtRest(times)
    result = run_closed_loop(scenario, observers, args.duration, teller=teller)
    for t, est, why in getattr(teller, 'outcomes', []):
        print(f'payload estimated at {t:.3f} s: ' + (est.summary() if est else f'refused: {why}'))
    sim_t = result.t[-1]
    print(f'scenario {scenario.name} ({", ".join(str(f) for f in scenario.files)})')
    print(f'model {model_label(scenario.values[P.OBSERVER])}: joints {result.joint_names}; '
          f'{scenario.rate_hz:g} Hz; {sim_t:g} s simulated in {result.wall_time:.2f} s '
          f'({sim_t / result.wall_time:.1f}x real time); observers {observers}')
    plant = plant_label(scenario.values[P.SIM])
    if plant:
        print(f'plant differs from the model: {plant}')
    print_part_cycle(scenario.values[P.SIM], result)
    events = events_from_params(scenario.values[P.SIM], len(result.joint_names))
    contact = None
    if result.contact_force is not None:
        from ..core.sim.contact import contact_event, contact_from_params, contact_metrics
        metrics = contact_metrics(result.t, result.contact_force, result.penetration,
                                  result.collision, result.reaction_delay)
        contact = (metrics, contact_from_params(scenario.values[P.SIM]).limits)
        events += contact_event(result.t, result.contact_force)
    tables = evaluate(result.joint_names, result.t, result.q_des, result.q_true, result.tau_d,
                      result.tau_hat, events, result.collision)
    if contact is not None:
        from ..core.sim.contact import contact_table
        tables['contact'] = contact_table(*contact)
    for table in tables.values():
        print()
        print(table.to_text())
    if args.out and Path(args.out).suffix == '.mcap':
        from ..recording.run_bag import write_run_bag
        path = write_run_bag(result, args.out, values=scenario, overwrite=args.overwrite)
        print(f'\nbag written to {path}')
    elif args.out:
        path = result.save(args.out)
        print(f'\ntime series written to {path}')
    if args.export_plant:
        files = export_plant(scenario, Path(args.export_plant), args.overwrite)
        print(f"true plant written to {', '.join(str(f) for f in files)}")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {k: t.to_dict() for k, t in tables.items()}, indent=2))
        print(f'metrics written to {args.json}')
    if args.plot:
        from .plotting import plot_run
        files = plot_run(result, args.plot, title=scenario.name)
        if result.contact_force is not None:
            from .plotting import plot_contact
            files.append(plot_contact(args.plot, result.t, result.contact_force,
                                      title=scenario.name))
        print(f'{len(files)} figures written to {args.plot}/')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('simulate', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
