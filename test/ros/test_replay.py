"""``replay`` and ``calibrate``: a recorded stream through the observer node's own rules.

The key property: replaying a bag gives exactly what ``fto_observer`` publishes for the same
messages (jittered stamps, gaps, effort noise), checked by feeding a running node the states
of the bag and comparing its estimates with the ``replay --out`` bag, value for value.
"""

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState

from almega_fto_ros.cli import calibrate as calibrate_cli
from almega_fto_ros.cli import replay as replay_cli
from almega_fto_ros.offline.replay import configuration
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.recording import read_bag
from almega_fto_ros.recording.run_bag import write_run_bag
from almega_fto_ros.recording.samples import read_joint_stream

from rostest import ROOT, Collector, ros_env, start, stop, unique_domain

NS = 1_000_000_000
OBSERVER_TOPIC = '/fto_observer/external_joint_torques'


@pytest.fixture(scope='module')
def real_bag(tmp_path_factory):
    """A 3 s real_arm run (model error, torque noise, stamp jitter, drops) as a bag."""
    tmp = tmp_path_factory.mktemp('replay')
    sc = load_scenario('real_arm', {'almega_sim': {'duration': 3.0}})
    result = run_closed_loop(sc, ['fto_momentum'])
    path = write_run_bag(result, tmp / 'real_arm.mcap', values=sc.values)
    return path, result, sc


def _replay(argv, capsys):
    code = replay_cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_replay_of_the_offline_run_reproduces_its_estimates(real_bag, tmp_path, capsys):
    path, result, _ = real_bag
    code, out, err = _replay([str(path), '--no-progress', '--json', str(tmp_path / 'r.json'),
                              '--out', str(tmp_path / 'est.mcap')], capsys)
    assert code == 0, err
    fig = json.loads((tmp_path / 'r.json').read_text())
    assert fig['joints'] == ['joint_1', 'joint_2', 'joint_3']
    assert set(fig['residual']) == {'rms', 'max', 'p999'} and 'error' in fig
    est = {m.msg.header.stamp.sec * NS + m.msg.header.stamp.nanosec: np.array(m.msg.effort)
           for m in read_bag(tmp_path / 'est.mcap', [OBSERVER_TOPIC])}
    rec = result.received
    stamps = np.round(result.stamp[rec] * 1e9).astype(np.int64)
    offline = result.tau_hat['fto_momentum'][rec]
    assert len(est) == len(stamps)
    assert max(np.max(np.abs(est[int(s)] - e)) for s, e in zip(stamps, offline)) == 0.0
    # the figures are those of the estimates on the scored part (t >= 0.5 s)
    t = result.stamp[rec] - result.stamp[rec][0]
    r = offline[t >= 0.5]
    assert fig['residual']['rms'] == pytest.approx(np.sqrt(np.mean(r ** 2, axis=0)).tolist(),
                                                   rel=1e-9)
    assert 'gaps' in out and 'x real time' in out


def test_replay_equals_the_observer_node_message_for_message(real_bag, tmp_path, capsys):
    """Feed a running fto_observer the bag's states one at a time (each estimate awaited, so
    nothing is lost whatever the load) and compare with ``replay --out``: identical."""
    path, _, _ = real_bag
    stream = read_joint_stream(path, progress=False)
    assert replay_cli.main([str(path), '--no-progress', '--out', str(tmp_path / 'e.mcap')]) == 0
    capsys.readouterr()
    replayed = {m.msg.header.stamp.sec * NS + m.msg.header.stamp.nanosec: list(m.msg.effort)
                for m in read_bag(tmp_path / 'e.mcap', [OBSERVER_TOPIC])}
    params = tmp_path / 'obs.yaml'
    # lockstep_readers: the first estimate waits until the observer's writer matched this
    # test's reader (the test sees only its own side matched; a first estimate published
    # before the other side matched would be lost, and the comparison is message for message)
    params.write_text(yaml.safe_dump({'fto_observer': {'ros__parameters': {
        'rate_hz': 1000.0, 'mode': 'lockstep',
        'lockstep_readers': ['external_joint_torques=1']}}}))
    domain = unique_domain()
    col = Collector(domain, {OBSERVER_TOPIC: JointState})
    pub = col.node.create_publisher(JointState, '/joint_states', 100)
    proc = start(['-m', 'almega_fto_ros.nodes.observer_node', '--ros-args', '--params-file',
                  str(ROOT / 'config' / 'almega_fto.yaml'), '--params-file', str(params)],
                 ros_env(domain), tmp_path / 'observer.log')
    try:
        end = time.monotonic() + 30
        while pub.get_subscription_count() < 1 or not col.matched():
            assert time.monotonic() < end, (tmp_path / 'observer.log').read_text()
            time.sleep(0.05)
        msg = JointState(name=list(stream.joint_names))
        batch = 40          # below the node's keep-last depth (100): nothing can be dropped
        for first in range(0, len(stream.t), batch):
            last = min(first + batch, len(stream.t))
            for k in range(first, last):
                ns = int(stream.stamp_ns[k])
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, NS)
                msg.position = stream.q[k].tolist()
                msg.velocity = stream.v[k].tolist()
                msg.effort = stream.effort[k].tolist()
                pub.publish(msg)
            assert col.wait_for(OBSERVER_TOPIC, last, timeout=60.0), \
                (tmp_path / 'observer.log').read_text()
    finally:
        stop(proc)
    node = {m.header.stamp.sec * NS + m.header.stamp.nanosec: list(m.effort)
            for m in col.msgs[OBSERVER_TOPIC]}
    col.close()
    assert len(node) == len(replayed) == len(stream.t)
    assert node == replayed


