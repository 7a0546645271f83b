"""``excite``: an optimal excitation trajectory for dynamic-parameter identification.

Optimizes a finite Fourier series (Swevers et al. 1997,
:mod:`..core.identification.excitation`) for the condition number of the base regressor,
inside the joint limits, and writes:

* ``DIR/excitation.csv``: t, q[i], qd[i], qdd[i] at ``--rate`` Hz over one period
  [s, rad, rad/s, rad/s²];
* ``DIR/excitation.yaml``: a ROS 2 params file: ``effort_controller`` gets the 'fourier'
  reference, ``almega_sim`` the initial state q_d(0), q_dot_d(0) (the plant starts on the
  reference). Layer it over a scenario to run the excitation.

Examples::

    excite --out out/excitation
    excite --urdf panda.urdf --joints panda_joint1,...,panda_joint7 \\
        --base-frame panda_link0 --tool-frame panda_hand --out out/panda

Exit status: 0 on success, 2 on a bad argument or parameter, or an existing output file
without ``--overwrite``.
"""

import argparse
import csv
import math
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np
import yaml

from ..core import params as P
from ..core.identification.excitation import optimize_excitation
from ..core.dynamics.model import RobotModel
from ..core.control.trajectories import FourierTrajectory
from ..errors import ParameterError
from .config import run_command

CSV_NAME = 'excitation.csv'
YAML_NAME = 'excitation.yaml'


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='excite', description=__doc__.split('\n\n')[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument('--model', help='packaged model name (default: almega16_3axis)')
    src.add_argument('--urdf', help='URDF file')
    ap.add_argument('--joints', help='comma-separated actuated joints of --urdf, base to tip '
                                     "(default: the URDF's movable joints from its root to the "
                                     'tool frame)')
    ap.add_argument('--base-frame', default='base_link', help='base link (default: base_link)')
    ap.add_argument('--tool-frame', default='tool0', help='tool link (default: tool0)')
    ap.add_argument('--harmonics', type=int, default=5, help='harmonics H (default: 5)')
    ap.add_argument('--period', type=float, default=10.0,
                    help='period 2 pi / omega_f [s] (default: 10)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the random starts (0)')
    ap.add_argument('--q0', help='comma-separated mean positions [rad] (default: the middle '
                                 'of the allowed range)')
    ap.add_argument('--margin', type=float, default=0.1,
                    help='fraction of each joint range kept free at each end (default: 0.1)')
    ap.add_argument('--max-amplitude', type=float, default=1.0,
                    help='cap on |q - q0| [rad] (default: 1.0)')
    ap.add_argument('--velocity-fraction', type=float, default=0.5,
                    help='fraction of the URDF velocity limits (default: 0.5)')
    ap.add_argument('--acceleration-limit', type=float, default=5.0,
                    help='largest |q_ddot| [rad/s^2] (default: 5)')
    ap.add_argument('--restarts', type=int, default=2, help='random starts (default: 2)')
    ap.add_argument('--max-iter', type=int, default=60,
                    help='SLSQP iterations per start (default: 60)')
    ap.add_argument('--samples', type=int,
                    help='regressor samples per period (default: max(20 H, 50))')
    ap.add_argument('--rate', type=float, default=100.0,
                    help='sample rate of the CSV [Hz] (default: 100)')
    ap.add_argument('--out', required=True, metavar='DIR', help='output directory')
    ap.add_argument('--overwrite', action='store_true', help='replace existing output files')
    return ap.parse_args(argv)


def load_model(args: argparse.Namespace) -> RobotModel:
    """Return the robot named by ``--model`` or ``--urdf``/``--joints``.

    Raises:
        ParameterError: On --joints without --urdf or the reverse.
        ModelError: If the URDF cannot be loaded.
    """
    kwargs = dict(base_frame=args.base_frame, tool_frame=args.tool_frame)
    if args.urdf:
        joints = [j.strip() for j in (args.joints or '').split(',') if j.strip()]
        from ..resources import resolve_package_uri
        # without --joints: the URDF's movable joints from its root to the tool frame
        return RobotModel.from_urdf_file(resolve_package_uri(args.urdf), joints or None,
                                         **kwargs)
    if args.joints:
        raise ParameterError('--joints', args.joints, 'used with --urdf only')
    return RobotModel.from_name(args.model or 'almega16_3axis', **kwargs)


def parse_floats(name: str, text: Optional[str]) -> Optional[List[float]]:
    """Return the comma-separated numbers of ``text`` (None if not given).

    Raises:
        ParameterError: If an item is not a number.
    """
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(',')]
    except ValueError:
        raise ParameterError(name, text, 'comma-separated numbers') from None


