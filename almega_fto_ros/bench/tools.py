"""The offline tools' wall times: reading a long bag, ``report`` on a short one, and
``replay`` and ``tune`` on a minute of a 7-axis arm.

The rows, each timed on files written here (nothing is read from ``out/``):

- ``read_joint_stream`` on a bag of 60 000 ``/joint_states`` of 7 joints (a minute at
  1 kHz, stamps 1 ms apart), written with :class:`~almega_fto_ros.recording.BagWriter`; the
  time of the call alone [s] (target: well under :data:`TARGET_READ_S`, what identification
  and calibration read of a real arm's recording);
- ``report BAG --json FILE --out DIR`` as a subprocess (the console entry, Python start and
  the figures included) on the paper scenario's 1 s bag written by
  :func:`~almega_fto_ros.recording.run_bag.write_run_bag` from the offline closed loop [s]
  (target :data:`TARGET_REPORT_S`);
- ``replay`` (GMO and momentum FTO) and ``tune`` (the default grid) in-process on a bag of
  :data:`ARM_SECONDS` of the perturbed Panda at 1 kHz (the packaged ``panda_real``
  scenario, :data:`ARM_SCENARIO`, written by the offline closed loop): from the start of the
  bag read to the last estimate (what ``replay`` prints; imports and interpreter start
  apart), wall and CPU [s] (targets: replay at least :data:`TARGET_REPLAY_X` times real
  time, tune within :data:`TARGET_TUNE_S`).

The tests check what these tools produce; how long they take is measured here only.
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

#: Targets [s]: a minute of 7-joint states read, and the report of a 1 s run.
TARGET_READ_S = 5.0
TARGET_REPORT_S = 30.0
#: The long bag: states and joints.
READ_ROWS, READ_JOINTS = 60_000, 7
#: The report's run [s of simulated time].
REPORT_DURATION = 1.0
#: The 7-axis recording of replay and tune [s], the targets: x real time, and seconds.
ARM_SECONDS = 60.0
TARGET_REPLAY_X = 100.0
TARGET_TUNE_S = 30.0
#: The packaged scenario of that recording (``config/scenarios/panda_real.yaml``, installed
#: with the package, so the benchmark runs from any install).
ARM_SCENARIO = 'panda_real'


def write_long_bag(path: Path, rows: int = READ_ROWS, joints: int = READ_JOINTS) -> Path:
    """Write ``rows`` JointStates of ``joints`` joints (q = sin(1e-3 k + j), v = -q,
    effort = q / 2; stamps and log times k ms) to ``path``; return it."""
    from ..recording import BagWriter
    from ..recording.run_bag import joint_state_cdr
    names = [f'joint_{i + 1}' for i in range(joints)]
    q = np.sin(1e-3 * np.arange(rows)[:, None] + np.arange(joints))
    with BagWriter(path, clock=lambda: 0.0) as writer:
        channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(rows):
            writer.write_channel(channel, joint_state_cdr(i * 1_000_000, names, q[i], -q[i],
                                                          0.5 * q[i]), i * 1_000_000 + 1)
    return path


def time_read(workdir: Path, rows: int = READ_ROWS) -> Dict[str, object]:
    """Return the row of ``read_joint_stream`` on a bag of ``rows`` 7-joint states."""
    from ..recording import read_joint_stream
    bag = write_long_bag(workdir / 'long.mcap', rows)
    begin = time.perf_counter()
    stream = read_joint_stream(bag)
    seconds = time.perf_counter() - begin
    if len(stream) != rows:
        raise RuntimeError(f'read_joint_stream read {len(stream)} of {rows} states')
    return {'tool': f'read_joint_stream, {rows} JointStates of {READ_JOINTS} joints',
            'seconds': seconds, 'target_s': TARGET_READ_S if rows == READ_ROWS else None,
            'size_mb': bag.stat().st_size / 1e6}


def time_report(workdir: Path, duration: float = REPORT_DURATION) -> Dict[str, object]:
    """Return the row of ``report`` (subprocess, figures included) on the paper scenario's
    bag of ``duration`` seconds."""
    from ..core.closed_loop import run_closed_loop
    from ..core.scenario import load_scenario
    from ..recording.run_bag import write_run_bag
    scenario = load_scenario('paper_table1')
    bag = write_run_bag(run_closed_loop(scenario, duration=duration), workdir / 'run.mcap',
                        values=scenario)
    begin = time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'almega_fto_ros.cli.report', str(bag),
                           '--json', str(workdir / 'report.json'),
                           '--out', str(workdir / 'figures')],
                          capture_output=True, text=True, timeout=600)
    seconds = time.perf_counter() - begin
    if proc.returncode != 0:
        raise RuntimeError(f'report exited {proc.returncode}: {proc.stderr[-2000:]}')
    return {'tool': f'report (subprocess, figures) on a {duration:g} s bag at 1 kHz',
            'seconds': seconds,
            'target_s': TARGET_REPORT_S if duration == REPORT_DURATION else None,
            'size_mb': bag.stat().st_size / 1e6}


def arm_bag(workdir: Path, seconds: float) -> Tuple[Path, Path]:
    """Write ``seconds`` of the perturbed Panda (the real-arm tests' scenario) as a bag;
    return it and the scenario file."""
    from ..core.closed_loop import run_closed_loop
    from ..core.scenario import load_scenario, scenario_path
    from ..recording.run_bag import write_run_bag
    scenario_file = scenario_path(ARM_SCENARIO)
    scenario = load_scenario(ARM_SCENARIO)
    bag = write_run_bag(run_closed_loop(scenario, duration=seconds), workdir / 'panda.mcap',
                        values=scenario)
    return bag, scenario_file


def time_replay(bag: Path, scenario_file: Path, seconds: float,
                target: bool) -> List[Dict[str, object]]:
    """Return the rows of ``replay`` on ``bag``: GMO and the momentum FTO."""
    from ..offline.replay import replay, ReplayOptions
    rows = []
    for observer in ('gmo', 'fto_momentum'):
        rep = replay(ReplayOptions(str(bag), params_file=[str(scenario_file)], progress=False,
                                   set=[f'fto_observer.observer={observer}']))
        rows.append({'tool': f'replay {observer}, {seconds:g} s of a 7-axis arm at 1 kHz '
                             '(bag read to last estimate)',
                     'seconds': rep.seconds, 'cpu_s': rep.cpu_seconds,
                     'target_s': seconds / TARGET_REPLAY_X if target else None,
                     'x_real_time': seconds / rep.seconds,
                     'size_mb': bag.stat().st_size / 1e6})
    return rows


def time_tune(bag: Path, scenario_file: Path, seconds: float, workdir: Path,
              target: bool) -> Dict[str, object]:
    """Return the row of ``tune`` (the default grid) on ``bag``: the bag read, the tuning
    and the params file written, as the command does them (its printing apart)."""
    from ..core.analysis.tuning import tune
    from ..offline.replay import ReplayOptions
    from ..offline.tune import prepare, TuneOptions, write_params
    begin, cpu = time.perf_counter(), time.process_time()
    options = TuneOptions()
    setup = prepare(ReplayOptions(str(bag), params_file=[str(scenario_file)], progress=False,
                                  t_from='0'), options)
    tuning = tune(setup.recording, setup.model, setup.values, setup.candidates, setup.parts,
                  setup.settings)
    if tuning.best is not None:     # none admissible: a finding, not a failure
        write_params(tuning, setup.values, options, str(bag), workdir / 'tuned.yaml',
                     list(setup.recording.joint_names))
    wall, cpu = time.perf_counter() - begin, time.process_time() - cpu
    return {'tool': f'tune, default grid, {seconds:g} s of a 7-axis arm at 1 kHz',
            'seconds': wall, 'cpu_s': cpu, 'target_s': TARGET_TUNE_S if target else None,
            'size_mb': bag.stat().st_size / 1e6}


def run_tools(quick: bool = False) -> List[Dict[str, object]]:
    """Return the rows: the long read (``quick``: 6000 states, no target), the report, and
    replay and tune on the 7-axis recording (``quick``: 6 s, no targets)."""
    with tempfile.TemporaryDirectory(prefix='bench_tools_') as tmp:
        work = Path(tmp)
        rows = [time_read(work, READ_ROWS // 10 if quick else READ_ROWS), time_report(work)]
        seconds = ARM_SECONDS / 10 if quick else ARM_SECONDS
        bag, scenario_file = arm_bag(work, seconds)
        rows += time_replay(bag, scenario_file, seconds, not quick)
        rows.append(time_tune(bag, scenario_file, seconds, work, not quick))
        return rows
