"""Defaults that fit any arm (issue 23, finding 1): a UR5 or a Panda configured by the system
file alone, an observer without collision thresholds (detector off, said once, a WARN in its
diagnostics), ``calibrate`` of a foreign arm's bag that carries no thresholds.
"""

import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState

from almega_fto_ros.cli import calibrate
from almega_fto_ros.core import params as P
from almega_fto_ros.core.estimation.stream import build_stream
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.scenario import (ANY_ARM, SYSTEM_FILE, build_model, load_scenario,
                                          thresholds_set)
from almega_fto_ros.recording import BagWriter
from almega_fto_ros.recording.run_bag import joint_state_cdr
from almega_fto_ros.resources import config_path, resolve_package_uri

from rostest import observer_on_description, stop, unique_domain

NS = 1_000_000_000
ARMS = {
    'ur5': 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf',
    'panda': 'package://example-robot-data/robots/panda_description/urdf/panda.urdf',
}
#: The arm's own link names where they are not base_link/tool0.
FRAMES = {'ur5': {}, 'panda': {'base_frame': 'panda_link0', 'tool_frame': 'panda_link8'}}
PER_JOINT = {s.name for node in P.NODES for s in P.SCHEMA[node] if s.per_joint}


def arm_urdf(arm: str) -> str:
    """Return the path of an example-robot-data URDF (skip without the wheel)."""
    pytest.importorskip('cmeel')
    return resolve_package_uri(ARMS[arm])


def free_motion(model: RobotModel, seconds: float = 2.0, rate_hz: float = 500.0):
    """A contact-free driver log of ``model``: q = q0 + 0.3 sin(t), effort = inverse dynamics
    (eq. 1 with no friction and no external torque). Returns (stamps [ns], q, v, effort)."""
    t = np.arange(int(seconds * rate_hz)) / rate_hz
    mid = 0.5 * (model.position_lower + model.position_upper)
    q0 = np.where(np.isfinite(mid), mid, 0.0)
    q = q0 + 0.3 * np.sin(t)[:, None]
    v = 0.3 * np.cos(t)[:, None] * np.ones(model.n)
    a = -0.3 * np.sin(t)[:, None] * np.ones(model.n)
    effort = np.array([pin.rnea(model.pin_model, model.pin_data, q[k], v[k], a[k])
                       for k in range(len(t))])
    return (1_700_000_000 * NS + np.round(t * NS).astype(np.int64)), q, v, effort


def write_states(path: Path, names, stamps, q, v, effort) -> Path:
    """Write the JointStates of a driver's log as a bag (no parameters of ours in it)."""
    with BagWriter(path, clock=lambda: 0.0) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(len(stamps)):
            writer.write('/joint_states', joint_state_cdr(
                int(stamps[k]), names, q[k], v[k], effort[k]), int(stamps[k]))
    return path


def test_system_file_has_no_per_joint_list() -> None:
    """The packaged system file gives numbers only: it fits an arm of any number of joints."""
    lists = {}
    for node in P.NODES:
        for name, value in P.node_params([config_path(SYSTEM_FILE)], node).items():
            if name in PER_JOINT and isinstance(value, list):
                lists[f'{node}.{name}'] = value
    assert not lists, lists


@pytest.mark.parametrize('arm', sorted(ARMS))
def test_any_arm_defaults_build_every_node_for_the_arm(arm) -> None:
    """The any-arm scenario with only the arm's URDF builds the observer, its detector (off)
    and the controller for six (UR5) and seven (Panda) joints."""
    sc = load_scenario(ANY_ARM, {'/**': {'urdf_path': arm_urdf(arm), **FRAMES[arm]}})
    obs = sc.values[P.OBSERVER]
    model = build_model(obs)
    assert model.n == {'ur5': 6, 'panda': 7}[arm]
    np.testing.assert_array_equal(model.friction.coulomb, np.zeros(model.n))
    assert not thresholds_set(obs)
    stream = build_stream(obs, model)
    stamps, q, v, effort = free_motion(model, seconds=0.2)
    for k in range(len(stamps)):  # a residual far above any threshold: never flagged
        out = stream.push(int(stamps[k]), q[k], v[k], effort[k] - 500.0)
        assert out.used and not out.detector.contact and not out.detector.collision
    from almega_fto_ros.core.scenario import build_controller
    build_controller(sc.values[P.CONTROLLER], build_model(sc.values[P.CONTROLLER]))


