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

The same identification serves docs/REAL_ARM.md's figures on these two arms
(:func:`test_identified_residual_and_calibrated_push`, the UR5 and Panda half of
``test/core/test_pipeline.py``'s path): steps 1 to 4 run once per arm, a module fixture (until
2026-12-25 each of the two tests ran them, 23 s of CPU per arm each time).
"""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from almega_fto_ros.recording.samples import read_joint_stream
from almega_fto_ros.resources import resolve_package_uri

from cli_runs import check_held_out_residuals, OTHER_SEEDS, table_value, tool
from rostest import observer_on_description, stop, unique_domain

pytest.importorskip('cmeel')
#: Offline tools for ~25 s of CPU per arm and a node fed by the test (no real-time bound): CI
#: runs it in the offline stream, before the ROS tests (scripts/test.sh --ci).
pytestmark = pytest.mark.offline_stream
NS = 1_000_000_000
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
#: The offline push run of :func:`test_identified_residual_and_calibrated_push`: its length and
#: the push's start [s], and each arm's measured detection delay [ms] (2026-12-25, on the 1 ms
#: grid; docs/REAL_ARM.md), allowed 1.5 x.
OFFLINE_S, OFFLINE_PUSH_AT = 20.5, 20.0
PUSH_DELAY_MS = {'ur5': 5.0, 'panda': 4.0}
PUSH_DELAY_FACTOR = 1.5
#: The push is flagged within this long of its start [s] (README "Your arm in five commands":
#: 6 ms on both arms, measured 2026-12-25 by this test; 1.5 x).
PUSH_FLAGGED_WITHIN = 1.5 * 0.006


@pytest.fixture(scope='module', params=sorted(ARMS))
def arm_identified(request, tmp_path_factory):
    """Steps 1 to 4 on one arm, once for both tests: excite, the contact-free recording of it
    (the true plant exported beside it), identify, a second contact-free recording. Returns
    (arm, its URDF, the folder)."""
    arm = request.param
    cfg = ARMS[arm]
    tmp = tmp_path_factory.mktemp(arm)
    urdf = resolve_package_uri(cfg['urdf'])
    plant = f'{arm}_real'      # the packaged scenario of the simulated arm (plant, controller)
    # 1. the excitation trajectory
    tool(['excite', '--urdf', urdf, *cfg['flags'], '--harmonics', '4', '--restarts', '1',
          '--max-iter', '40', '--out', tmp / 'excite'])
    exc = yaml.safe_load((tmp / 'excite' / 'excitation.yaml').read_text())
    exc['almega_sim']['ros__parameters']['disturbances'] = ['']      # contact-free
    (tmp / 'play.yaml').write_text(yaml.safe_dump(exc))
    # 2. the arm plays it, recorded
    tool(['simulate', '--scenario', plant, '--params-file', tmp / 'play.yaml',
          '--duration', IDENT_S, '--out', tmp / 'ident.mcap', '--export-plant', tmp / 'plant'])
    # 3. identify
    out = tool(['identify', tmp / 'ident.mcap', '--urdf', urdf, *cfg['flags'],
                '--out', tmp / 'ident'])
    assert 'condition' in out
    # 4. a second free run (calibrate reads it)
    tool(['simulate', '--scenario', plant, '--params-file', tmp / 'ident' / 'identified.yaml',
          '--set', 'almega_sim.disturbances=[""]', *OTHER_SEEDS, '--duration', FREE_S,
          '--out', tmp / 'free.mcap'])
    return arm, urdf, tmp


def test_first_hour(arm_identified, tmp_path, capsys) -> None:
    """excite -> record -> identify -> calibrate -> fto_observer alone: no false positive on a
    new contact-free run, the 150 N push flagged."""
    arm, urdf, tmp = arm_identified
    plant = f'{arm}_real'
    identified = tmp / 'ident' / 'identified.yaml'
    # 4. calibrate with its defaults on the second free run
    thresholds = tmp_path / 'thresholds.yaml'
    tool(['calibrate', tmp / 'free.mcap', '--no-progress', '--params-file', identified,
          '--out', thresholds])
    # 5. a new run: contact-free, then the push; its joint states go to the node
    tool(['simulate', '--scenario', plant, '--params-file', identified, *TEST_SEEDS,
          '--duration', PUSH_AT + 0.3, '--set', f'almega_sim.disturbance.push.t_start={PUSH_AT}',
          '--out', tmp_path / 'test.mcap'])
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


def test_identified_residual_and_calibrated_push(arm_identified, tmp_path, capsys) -> None:
    """docs/REAL_ARM.md's path on the two public URDFs: ``replay --from 70%`` of the
    identification recording with the nominal, the identified and the TRUE plant model
    (``simulate --export-plant``): the identified residual within 1.2x of the true model's
    (the floor the noise sets) for both observers, and at least 5x below the nominal one on
    every joint for the momentum FTO at alpha = 1; ``calibrate --margin 2`` (the 15 s
    calibration run is short) and an offline run with the 150 N push: no false positive, the
    push detected within 1.5 x the arm's measured delay."""
    arm, _, tmp = arm_identified
    ident, identified = tmp / 'ident.mcap', tmp / 'ident' / 'identified.yaml'
    check_held_out_residuals(arm, ident, identified, tmp / 'plant' / 'plant.yaml', tmp_path)
    thresholds = tmp_path / 'thresholds.yaml'
    tool(['calibrate', tmp / 'free.mcap', '--no-progress', '--params-file', identified,
          '--margin', '2.0', '--out', thresholds])
    tool(['simulate', '--scenario', f'{arm}_real', '--params-file', identified,
          '--params-file', thresholds, '--duration', OFFLINE_S, '--set',
          f'almega_sim.disturbance.push.t_start={OFFLINE_PUSH_AT}',
          '--json', tmp_path / 'test.json'])
    col = json.loads((tmp_path / 'test.json').read_text())['collision']
    with capsys.disabled():
        print(f"\n{arm}: thresholds {yaml.safe_load(thresholds.read_text())}; "
              f"collision {col['columns']}")
    assert table_value(col, 'false positives') == 0
    assert table_value(col, 'delay push') <= PUSH_DELAY_FACTOR * PUSH_DELAY_MS[arm], col
