"""Accuracy on the wire in real time: repeated ``bringup`` runs against the offline maximum.

For each rate, the offline closed loop of the scenario (``simulate``'s numbers) gives the
maximum estimate error per joint from ``--skip`` seconds on; then ``--runs`` real-time
``bringup`` runs at that rate each record every topic (the recorder, a process of its own),
and the estimates ``fto_observer/external_joint_torques`` are paired with the ground truth
``almega_sim/true_disturbance`` by stamp over ``[skip, duration]`` seconds of simulated time.
A run passes when every joint's maximum error is within ``--factor`` times the offline
maximum at the same rate (issue 17: after a velocity reversal, in real time only, one joint's
error rose to 1.4 N·m for ~60 ms in some runs; the cause was the observers' trapezoid rule on
the Coulomb friction when a late command made the velocity cross zero within one interval).

Each row also says what the real-time path did in that run: the states paired, the steps in
which the simulator held the previous command (the effort equals the previous one exactly),
the largest difference between the node's estimates and an offline replay of the states it
received (``replay``: the real-time path adds nothing to the observer when it is ~1e-12), and
the CPU that processes outside the run took meanwhile (``other load`` [cores]: every
process's CPU, ``accounting.machine_busy_s``, minus this tool and the run's processes). Exit
status 1 when a run fails (or has too few pairs).

On a loaded machine the controller's answers are late more often and a high-gain loop at
250-500 Hz rings (axis 3 saturates for a few samples); the sampled observer then lags that
motion by up to ~0.3 N·m (issue 17's note). :func:`bound_for` is the bound a test applies.

    python -m almega_fto_ros.bench.wire_accuracy --runs 20 --rates 250 500 --duration 10
"""

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from ..core import params as P
from ..core.closed_loop import run_closed_loop
from ..core.estimation.stream import build_stream
from ..core.scenario import build_model, load_scenario
from ..recording.reader import read_bag
from .accounting import machine_busy_s
from .common import NS
from .processes import child_env

STATES, TRUTH = '/joint_states', '/almega_sim/true_disturbance'
ESTIMATE = '/fto_observer/external_joint_torques'
#: Wall-clock time a bringup needs before its first state [s] (added to --duration).
STARTUP = 6.0
#: Other load [cores] below which a run counts as on an idle machine (the bound is then
#: ``factor`` times the offline maximum), and the bound above it [N·m]: half the smallest
#: packaged contact threshold (1.58 N·m), so that the loaded loop's lag never flags a contact.
IDLE_LOAD = 0.3
LOADED_BOUND = 0.79


@dataclass
class RunFigures:
    """One real-time run.

    Attributes:
        max_error: Max |estimate - truth| per joint over the scored span [N·m].
        pairs: Estimates paired with their truth.
        held_steps: States whose effort repeats the previous one (a held command).
        covered: Simulated time covered by the pairs [s].
        exit_code: bringup's exit status.
        replay_difference: Max |node estimate - offline replay| [N·m].
        other_load: Cores used by processes outside the run meanwhile.
    """

    max_error: np.ndarray
    pairs: int
    held_steps: int
    covered: float
    exit_code: Optional[int]
    replay_difference: float = float('nan')
    other_load: float = float('nan')


def bound_for(offline: np.ndarray, other_load: float, factor: float = 2.0) -> np.ndarray:
    """Return the per-joint error bound [N·m] of a run given the machine's other load."""
    if other_load < IDLE_LOAD:
        return factor * offline
    return np.full_like(offline, LOADED_BOUND)


def offline_max_error(scenario: str, rate: float, skip: float, duration: float) -> np.ndarray:
    """Return the offline run's maximum error per joint [N·m] over ``[skip, duration]`` s."""
    run = run_closed_loop(load_scenario(scenario, overrides={'/**': {'rate_hz': rate}}),
                          duration=duration)
    keep = run.t >= skip - 1e-9
    return np.abs(run.tau_hat[run.primary] - run.tau_d)[keep].max(axis=0)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def replay_difference(states: list, est: Dict[int, np.ndarray], scenario: str,
                      rate: float) -> float:
    """Return max |node estimate - offline replay| [N·m] over the recorded estimates.

    The replay pushes the recorded states through the observer of the scenario's parameters
    (``core.estimation``, what fto_observer runs); a state without an estimate of its own
    inside the span of the node's estimates is one the node did not receive, and the replay
    leaves it out too. The states before the first estimate are the start-up's (the node
    initialises from the first one it gets)."""
    if not est:
        return float('inf')
    values = load_scenario(scenario, overrides={'/**': {'rate_hz': rate}}).values[P.OBSERVER]
    stream = build_stream(values, build_model(values))
    first, last = min(est), max(est)
    worst = 0.0
    for ns, q, v, effort in states:
        if ns < first or ns > last or ns not in est:
            continue
        out = stream.push(ns, q, v, effort)
        if out.tau_hat is not None:  # None: a repeated stamp (the initial state again)
            worst = max(worst, float(np.abs(out.tau_hat - est[ns]).max()))
    return worst