def test_almega_scenarios_keep_the_almega_values() -> None:
    """The Almega's per-joint friction, gains and thresholds are in its scenarios."""
    sc = load_scenario('default')
    assert sc.values[P.OBSERVER]['friction.coulomb'] == [8.0, 8.0, 4.0]
    assert sc.values[P.CONTROLLER]['kp'] == [40000.0, 40000.0, 10000.0]
    assert sc.values[P.OBSERVER]['collision.collision_threshold'] == [6.21, 5.41, 2.38]
    assert thresholds_set(sc.values[P.OBSERVER])


@pytest.mark.parametrize('arm', sorted(ARMS))
def test_calibrate_a_foreign_bag_without_thresholds(tmp_path, arm) -> None:
    """``calibrate`` of a driver's bag (no parameters of ours in it) with only the arm's URDF:
    thresholds for every joint of the arm, the contact level above the residual's peak."""
    urdf = arm_urdf(arm)
    model = RobotModel.from_urdf_file(urdf, None, **FRAMES[arm])
    stamps, q, v, effort = free_motion(model)
    bag = write_states(tmp_path / 'free.mcap', model.joint_names, stamps, q, v, effort)
    out = tmp_path / 'thresholds.yaml'
    frames = [a for k, v in FRAMES[arm].items() for a in ('--set', f'/**.{k}={v}')]
    code = calibrate.main([str(bag), '--set', f'/**.urdf_path={urdf}', *frames, '--out',
                           str(out), '--no-progress'])
    assert code == 0
    body = yaml.safe_load(out.read_text())['fto_observer']['ros__parameters']
    contact = np.array(body['collision']['contact_threshold'])
    assert contact.shape == (model.n,) and np.all(contact > 0)
    assert np.all(np.array(body['collision']['collision_threshold']) > contact)
    json.dumps(body)


@pytest.mark.ros
def test_observer_without_thresholds_estimates_and_warns(tmp_path) -> None:
    """fto_observer with a UR5 from /robot_description and no thresholds: it publishes
    estimates, logs once that the detector is off and its diagnostics say WARN with the
    message to run calibrate."""
    from almega_fto_ros.nodes.observer_node import NO_THRESHOLDS
    urdf_file = arm_urdf('ur5')
    urdf = Path(urdf_file).read_text()
    model = RobotModel.from_urdf_xml(urdf, None)
    stamps, q, v, effort = free_motion(model, seconds=0.5)
    log = tmp_path / 'observer.log'
    col, pub, proc = observer_on_description(
        unique_domain(), urdf, {'/fto_observer/external_joint_torques': JointState,
                                '/diagnostics': DiagnosticArray}, log)

    def observer_warns() -> bool:
        return any(s.level == DiagnosticStatus.WARN and s.message == NO_THRESHOLDS
                   and any(kv.key == 'detector' and kv.value == 'off' for kv in s.values)
                   for m in list(col.msgs['/diagnostics']) for s in m.status
                   if s.name.endswith('fto_observer'))
    try:
        assert col.wait_for('/diagnostics', 1, 120.0), log.read_text()[-2000:]
        end = time.monotonic() + 120.0
        k = 0
        # the states at about their rate, repeated with later stamps, until the observer's
        # diagnostics (1 Hz, WARN only while states are fresh) have said it
        while not observer_warns():
            assert time.monotonic() < end, [(s.name, s.level, s.message) for m in
                                            col.msgs['/diagnostics'] for s in m.status]
            i = k % len(stamps)
            stamp = int(stamps[i]) + (k // len(stamps)) * (int(stamps[-1] - stamps[0]) + 2 * NS)
            msg = JointState(name=list(model.joint_names))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, NS)
            msg.position, msg.velocity = q[i].tolist(), v[i].tolist()
            msg.effort = effort[i].tolist()
            pub.publish(msg)
            k += 1
            time.sleep(0.002)
        assert col.wait_for('/fto_observer/external_joint_torques', 100, 60.0), \
            log.read_text()[-2000:]
    finally:
        stop(proc)
        col.close()
    text = log.read_text()
    assert text.count(NO_THRESHOLDS) == 1, text[-2000:]
    tau = np.array([m.effort for m in col.msgs['/fto_observer/external_joint_torques']])
    assert tau.shape[1] == 6 and np.all(np.isfinite(tau))
    assert np.abs(tau[-50:]).max() < 0.5, np.abs(tau[-50:]).max(axis=0)


