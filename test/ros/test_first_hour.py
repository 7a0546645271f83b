"""A UR5 or Panda user's first hour, as the README's "Your arm in five commands" tells it.

On each arm (the example-robot-data URDF as the nominal model; a simulated plant with the
``real_arm``-style error of config/scenarios/<arm>_real.yaml: perturbed bodies, a payload, sigmoid
friction, torque and velocity noise, stamp jitter and drops):

1. ``almega-fto excite`` -> the excitation trajectory;
2. the contact-free recording of it (the simulated arm playing it, ``simulate --out``);
3. ``almega-fto identify`` -> identified URDF + identified.yaml;
4. a second contact-free recording, ``almega-fto calibrate`` -> thresholds.yaml (defaults);
5. ``fto_observer`` started alone with nothing but those two params files (and the arm's
   nominal URDF on ``/robot_description``, as robot_state_publisher publishes it), fed a new
   recording's joint states: contact-free, then a 150 N push on the tool.

Passes when the node flags nothing during the contact-free part and flags the push within
:data:`PUSH_FLAGGED_WITHIN` of its start (README: 6 ms on both arms; 1.5 x). The flag's time is
that of the node's own rule (the package's detector with the calibrated thresholds) replayed
over the estimates the node published, to the sample; the node's flag, looked at every 10
states this test publishes, rises in the first or second look after it and in none before the
push.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from almega_fto_ros.cli.main import main as almega_fto
from almega_fto_ros.recording.samples import read_joint_stream
from almega_fto_ros.resources import resolve_package_uri

from rostest import observer_on_description, stop, unique_domain

pytest.importorskip('cmeel')
#: Offline tools for ~25 s of CPU per arm and a node fed by the test (no real-time bound): CI
#: runs it in the offline stream, before the ROS tests (scripts/test.sh --ci).
pytestmark = pytest.mark.offline_stream
NS = 1_000_000_000
OTHER_SEEDS = ['--set', 'almega_sim.noise.seed=11', '--set', 'almega_sim.effort_sensor.seed=12',
               '--set', 'almega_sim.timing.seed=13']
TEST_SEEDS = ['--set', 'almega_sim.noise.seed=21', '--set', 'almega_sim.effort_sensor.seed=22',
              '--set', 'almega_sim.timing.seed=23']
#: Per arm: the URDF and the flags the README's commands take for it.
ARMS = {
    'ur5': dict(urdf='package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf',
                flags=[]),
    'panda': dict(urdf='package://example-robot-data/robots/panda_description/urdf/panda.urdf',
                  flags=['--base-frame', 'panda_link0', '--tool-frame', 'panda_hand_tcp']),
}
IDENT_S, FREE_S, PUSH_AT = 30.0, 15.0, 8.0
#: The push is flagged within this long of its start [s] (README "Your arm in five commands":
#: 6 ms on both arms, measured 2026-12-25 by this test; 1.5 x).
PUSH_FLAGGED_WITHIN = 1.5 * 0.006


def tool(argv, capsys) -> str:
    """Run ``almega-fto ARGV`` and return what it printed; fail with its output otherwise."""
    code = almega_fto([str(a) for a in argv])
    out = capsys.readouterr()
    assert code == 0, f'almega-fto {argv}\n{out.out[-3000:]}\n{out.err[-3000:]}'
    return out.out


@pytest.mark.parametrize('arm', sorted(ARMS))
def test_first_hour(arm, tmp_path, capsys) -> None:
    """excite -> record -> identify -> calibrate -> fto_observer alone: no false positive on a
    new contact-free run, the 150 N push flagged."""
    cfg = ARMS[arm]
    urdf = resolve_package_uri(cfg['urdf'])
    plant = f'{arm}_real'      # the packaged scenario of the simulated arm (plant, controller)
    # 1. the excitation trajectory
    tool(['excite', '--urdf', urdf, *cfg['flags'], '--harmonics', '4', '--restarts', '1',
          '--max-iter', '40', '--out', tmp_path / 'excite'], capsys)
    exc = yaml.safe_load((tmp_path / 'excite' / 'excitation.yaml').read_text())
    exc['almega_sim']['ros__parameters']['disturbances'] = ['']      # contact-free
    (tmp_path / 'play.yaml').write_text(yaml.safe_dump(exc))
    # 2. the arm plays it, recorded
    tool(['simulate', '--scenario', plant, '--params-file', tmp_path / 'play.yaml',
          '--duration', IDENT_S, '--out', tmp_path / 'ident.mcap'], capsys)
    # 3. identify
    tool(['identify', tmp_path / 'ident.mcap', '--urdf', urdf, *cfg['flags'],
          '--out', tmp_path / 'ident'], capsys)
    identified = tmp_path / 'ident' / 'identified.yaml'
    # 4. a second free run, calibrate with its defaults
    free = ['--scenario', plant, '--params-file', identified, '--set',
            'almega_sim.disturbances=[""]']
    tool(['simulate', *free, *OTHER_SEEDS, '--duration', FREE_S,
          '--out', tmp_path / 'free.mcap'], capsys)
    thresholds = tmp_path / 'thresholds.yaml'
    tool(['calibrate', tmp_path / 'free.mcap', '--no-progress', '--params-file', identified,
          '--out', thresholds], capsys)
    # 5. a new run: contact-free, then the push; its joint states go to the node
    tool(['simulate', '--scenario', plant, '--params-file', identified, *TEST_SEEDS,
          '--duration', PUSH_AT + 0.3, '--set', f'almega_sim.disturbance.push.t_start={PUSH_AT}',
          '--out', tmp_path / 'test.mcap'], capsys)
    stream = read_joint_stream(tmp_path / 'test.mcap', progress=False)
    flags, estimates = observer_flags(stream, Path(urdf).read_text(),
                                      [identified, thresholds], tmp_path)
    flag_at = detected_at(estimates, yaml.safe_load(thresholds.read_text()))
    t = np.asarray(stream.t)
    before = [k for k, flagged in flags if flagged and t[k] < PUSH_AT]
    after = [k for k, flagged in flags if flagged and t[k] >= PUSH_AT]
    with capsys.disabled():
        print(f"\n{arm}: thresholds {yaml.safe_load(thresholds.read_text())['fto_observer']}"
              f"\n{arm}: flagged before the push at {[float(t[k]) for k in before[:5]]}, push "
              f"flagged {flag_at - PUSH_AT if flag_at is not None else None} s after its "
              f"start (seen by the batch ending {float(t[after[0]]) if after else None} s)")
    assert not before, [float(t[k]) for k in before[:10]]
    assert after and flag_at is not None, [float(t[k]) for k in after[:3]]
    assert PUSH_AT <= flag_at <= PUSH_AT + PUSH_FLAGGED_WITHIN, flag_at
    # the node's own flag: seen at the first look (every 10 states) after that sample, or the
    # next one (the flag, a second topic, may arrive after the estimate the look waited for);
    # the stamps carry the plant's jitter
    assert flag_at - 0.002 <= t[after[0]] <= flag_at + 0.020, (flag_at, float(t[after[0]]))


def detected_at(estimates: list, thresholds: dict):
    """Return the stamp [s] at which the package's detector with the ``thresholds`` file's
    parameters enters the collision level over ``estimates`` (the node's rule), None if never."""
    from almega_fto_ros.core.scenario import build_detector
    values = {f'collision.{k}': v for k, v in
              thresholds['fto_observer']['ros__parameters']['collision'].items()}
    detector = build_detector(values, len(estimates[0].effort))
    for m in sorted(estimates, key=lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)):
        t = m.header.stamp.sec + m.header.stamp.nanosec / NS
        if detector.update(t, np.array(m.effort)).collision:
            return t
    return None


