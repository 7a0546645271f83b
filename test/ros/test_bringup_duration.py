"""``bringup --duration`` is the run, not the wall clock (issue 32), and bringup learns that the
recorder is ready from the ROS graph, not from its log (issue 33, item 3).

- A real-time ``bringup --duration 2 --record`` with the recorder's log silenced gives a bag
  with at least 95 % of 2 s x 250 Hz states on ``/joint_states`` and on each observer topic,
  from the first state (stamped t = 0) on.
- A run with a duration that produced no state exits 1 and says so (and how many states the
  bag holds).

Both wait for bringup's own end (it ends by itself): no bound on wall-clock time.
"""

import re
import subprocess
import sys
from collections import Counter

import pytest

from almega_fto_ros.recording import read_bag

from rostest import ros_env, unique_domain

NS = 1_000_000_000
RATE = 250.0
DURATION = 2.0
#: The observer's outputs, one message per state at 250 Hz.
OBSERVER_TOPICS = ('/fto_observer/external_torque', '/fto_observer/external_joint_torques',
                   '/fto_observer/external_wrench', '/fto_observer/collision')
#: bringup with the recorder's log silenced (rcl log level fatal: its "recording <topic>"
#: lines are gone); the arguments are bringup's.
SILENCED = '''
import sys
from almega_fto_ros.cli import bringup
from almega_fto_ros.system import supervisor
plain = supervisor.supervise
def silenced(options, cmds, env, *args, **kwargs):
    cmds['mcap_recorder'] += ['--log-level', 'fatal']
    return plain(options, cmds, env, *args, **kwargs)
supervisor.supervise = silenced
sys.exit(bringup.main(sys.argv[1:]))
'''


def run_bringup(args, tmp_path, silenced=False, timeout=300):
    """Run bringup to its end; return (exit status, output)."""
    cmd = [sys.executable] + (['-c', SILENCED] if silenced else
                              ['-m', 'almega_fto_ros.cli.bringup']) + args
    proc = subprocess.Popen(cmd, env=ros_env(unique_domain()), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                            cwd=tmp_path)
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    (tmp_path / 'bringup.log').write_text(out)
    return proc.returncode, out


def stamp(msg) -> int:
    """Return a stamped message's header stamp [ns]."""
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


@pytest.mark.realtime
def test_realtime_duration_records_its_states_with_the_recorder_log_silenced(tmp_path):
    """``bringup --duration 2 --record BAG`` in real time, the recorder's log silenced: exit 0,
    the bag holds >= 95 % of 2 s x 250 Hz states on /joint_states and on each observer
    topic, its first state and first estimate are stamped t = 0 (recorded from the first
    state), and bringup's line names the states the bag holds. On the code before issue 32
    this run recorded no state (the 2 s ran out during the start-up)."""
    bag = tmp_path / 'run.mcap'
    code, out = run_bringup(['--duration', repr(DURATION), '--no-status', '--record',
                             str(bag)], tmp_path, silenced=True)
    tail = out[-4000:]
    assert code == 0, tail
    assert not re.search(r'\[mcap_recorder\].*recording /', out), 'the log was not silenced'
    assert 'the recorder subscribes to' in out, tail   # released from the graph
    counts, first = Counter(), {}
    for m in read_bag(bag, ('/joint_states', '/fto_observer/external_joint_torques')
                      + OBSERVER_TOPICS):
        counts[m.topic] += 1
        if m.topic not in first and hasattr(m.msg, 'header'):
            first[m.topic] = stamp(m.msg)
    wanted = 0.95 * DURATION * RATE
    for topic in ('/joint_states',) + OBSERVER_TOPICS:
        assert counts[topic] >= wanted, (topic, counts, tail)
    assert first['/joint_states'] == 0 and first['/fto_observer/external_joint_torques'] == 0, (
        first, tail)
    said = re.search(r'complete; (\d+) states \(/joint_states\)', out)
    assert said and int(said.group(1)) == counts['/joint_states'], tail


def test_a_run_with_a_duration_and_no_state_exits_1_and_says_so(tmp_path):
    """A simulator that never starts (``start_paused`` and nobody calls ``~/start``): with
    ``--duration`` bringup gives up after ``--start-timeout``, says that no state came and
    that the bag holds 0 states, and exits 1 (before issue 32: exit 0 and "complete")."""
    bag = tmp_path / 'run.mcap'
    code, out = run_bringup(['--duration', '2', '--start-timeout', '3', '--no-status',
                             '--set', 'almega_sim.start_paused=true', '--record', str(bag)],
                            tmp_path)
    tail = out[-4000:]
    assert code == 1, tail
    assert re.search(r'\[bringup\] ERROR: no state [\d.]+ s after the start '
                     r'\(--start-timeout 3\)', out), tail
    assert 'complete; 0 states (/joint_states)' in out, tail
