"""Process control of the ROS benchmark: started processes, their scheduling, environment,
domains, and the logs kept of failed runs.

Every process is started in its own session and process group with its output in a log file
(:class:`Proc`), and stopped by its group (:meth:`Proc.kill_group`: SIGINT, SIGKILL after a
grace period, then SIGKILL to whatever is left in the group). The processes under test, ours
and the floor's alike, are prefixed with ``chrt -f PRIO`` when :func:`set_scheduling` found
SCHED_FIFO permitted. Every run gets a fresh ``ROS_DOMAIN_ID`` (:class:`Domains`: 201..232,
away from the test suite's 1..200) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
(:func:`child_env`).
"""

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

from .common import LOG_FORMAT, ROOT

#: ``{'prefix': [...], 'probe_priority': int}``: command prefix giving the processes under
#: test their scheduling (``chrt -f PRIO``) and the stall probe's priority above it; set once
#: per benchmark by :func:`set_scheduling`.
SCHED: Dict[str, object] = {'prefix': [], 'probe_priority': 10}
#: ``{'dir': Path}``: where the logs of failed runs are copied (set by the benchmark's entry).
KEEP_LOGS: Dict[str, Path] = {}


class Proc:
    """One started process (its own session and process group), output to a log file.

    Args:
        name: Label.
        cmd: Argument list (``python -m ...``).
        env: Environment.
        log: Output file (stdout and stderr).
        container: Whether it is a :mod:`~almega_fto_ros.bench.composed` container (which
            understands SIGUSR1 = quiesce).
        under_test: Whether it gets the scheduling prefix of :data:`SCHED`.
    """

    def __init__(self, name: str, cmd: List[str], env: Dict[str, str], log: Path,
                 container: bool = True, under_test: bool = True) -> None:
        if under_test:
            cmd = SCHED['prefix'] + cmd
        self.name, self.cmd, self.log, self.container = name, cmd, log, container
        self._fh = open(log, 'w')
        self.popen = subprocess.Popen(cmd, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
        self.pid = self.popen.pid

    def alive(self) -> bool:
        """Return whether the process is still running."""
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process (not its group)."""
        if self.alive():
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> Optional[int]:
        """Wait up to ``timeout`` seconds; return the exit code or None."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill_group(self) -> None:
        """SIGINT the process group, SIGKILL it after a grace period, close the log."""
        if self.alive():
            try:
                os.killpg(self.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            if self.wait(5.0) is None:
                try:
                    os.killpg(self.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.popen.wait()
        try:
            os.killpg(self.pid, signal.SIGKILL)  # anything left in the group
        except (ProcessLookupError, PermissionError):
            pass
        self._fh.close()

    def text(self) -> str:
        """Return the log so far."""
        self._fh.flush()
        return self.log.read_text(errors='replace')


def fifo_prefix(priority: int) -> Tuple[List[str], str]:
    """Return the command prefix for SCHED_FIFO ``priority`` and a description.

    Returns ``([], reason)`` when ``priority`` is 0 or the real-time policy is not permitted
    (checked by running ``chrt -f PRIO true``).
    """
    if priority <= 0:
        return [], 'SCHED_OTHER'
    try:
        ok = subprocess.run(['chrt', '-f', str(priority), 'true'], capture_output=True,
                            timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    if not ok:
        return [], f'SCHED_OTHER (SCHED_FIFO {priority} not permitted here)'
    return ['chrt', '-f', str(priority)], f'SCHED_FIFO {priority}'


def set_scheduling(fifo: int) -> str:
    """Set :data:`SCHED` for SCHED_FIFO priority ``fifo`` (0: the normal policy).

    The stall probe gets ``fifo + 10`` (at most 99) when the prefix is permitted, else 10.

    Returns:
        The description of the processes' scheduling (see :func:`fifo_prefix`).
    """
    SCHED['prefix'], description = fifo_prefix(fifo)
    SCHED['probe_priority'] = min(fifo + 10, 99) if SCHED['prefix'] else 10
    return description


def harness_priority() -> int:
    """Return the SCHED_FIFO priority of the harness's spin thread in a real-time run (0:
    normal): the stall probe's when the processes under test run at SCHED_FIFO."""
    return int(SCHED['probe_priority']) if SCHED['prefix'] else 0


class Domains:
    """Hands out a fresh ROS domain id per run (away from the test suite's 1..200)."""

    def __init__(self) -> None:
        self._next = os.getpid() % 32

    def __call__(self) -> int:
        self._next = (self._next + 1) % 32
        return 201 + self._next


def child_env(domain: int, extra: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """Return the environment of the run's processes on ``domain`` (localhost only)."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_CONSOLE_OUTPUT_FORMAT'] = LOG_FORMAT
    env.update(extra or {})
    return env


def container_cmd(nodes: Sequence[str], params: Optional[str]) -> List[str]:
    """Return the command of a :mod:`~almega_fto_ros.bench.composed` container of ``nodes``."""
    cmd = [sys.executable, '-m', 'almega_fto_ros.bench.composed', '--nodes', ','.join(nodes)]
    if params:
        cmd += ['--ros-args', '--params-file', params]
    return cmd


def proc_stats() -> Iterator[Tuple[int, List[str]]]:
    """Yield ``(pid, fields)`` of every process in ``/proc``: the fields of its
    ``/proc/<pid>/stat`` after the command name (``fields[0]`` the state, ``[2]`` the process
    group, ``[11]``-``[14]`` utime, stime, cutime, cstime in clock ticks); a process gone
    meanwhile is skipped."""
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as f:
                text = f.read()
        except OSError:
            continue
        yield int(entry), text[text.rindex(')') + 2:].split()


def group_pids(pgid: int) -> List[int]:
    """Return the processes of process group ``pgid``."""
    return [pid for pid, fields in proc_stats() if int(fields[2]) == pgid]


def keep_logs(workdir: Path, name: str) -> None:
    """Copy the logs of a failed run into ``KEEP_LOGS['dir']/logs/<name>/``."""
    dest = KEEP_LOGS['dir'] / 'logs' / name
    dest.mkdir(parents=True, exist_ok=True)
    for log in workdir.glob('*.log'):
        shutil.copy(log, dest / log.name)