def test_calibrate_writes_thresholds_that_replay_loads(real_bag, tmp_path, capsys):
    path, _, _ = real_bag
    out = tmp_path / 'thresholds.yaml'
    assert calibrate_cli.main([str(path), '--no-progress', '--set', 'fto_observer.observer=gmo',
                               '--margin', '1.5', '--out', str(out)]) == 0
    text = capsys.readouterr().out
    tree = yaml.safe_load(out.read_text())['fto_observer']['ros__parameters']
    assert tree['observer'] == 'gmo' and 'K0' in tree
    contact = np.array(tree['collision']['contact_threshold'])
    collision = np.array(tree['collision']['collision_threshold'])
    assert np.allclose(collision, 1.5 * contact, rtol=1e-3) and np.all(contact >= 0.5)
    assert 'contact [N·m]' in text
    # the residual's peak over the whole recording (calibrate's default), times the margin
    code, _, _ = _replay([str(path), '--no-progress', '--set', 'fto_observer.observer=gmo',
                          '--from', '0', '--json', str(tmp_path / 'g.json')], capsys)
    assert code == 0
    peak = np.array(json.loads((tmp_path / 'g.json').read_text())['residual']['max'])
    assert contact == pytest.approx(np.maximum(1.5 * peak, 0.5), rel=1e-3)
    # replaying with the calibrated file: no flag on the part it was calibrated on
    code, _, _ = _replay([str(path), '--no-progress', '--params-file', str(out), '--json',
                          str(tmp_path / 'c.json')], capsys)
    assert json.loads((tmp_path / 'c.json').read_text())['collision']['flagged_states'] == 0
    # never overwritten without --overwrite
    assert calibrate_cli.main([str(path), '--no-progress', '--out', str(out)]) == 2
    assert 'exist' in capsys.readouterr().err


@pytest.mark.parametrize('extra, message', [
    (['--topic', '/nope'], '/nope'),
    (['--joints', 'joint_1,elbow'], 'elbow'),
    (['--from', '500s'], '--from'),
    (['--from', '0.7'], "'0.7s' (seconds) or '70%'"),
    (['--set', 'fto_observer.observer=gmo', '--set', 'fto_observer.K0=-1'], 'K0'),
])
def test_replay_bad_input_is_one_line_and_exit_2(real_bag, capsys, extra, message):
    path, _, _ = real_bag
    code, _, err = _replay([str(path), '--no-progress'] + extra, capsys)
    assert code == 2
    lines = [line for line in err.splitlines() if line.startswith('replay: error:')]
    assert len(lines) == 1 and message in lines[0], err


def test_replay_command_line_missing_bag_exits_2(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'almega_fto_ros.cli.replay',
                           str(tmp_path / 'none.mcap')], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and 'replay: error:' in proc.stderr


def test_configuration_from_a_bringup_bag_keeps_the_schema_parameters(tmp_path):
    """A bag of ``bringup --record`` carries node-only parameters (mode, wait_subscribers) and
    the recorder's section: replay takes the nodes' schema parameters from it."""
    tree = {'almega_sim': {'ros__parameters': {'mode': 'lockstep', 'wait_subscribers': 3,
                                               'rate_hz': 500.0}},
            'fto_observer': {'ros__parameters': {'mode': 'lockstep', 'observer': 'gmo',
                                                 'K0': 50.0}},
            'mcap_recorder': {'ros__parameters': {'output': 'x.mcap'}}}
    options = replay_cli.stream_options(replay_cli.parse_args(['bag.mcap']))
    sc = configuration(options, {'almega_fto_ros': {'params_yaml': yaml.safe_dump(tree)}})
    obs = sc.values['fto_observer']
    assert obs['observer'] == 'gmo' and obs['K0'] == 50.0
    assert sc.values['almega_sim']['rate_hz'] == 500.0