def test_replay_json_counts_contact_and_collision_events(tmp_path) -> None:
    """``replay --json`` on a UR5 bag with two pushes (a small one that only reaches the
    contact level, then one above the collision level): one contact event per push, one
    (latched) collision event, and the time at each level; ``detector: off`` without
    thresholds."""
    urdf = arm_urdf('ur5')
    model = RobotModel.from_urdf_file(urdf, None)
    stamps, q, v, effort = free_motion(model, seconds=3.0)
    t = (stamps - stamps[0]) / NS
    push = np.zeros_like(effort)
    push[(t >= 1.0) & (t < 1.2), 1] = 6.0    # contact level only (5 < 6 < 10 N·m)
    push[(t >= 2.0) & (t < 2.3), 1] = 30.0   # above the collision level
    bag = write_states(tmp_path / 'pushes.mcap', model.joint_names, stamps, q, v,
                       effort - push)
    from almega_fto_ros.cli import replay
    base = [str(bag), '--no-progress', '--from', '0', '--set', f'/**.urdf_path={urdf}']
    out = tmp_path / 'on.json'
    assert replay.main(base + ['--set', 'fto_observer.collision.contact_threshold=5.0',
                               '--set', 'fto_observer.collision.collision_threshold=10.0',
                               '--json', str(out)]) == 0
    col = json.loads(out.read_text())['collision']
    assert col['detector'] == 'on'
    contact, collision = col['levels']['contact'], col['levels']['collision']
    assert contact['events'] == 2, contact
    assert collision['events'] == 1 and collision['first_s'] == pytest.approx(2.0, abs=0.03)
    # the contact level is held while the residual is above it: about the two pushes' 0.5 s
    assert contact['flagged_s'] == pytest.approx(0.5, abs=0.05), contact
    # the collision flag latches: from about 2.0 s to the end (3.0 s)
    assert collision['flagged_s'] == pytest.approx(1.0, abs=0.05), collision
    off = tmp_path / 'off.json'
    assert replay.main(base + ['--json', str(off)]) == 0
    col = json.loads(off.read_text())['collision']
    assert col['detector'] == 'off' and col['levels']['collision']['events'] == 0
    assert col['levels']['contact']['events'] == 0


def test_identify_takes_params_file_and_set_like_the_other_commands(tmp_path, capsys) -> None:
    """identify on a UR5 driver's bag (no parameters of ours) with the model from ``--set``
    and the frames from ``--params-file``, as replay and calibrate take them: the params file
    it writes names the UR5's six joints and the frames given; without any model, the error
    says how to give one."""
    from almega_fto_ros.cli import identify
    from arm_recordings import recording
    model, _, t, q, v, tau = recording('ur5')
    stamps = np.round(t * NS).astype(np.int64) + 1_700_000_000 * NS
    bag = write_states(tmp_path / 'ur5.mcap', model.joint_names, stamps, q, v, tau)
    frames = tmp_path / 'frames.yaml'
    frames.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'base_frame': 'base_link', 'tool_frame': 'wrist_3_link'}}}))
    out = tmp_path / 'ident'
    assert identify.main([str(bag), '--out', str(out), '--params-file', str(frames),
                          '--set', f"/**.urdf_path={arm_urdf('ur5')}"]) == 0
    body = yaml.safe_load((out / 'identified.yaml').read_text())['fto_observer'][
        'ros__parameters']
    assert body['joint_names'] == list(model.joint_names) and len(body['joint_names']) == 6
    assert body['tool_frame'] == 'wrist_3_link'
    printed = capsys.readouterr().out
    assert 'nominal model: the parameters' in printed
    written = body['friction']['model']
    assert f'friction model (written for every joint): {written}' in printed
    for note in (line for line in printed.splitlines() if line.startswith('note: ')):
        if 'friction model' in note:   # a note on friction names the model the file has
            assert f'every joint: {written}' in note and ' used' not in note, note
    assert identify.main([str(bag), '--out', str(tmp_path / 'none')]) == 2
    err = capsys.readouterr().err
    assert '--params-file' in err and '--set /**.urdf_path=' in err, err


def test_friction_notes_say_what_the_file_has() -> None:
    """A joint whose best model is not the robot's is told the file's model and the form its
    own fit is written in; never "X used" when the file says another model."""
    from almega_fto_ros.core.identification import friction_notes
    notes = friction_notes(['j1', 'j7'], ['sigmoid', 'coulomb_viscous'],
                           ['sigmoid', 'coulomb_viscous'], 'sigmoid')
    assert len(notes) == 1 and notes[0].startswith('j7: coulomb_viscous fits this joint best')
    assert 'one friction model for every joint: sigmoid' in notes[0]
    assert 'coulomb_viscous fit is written in sigmoid form' in notes[0]
    assert friction_notes(['j1'], ['stribeck'], ['sigmoid'], 'sigmoid') == [
        'j1: stribeck fits this joint best on its own, but the params file has one friction '
        'model for every joint: sigmoid']
