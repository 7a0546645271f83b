"""The recorder and the live view killed under ``bringup --restart`` (issue 37).

One real-time bringup run with ``--restart --record --live``: the recorder is killed with
SIGKILL, then the live view. The restarted recorder records into ``<stem>.restart1.mcap``
(it cannot go on with the killed one's file; until 2026-12-25 it refused the existing
output, exited 2 and bringup stopped everything); the restarted live view serves again on
its port (a Foxglove client gets states); Ctrl-C ends the run with status 0, the first bag
reported unfinished but readable up to the kill, the second complete; no child is left.
"""

import os
from pathlib import Path
import signal
import socket
import time

import pytest

from almega_fto_ros.recording import BagError
from almega_fto_ros.recording.samples import read_joint_stream
from almega_fto_ros.system.supervisor import check_bag

import soak
from foxclient import FoxgloveClient
from robustness_support import alive, bringup_cmd, FIRST_COMMAND, read, wait_log
from rostest import ros_env, start, stop, unique_domain


def free_port() -> int:
    """Return a TCP port free on this machine now."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def states_in(bag: Path) -> int:
    """Return the states in the complete chunks of a bag being written (0 before any)."""
    try:
        return len(read_joint_stream(bag, progress=False).t)
    except BagError:
        return 0


def wait_until(predicate, timeout: float, what: str) -> None:
    """Wait for an event (``timeout`` [s] is generous)."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what
        time.sleep(0.2)


@pytest.mark.realtime
def test_recorder_and_live_view_restarted(tmp_path):
    """About 15 s (one bringup run)."""
    log, bag = tmp_path / 'bringup.log', tmp_path / 'run.mcap'
    port = free_port()
    proc = start(bringup_cmd('--restart', '--no-status', '--rate', '100', '--record', str(bag),
                             '--live', str(port)), ros_env(unique_domain()), log)
    pids, fox = {}, None
    try:
        assert wait_log(log, FIRST_COMMAND, 90, proc), read(log)[-3000:]
        pids = soak.child_pids(read(log))
        # the first bag holds states once a chunk with them is written (every 1 s)
        wait_until(lambda: states_in(bag) > 0, 30, 'no state in a chunk of the first bag')
        os.kill(pids['mcap_recorder'], signal.SIGKILL)
        restarted = wait_log(log, r'\[bringup\] mcap_recorder \(pid \d+\) killed by signal '
                             r'SIGKILL \(9\); restarted mcap_recorder \(pid (\d+)\) \(restart 1 '
                             r'of at most 10\), recording into (\S+) \((\S+) ends where it was '
                             r'killed\)', 30, proc)
        assert restarted, read(log)[-3000:]
        second = restarted[0].group(2)
        assert second == str(tmp_path / 'run.restart1.mcap') and restarted[0].group(3) == \
            str(bag)
        assert wait_log(log, r'\[mcap_recorder\].*recording /joint_states', 30, proc,
                        count=2), read(log)[-3000:]
        os.kill(pids['live'], signal.SIGKILL)
        assert wait_log(log, r'restarted live \(pid \d+\)', 30, proc), read(log)[-3000:]
        fox = FoxgloveClient(f'ws://127.0.0.1:{port}', ['/joint_states'])
        assert fox.wait_for('/joint_states', 10, 30), read(log)[-3000:]
        os.kill(proc.pid, signal.SIGINT)
        code = proc.wait(60)
    finally:
        if fox is not None:
            fox.close()
        stop(proc)
    text = read(log)
    assert code == 0, text[-3000:]
    assert f'[bringup] WARNING: {bag} is incomplete' in text, text[-3000:]
    assert not any(alive(p) for p in soak.child_pids(text).values())
    first = read_joint_stream(bag, progress=False)
    assert len(first.t) > 0
    complete, states = check_bag(Path(second))
    assert complete and states > 10, (complete, states)
    again = read_joint_stream(second, progress=False)
    assert len(again.t) > 10
    assert again.stamp_ns[0] > first.stamp_ns[-1]      # it goes on where the first ended
