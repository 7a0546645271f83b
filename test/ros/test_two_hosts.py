"""The system split over two hosts (issue 15): two network namespaces joined by a virtual
Ethernet link stand for two machines (own interfaces, own loopback; DDS over UDP only, as
between machines). The simulator and the controller run on "host A", the observer and the
recorder on "host B", each part started by its own ``bringup --only``, discovery opened with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``. The estimates recorded on B equal the offline run to
1e-9 N·m for every sample, as on one host.

Creating network namespaces needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN); elsewhere the test is
skipped with the reason.
"""

import os
import re
import shutil
import signal
import subprocess
import sys
import uuid

import numpy as np
import pytest

from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.recording.reader import read_bag

from rostest import ros_env, unique_domain

NS = 1_000_000_000
SUBNET = '10.231.{}.{}'


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)


def _can_create_netns() -> str:
    """Return '' if network namespaces can be created here, else the reason."""
    if shutil.which('ip') is None:
        return 'the ip command (iproute2) is not installed'
    if os.geteuid() != 0:
        return 'creating network namespaces needs root'
    probe = f'fto_probe_{os.getpid()}'
    result = _ip('netns', 'add', probe)
    if result.returncode != 0:
        return f'ip netns add failed: {result.stderr.strip()}'
    _ip('netns', 'del', probe)
    return ''


@pytest.fixture
def two_hosts():
    """Two network namespaces linked by a veth pair (10.231.N.1/24 and .2/24, multicast
    routed over the link); deleted, with every process left in them, afterwards."""
    reason = _can_create_netns()
    if reason:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    hosts = {'a': f'fto_a_{tag}', 'b': f'fto_b_{tag}'}
    links = {'a': f'vfa{tag}', 'b': f'vfb{tag}'}
    net = 1 + os.getpid() % 250
    try:
        for h in hosts.values():
            assert _ip('netns', 'add', h).returncode == 0
        assert _ip('link', 'add', links['a'], 'type', 'veth', 'peer', 'name',
                   links['b']).returncode == 0
        for k, (side, h) in enumerate(hosts.items(), start=1):
            link = links[side]
            assert _ip('link', 'set', link, 'netns', h).returncode == 0
            for cmd in (['addr', 'add', f'{SUBNET.format(net, k)}/24', 'dev', link],
                        ['link', 'set', link, 'up'], ['link', 'set', 'lo', 'up'],
                        ['route', 'add', '224.0.0.0/4', 'dev', link]):
                result = _ip('-n', h, *cmd)
                assert result.returncode == 0, (cmd, result.stderr)
        yield hosts
    finally:
        for h in hosts.values():
            pids = _ip('netns', 'pids', h).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip('netns', 'del', h)


def _start(host: str, args, env, log):
    fh = open(log, 'w')
    return subprocess.Popen(['ip', 'netns', 'exec', host, sys.executable, *args], env=env,
                            stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def _stop(proc, timeout: float = 30.0) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


def test_two_hosts_same_estimates(two_hosts, tmp_path):
    """Lockstep, 0.5 s: host A ``--only almega_sim,effort_controller --peer-recorder``, host B
    ``--only fto_observer,mcap_recorder --record``; the bag on B holds every state, and every
    estimate equals the offline run's to 1e-9 N·m."""
    env = ros_env(unique_domain())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'  # no shared memory between the "hosts"
    common = ['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'default', '--mode',
              'lockstep', '--duration', '0.5', '--no-status']
    bag = tmp_path / 'b.mcap'
    procs = {}
    try:
        procs['b'] = _start(two_hosts['b'], [*common, '--only', 'fto_observer,mcap_recorder',
                                             '--record', str(bag)], env, tmp_path / 'b.log')
        procs['a'] = _start(two_hosts['a'], [*common, '--only', 'almega_sim,effort_controller',
                                             '--peer-recorder'], env, tmp_path / 'a.log')
        assert procs['a'].wait(240) == 0, (tmp_path / 'a.log').read_text()[-3000:]
        assert _stop(procs['b']) == 0, (tmp_path / 'b.log').read_text()[-3000:]
    finally:
        for proc in procs.values():
            _stop(proc, 5.0)
    log_a = (tmp_path / 'a.log').read_text()
    log_b = (tmp_path / 'b.log').read_text()
    assert 'lockstep run complete' in log_a, log_a[-2000:]
    # released from the graph: host B's recorder on the controller's, the observer's and the
    # simulator's topics
    assert re.search(r'the recorder subscribes to \d+ topics [\d.]+ s after the start; '
                     r'starting almega_sim', log_a), log_a[-2000:]
    assert 'fto_observer' not in log_a.split('[bringup] started')[1].split('\n')[0]
    assert 'almega_sim' not in log_b.split('[bringup] started')[1].split('\n')[0]
    assert 'WARNING' not in log_b, log_b[-2000:]
    est = {m.msg.header.stamp.sec * NS + m.msg.header.stamp.nanosec: np.array(m.msg.effort)
           for m in read_bag(bag, ['/fto_observer/external_joint_torques'])}
    states = list(read_bag(bag, ['/joint_states']))
    offline = run_closed_loop(load_scenario('default'), duration=0.5)
    hat = offline.tau_hat[offline.primary]
    assert len(states) == len(est) == len(offline.t) == 501
    worst = max(float(np.abs(est[int(round(t * NS))] - hat[k]).max())
                for k, t in enumerate(offline.t))
    assert worst < 1e-9, worst