def observer_flags(stream, urdf: str, params, tmp_path: Path) -> list:
    """Start fto_observer with only ``params``, feed it the stream; return ((state index,
    collision flag seen after publishing up to it) per batch of 10 states, the estimates the
    node published)."""
    log = tmp_path / 'observer.log'
    col, pub, proc = observer_on_description(
        unique_domain(), urdf, {'/fto_observer/external_joint_torques': JointState,
                                '/fto_observer/collision': Bool}, log, params)
    names = list(stream.joint_names)
    estimates = col.msgs['/fto_observer/external_joint_torques']
    flags = []
    try:
        while pub.get_subscription_count() < 1 or col.subs[
                '/fto_observer/external_joint_torques'].get_publisher_count() < 1:
            assert proc.poll() is None, log.read_text()[-3000:]
            col.wait_for('/fto_observer/external_joint_torques', 1, 0.05)
        for k in range(len(stream.t)):
            msg = JointState(name=names)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stream.stamp_ns[k]), NS)
            msg.position = [float(x) for x in stream.q[k]]
            msg.velocity = [float(x) for x in stream.v[k]]
            msg.effort = [float(x) for x in stream.effort[k]]
            pub.publish(msg)
            if k % 10 == 9 or k == len(stream.t) - 1:
                # the node answers every used state (the first primes nothing: q_dot given)
                assert col.wait_for('/fto_observer/external_joint_torques', k + 1, 60.0), (
                    len(estimates), k, log.read_text()[-3000:])
                flags.append((k, any(m.data for m in col.msgs['/fto_observer/collision'])))
    finally:
        stop(proc)
        col.close()
    text = log.read_text()
    assert 'no collision thresholds' not in text, text[-2000:]
    return flags, list(estimates)