def wire_figures(bag: Path, skip: float, duration: float, scenario: str = '',
                 rate: float = 0.0) -> RunFigures:
    """Pair estimate and truth by stamp in ``bag`` over ``[skip, duration]`` s of sim time
    (and, with ``scenario`` and ``rate``, compare the estimates with an offline replay)."""
    truth: Dict[int, np.ndarray] = {}
    est: Dict[int, np.ndarray] = {}
    states: List[tuple] = []
    for m in read_bag(bag, [STATES, TRUTH, ESTIMATE]):
        ns = _stamp(m.msg)
        if m.topic == STATES:
            states.append((ns, np.array(m.msg.position), np.array(m.msg.velocity),
                           np.array(m.msg.effort)))
        elif m.topic == TRUTH:
            truth[ns] = np.array(m.msg.effort)
        else:
            est[ns] = np.array(m.msg.effort)
    lo, hi = int(round(skip * NS)), int(round(duration * NS))
    keys = sorted(k for k in est if k in truth and lo <= k <= hi)
    states.sort(key=lambda s: s[0])
    held = sum(1 for a, b in zip(states, states[1:])
               if np.array_equal(a[3], b[3]) and b[3].any())
    n = len(next(iter(truth.values()))) if truth else 0
    errors = (np.array([np.abs(est[k] - truth[k]) for k in keys]) if keys
              else np.full((1, n), np.inf))
    covered = (keys[-1] - keys[0]) / NS if keys else 0.0
    figures = RunFigures(errors.max(axis=0), len(keys), held, covered, None)
    if scenario:
        figures.replay_difference = replay_difference(states, est, scenario, rate)
    return figures


def _own_and_children() -> float:
    """Return the CPU time of this process and its waited-for children [s]."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def realtime_run(scenario: str, rate: float, duration: float, skip: float, domain: int,
                 workdir: Path) -> RunFigures:
    """One real-time ``bringup --record`` run; return its figures."""
    bag = workdir / f'run_{domain}.mcap'
    log = workdir / f'run_{domain}.log'
    cmd = [sys.executable, '-m', 'almega_fto_ros.cli.bringup', '--scenario', scenario,
           '--rate', f'{rate:g}', '--duration', f'{duration + STARTUP:g}', '--no-status',
           '--record', str(bag), '--overwrite', '--domain-id', str(domain)]
    busy0, ours0, t0 = sum(machine_busy_s()), _own_and_children(), time.monotonic()
    with open(log, 'w') as fh:
        proc = subprocess.Popen(cmd, env=child_env(domain), stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            code = proc.wait(duration + STARTUP + 120)
        finally:  # Ctrl-C or a hung run: stop bringup and every node it started
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
    # bringup waited for its nodes and this process for bringup: their CPU is in os.times()
    others = (sum(machine_busy_s()) - busy0) - (_own_and_children() - ours0)
    other_load = max(others, 0.0) / max(time.monotonic() - t0, 1e-9)
    figures = wire_figures(bag, skip, duration, scenario, rate)
    figures.exit_code = code
    figures.other_load = round(other_load, 2)
    return figures


def measure(scenario: str, rates: Sequence[float], runs: int, duration: float, skip: float,
            factor: float, domain: int = 150, keep: Optional[Path] = None,
            out=sys.stdout) -> bool:
    """Print the table of every run; return whether every run passed. With ``keep``, the bag
    and the log of every failed run are moved there."""
    ok = True
    with tempfile.TemporaryDirectory(prefix='wire_accuracy_') as tmp:
        for rate in rates:
            offline = offline_max_error(scenario, rate, skip, duration)
            bound = factor * offline
            print(f'\n{scenario} at {rate:g} Hz: offline max error per joint '
                  f'{np.round(offline, 4).tolist()} N·m, bound {factor:g}x = '
                  f'{np.round(bound, 4).tolist()}', file=out)
            print('| run | max error per joint [N·m] | pairs | sim time [s] | held commands '
                  '| replay [N·m] | other load | exit | result |', file=out)
            print('|---|---|---|---|---|---|---|---|---|', file=out)
            for i in range(runs):
                start = time.monotonic()
                f = realtime_run(scenario, rate, duration, skip, domain + i % 40, Path(tmp))
                enough = f.covered >= 0.8 * (duration - skip)
                passed = (bool(np.all(f.max_error <= bound)) and enough and f.exit_code == 0
                          and f.replay_difference <= 1e-9)
                ok &= passed
                if keep is not None and not passed:
                    keep.mkdir(parents=True, exist_ok=True)
                    for suffix in ('mcap', 'log'):
                        src = Path(tmp) / f'run_{domain + i % 40}.{suffix}'
                        if src.exists():
                            src.rename(keep / f'{rate:g}hz_run{i + 1}.{suffix}')
                print(f'| {i + 1} | {np.round(f.max_error, 4).tolist()} | {f.pairs} '
                      f'| {f.covered:.2f} | {f.held_steps} | {f.replay_difference:.1e} '
                      f'| {f.other_load:.2f} | {f.exit_code} '
                      f'| {"pass" if passed else "FAIL"} ({time.monotonic() - start:.0f} s) |',
                      file=out, flush=True)
    return ok


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='paper_table1')
    ap.add_argument('--rates', type=float, nargs='+', default=[250.0, 500.0])
    ap.add_argument('--runs', type=int, default=20)
    ap.add_argument('--duration', type=float, default=10.0,
                    help='simulated time scored per run [s]')
    ap.add_argument('--skip', type=float, default=1.0, help='first seconds not scored [s]')
    ap.add_argument('--factor', type=float, default=2.0,
                    help='bound: this times the offline maximum')
    ap.add_argument('--domain-id', type=int, default=150)
    ap.add_argument('--keep', type=Path, help='keep the bag and log of failed runs here')
    args = ap.parse_args(argv)
    ok = measure(args.scenario, args.rates, args.runs, args.duration, args.skip, args.factor,
                 args.domain_id, args.keep)
    print('\nevery run within the bound' if ok else '\nSOME RUN FAILED')
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