def params_document(traj: FourierTrajectory) -> dict:
    """Return the ROS 2 params file content (plain lists and numbers) of ``traj``."""
    q, qd, _ = traj(0.0)
    return {P.CONTROLLER: {'ros__parameters': {'reference': traj.reference_params()}},
            P.SIM: {'ros__parameters': {'initial_position': [float(x) for x in q],
                                        'initial_velocity': [float(x) for x in qd]}}}


def write_csv(path: Path, traj: FourierTrajectory, rate: float) -> int:
    """Write one period sampled at ``rate`` [Hz]; return the number of rows."""
    t = np.arange(int(math.floor(traj.period * rate + 1e-9))) / rate
    q, qd, qdd = traj.sample(t)
    n = traj.n
    header = (['t'] + [f'q[{i}]' for i in range(n)] + [f'qd[{i}]' for i in range(n)]
              + [f'qdd[{i}]' for i in range(n)])
    with path.open('w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in np.column_stack((t, q, qd, qdd)):
            w.writerow([repr(float(x)) for x in row])
    return len(t)


def run(args: argparse.Namespace) -> int:
    """Optimize and write the files described by ``args``; return the exit status."""
    out = Path(args.out)
    paths = [out / CSV_NAME, out / YAML_NAME]
    existing = [str(p) for p in paths if p.exists()]
    if existing and not args.overwrite:
        print(f'excite: error: {", ".join(existing)} already exist(s); pass --overwrite to '
              'replace', file=sys.stderr)
        return 2
    if not (math.isfinite(args.period) and args.period > 0):
        raise ParameterError('--period', args.period, 'a period > 0 [s]')
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise ParameterError('--rate', args.rate, 'a rate > 0 [Hz]')
    model = load_model(args)
    traj = optimize_excitation(
        model, args.harmonics, 2.0 * math.pi / args.period,
        q0=parse_floats('--q0', args.q0), position_margin=args.margin,
        max_amplitude=args.max_amplitude, velocity_fraction=args.velocity_fraction,
        acceleration_limit=args.acceleration_limit, seed=args.seed, samples=args.samples,
        restarts=args.restarts, max_iter=args.max_iter)
    info = traj.info
    out.mkdir(parents=True, exist_ok=True)
    rows = write_csv(paths[0], traj, args.rate)
    header = (f'# excite: {", ".join(model.joint_names)}; H = {traj.harmonics}, period '
              f'{traj.period:g} s; condition number {info["condition"]:.4g}\n')
    paths[1].write_text(header + yaml.safe_dump(params_document(traj), sort_keys=False,
                                                default_flow_style=None, width=99))
    print(f'model: joints {model.joint_names}; H = {traj.harmonics}, period '
          f'{traj.period:g} s (omega_f {traj.omega_f:.6g} rad/s); {info["rank"]} base '
          f'parameters')
    print(f'condition number {info["condition"]:.4g} (columns scaled by the reference data '
          f'set; each by its own norm: {info["condition_unit_scaled"]:.4g}); best random '
          f'start {info["initial_condition"]:.4g}; {info["seconds"]:.1f} s')
    lim, pk = info['limits'], info['peaks']
    print(f'{"joint":>20} {"q_min":>8} {"q_max":>8} {"allowed":>17} {"|qd|":>7} {"limit":>7} '
          f'{"|qdd|":>7} {"limit":>7}')
    for i, name in enumerate(model.joint_names):
        print(f'{name:>20} {pk.q_min[i]:8.3f} {pk.q_max[i]:8.3f} '
              f'{lim.q_low[i]:8.3f}..{lim.q_high[i]:<7.3f} {pk.qd[i]:7.3f} '
              f'{lim.velocity[i]:7.3f} {pk.qdd[i]:7.3f} {lim.acceleration[i]:7.3f}')
    print(f'{paths[0]} ({rows} rows at {args.rate:g} Hz) and {paths[1]} written')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('excite', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
