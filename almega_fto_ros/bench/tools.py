"""The offline tools' wall times: reading a long bag, and ``report`` on a short one.

Two rows, each timed on files written here (nothing is read from ``out/``):

- ``read_joint_stream`` on a bag of 60 000 ``/joint_states`` of 7 joints (a minute at
  1 kHz, stamps 1 ms apart), written with :class:`~almega_fto_ros.recording.BagWriter`; the
  time of the call alone [s] (target: well under :data:`TARGET_READ_S`, what identification
  and calibration read of a real arm's recording);
- ``report BAG --json FILE --out DIR`` as a subprocess (the console entry, Python start and
  the figures included) on the paper scenario's 1 s bag written by
  :func:`~almega_fto_ros.recording.run_bag.write_run_bag` from the offline closed loop [s]
  (target :data:`TARGET_REPORT_S`).

The tests check what these tools produce; how long they take is measured here only.
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

#: Targets [s]: a minute of 7-joint states read, and the report of a 1 s run.
TARGET_READ_S = 5.0
TARGET_REPORT_S = 30.0
#: The long bag: states and joints.
READ_ROWS, READ_JOINTS = 60_000, 7
#: The report's run [s of simulated time].
REPORT_DURATION = 1.0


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


def run_tools(quick: bool = False) -> List[Dict[str, object]]:
    """Return the rows: the long read (``quick``: 6000 states, no target) and the report."""
    with tempfile.TemporaryDirectory(prefix='bench_tools_') as tmp:
        return [time_read(Path(tmp), READ_ROWS // 10 if quick else READ_ROWS),
                time_report(Path(tmp))]
