"""A driver's joint states, offline (issue 12, items 2 and 3): the default joints of a URDF,
the gravity vector, extra joints, states without velocities, any rate with jitter.

The same rules run in ``fto_observer`` (test_deployment feeds it such a stream on the wire).
"""

import numpy as np
import pinocchio as pin
import pytest
from sensor_msgs.msg import JointState

from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.estimation.stream import EstimationStream, run_stream
from almega_fto_ros.core.dynamics.model import RobotModel, chain_joint_names
from almega_fto_ros.core.estimation.observers import make_observer
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.errors import MessageError, ParameterError
from almega_fto_ros.nodes.conversions import JointStateMapper, in_namespace
from almega_fto_ros.resources import resolve_package_uri

pytest.importorskip('cmeel')
UR5 = 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'
PANDA = 'package://example-robot-data/robots/panda_description/urdf/panda.urdf'
NS = 1_000_000_000


def test_default_joints_are_the_chain_to_the_tool():
    """Without joint_names a URDF's actuated joints are its movable joints from the root to
    tool_frame: the UR5's six; the Panda's seven, not its two finger joints (a side branch);
    every movable joint when the URDF has no such frame."""
    ur5 = RobotModel.from_urdf_file(resolve_package_uri(UR5), None)
    assert ur5.joint_names == ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
                               'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint']
    panda = RobotModel.from_urdf_file(resolve_package_uri(PANDA), [],
                                      base_frame='panda_link0', tool_frame='panda_hand')
    assert panda.joint_names == [f'panda_joint{i}' for i in range(1, 8)] and panda.n == 7
    full = pin.buildModelFromUrdf(str(resolve_package_uri(PANDA)))
    assert chain_joint_names(full, 'no_such_frame')[-2:] == ['panda_finger_joint1',
                                                             'panda_finger_joint2']


def test_gravity_vector_for_a_wall_mounted_arm():
    """gravity [m/s²] in the base frame: G(q) is linear in it; a plant mounted on a wall
    (gravity along base x) observed with the upright default reads its gravity as a
    disturbance of hundreds of N·m, observed with the same vector it is exact again."""
    model = RobotModel.from_name('almega16_3axis')
    q = np.array([0.3, -0.4, 0.5])
    upright = model.gravity(q)
    model.set_gravity([0.0, 0.0, -2 * 9.81])
    np.testing.assert_allclose(model.gravity(q), 2 * upright, rtol=1e-12)
    with pytest.raises(ParameterError, match='gravity'):
        model.set_gravity([0.0, float('nan'), 1.0])
    wall = {'/**': {'gravity': [9.81, 0.0, 0.0]}}
    same = run_closed_loop(load_scenario('default', wall), duration=1.0)
    mixed = load_scenario('default', {'almega_sim': {'gravity': [9.81, 0.0, 0.0]}})
    wrong = run_closed_loop(mixed, duration=1.0)
    late = same.t >= 0.5
    err_same = np.abs(same.tau_hat[same.primary] - same.tau_d)[late].max()
    err_wrong = np.abs(wrong.tau_hat[wrong.primary] - wrong.tau_d)[late].max()
    assert err_same < 0.05, err_same
    assert err_wrong > 100.0, err_wrong


def test_mapper_ignores_extra_joints_and_maps_any_order():
    """A driver's joint_states with a gripper joint, in another order: the arm's joints are
    taken by name, the extra one ignored; a missing arm joint is still refused."""
    mapper = JointStateMapper(['j1', 'j2', 'j3'])
    msg = JointState(name=['gripper', 'j3', 'j1', 'j2'], position=[9.0, 3.0, 1.0, 2.0],
                     velocity=[], effort=[0.5, 30.0, 10.0, 20.0])
    _, q, v, effort = mapper.convert(msg, need_effort=True, need_velocity=False)
    assert q.tolist() == [1.0, 2.0, 3.0] and effort.tolist() == [10.0, 20.0, 30.0]
    assert v is None
    with pytest.raises(MessageError, match='empty velocity'):
        mapper.convert(msg)
    with pytest.raises(MessageError, match=r"missing joints \['j2'\]"):
        mapper.convert(JointState(name=['j1', 'j3', 'gripper'], position=[1.0, 2.0, 3.0],
                                  velocity=[0.0] * 3))
    msg.position[0] = float('nan')  # the ignored joint's value does not matter
    mapper.convert(msg, need_velocity=False)


def test_in_namespace_keeps_the_global_topics():
    assert in_namespace('/joint_states', '/left_arm') == '/left_arm/joint_states'
    assert in_namespace('/clock', '/left_arm') == '/left_arm/clock'
    assert in_namespace('/diagnostics', '/a/b') == '/diagnostics'
    assert in_namespace('/joint_states', '') == '/joint_states'


def _stream(rate_hz=0.0, velocity_filter=0.0):
    model = RobotModel.from_name('almega16_3axis')
    obs = make_observer('fto_momentum', model, K1=200.0, K2=1.0e4, alpha=1.0)
    return EstimationStream(obs, CollisionDetector.from_params(3, 50.0, 80.0), rate_hz,
                            0.05, velocity_filter=velocity_filter), model


def _driver_log(model, rate_hz, seconds, jitter, seed=0):
    """States of q = 0.4 sin(t) on every joint at ``rate_hz`` with stamp jitter; effort from
    the inverse dynamics plus a constant external torque (returned)."""
    rng = np.random.default_rng(seed)
    h = 1.0 / rate_hz
    t = np.arange(int(seconds * rate_hz)) * h
    t = t + rng.uniform(-jitter, jitter, t.shape) * h
    t[0] = 0.0
    q = 0.4 * np.sin(t)[:, None] * np.ones(model.n)
    v = 0.4 * np.cos(t)[:, None] * np.ones(model.n)
    a = -0.4 * np.sin(t)[:, None] * np.ones(model.n)
    tau_ext = np.array([5.0, -8.0, 2.0])
    # tau + tau_ext = M a + C v + G (eq. 1, no friction): the actuators supply the rest.
    effort = np.array([pin.rnea(model.pin_model, model.pin_data, q[k], v[k], a[k]) - tau_ext
                       for k in range(len(t))])
    stamps = np.round(t * NS).astype(np.int64)
    return stamps, q, v, effort, tau_ext


def test_rate_learned_from_jittered_stamps():
    """No rate_hz: the period is the median of the first steps (500 Hz stamps with +-20 %
    jitter give 2 ms to within 0.2 ms), after which a dropped state counts as a gap."""
    stream, model = _stream()
    stamps, q, v, effort, tau_ext = _driver_log(model, 500.0, 1.0, 0.2)
    keep = np.ones(len(stamps), dtype=bool)
    keep[200:203] = False  # three states lost: one gap of 4 periods
    res = run_stream(stream, stamps[keep], q[keep], v[keep], effort[keep])
    assert abs(stream.rate_hz - 500.0) < 50.0, stream.rate_hz
    assert res.counters['gaps'] == 1 and res.counters['states_missed'] == 3, res.counters
    assert res.counters['gap_resets'] == 0
    # the effort is sampled, not held over the jittered interval: about 1 % off
    np.testing.assert_allclose(res.tau_hat[-1], tau_ext, atol=0.1)


@pytest.mark.parametrize('T', [0.0, 0.005])
def test_velocity_from_positions_and_its_lag(T):
    """States without velocities: q_dot from the position difference through the low-pass
    (velocity_filter T); the first state primes, the observer starts on the second; the
    velocity lags the true one by h/2 + T (module docstring), and the estimate of a constant
    external torque is as good as with measured velocities to within the lag's effect."""
    stream, model = _stream(velocity_filter=T)
    stamps, q, v, effort, tau_ext = _driver_log(model, 1000.0, 2.0, 0.0)
    lag = 0.0005 + T
    got = []
    for k in range(len(stamps)):
        out = stream.push(int(stamps[k]), q[k], None, effort[k])
        if k == 0:
            assert out.primed and not out.used
        elif k == 1:
            assert out.initialised
        got.append(stream._v_filt.copy() if stream._v_filt is not None else np.full(3, np.nan))
    got = np.array(got)
    t = stamps / NS
    late = t > 0.5
    expected = 0.4 * np.cos(t - lag)
    assert np.abs(got[late, 0] - expected[late]).max() < 2e-4 * (1 + 100 * T)
    assert np.abs(got[late, 0] - 0.4 * np.cos(t[late])).max() > 0.3 * 0.4 * lag
    np.testing.assert_allclose(stream.observer.tau_d_hat, tau_ext, atol=0.05 + 20 * T)


def test_raw_outputs_decode_as_the_messages():
    """The observer publishes its per-state outputs as CDR bytes (nodes.raw_messages.RawStamped):
    they deserialize to the messages it used to publish, stamp and values included."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from almega_fto_ros.nodes.raw_messages import RawStamped
    names = ['joint_1', 'joint_2', 'joint_3']
    raw = RawStamped(lambda x: JointState(name=names, effort=x), 3)
    msg = deserialize_message(raw([1.5, -2.25, 3e-9], ns=12 * NS + 345), JointState)
    assert list(msg.name) == names and list(msg.effort) == [1.5, -2.25, 3e-9]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    assert len(msg.position) == len(msg.velocity) == 0
    state = RawStamped(lambda p, v, e: JointState(name=names, position=p, velocity=v, effort=e),
                       3, blocks=3)
    msg = deserialize_message(state([1, 2, 3], [4, 5, 6], [7, 8, 9], ns=NS), JointState)
    assert (list(msg.position), list(msg.velocity), list(msg.effort)) == (
        [1, 2, 3], [4, 5, 6], [7, 8, 9])

    def wrench(x):
        msg = WrenchStamped()
        msg.header.frame_id = 'base_link'
        f, t = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z, t.x, t.y, t.z = x
        return msg
    w = deserialize_message(RawStamped(wrench, 6)([1, 2, 3, 4, 5, 6], ns=7 * NS),
                            WrenchStamped)
    assert w.header.frame_id == 'base_link' and w.header.stamp.sec == 7
    assert (w.wrench.force.x, w.wrench.force.z, w.wrench.torque.x, w.wrench.torque.z) == (
        1, 3, 4, 6)

    def array(x):
        msg = Float64MultiArray(data=x)
        msg.layout.dim = [MultiArrayDimension(label='joints', size=3, stride=3)]
        return msg
    a = deserialize_message(RawStamped(array, 3, stamped=False)([7.0, 8.0, 9.0]),
                            Float64MultiArray)
    assert list(a.data) == [7.0, 8.0, 9.0] and a.layout.dim[0].label == 'joints'


def test_raw_contact_truth_decodes_and_stamps_are_read_from_the_bytes():
    """The simulator's contact ground truth as CDR bytes (PointStamped, Vector3Stamped: the
    three values end the message) deserializes to the values and the frame; bringup reads a
    state's stamp from its bytes (``conversions.cdr_stamp_ns``), and a payload too short for a
    stamp is a MessageError, not a crash of its watch."""
    from geometry_msgs.msg import Point, PointStamped, Vector3, Vector3Stamped
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Header

    from almega_fto_ros.errors import MessageError
    from almega_fto_ros.nodes.conversions import cdr_stamp_ns
    from almega_fto_ros.nodes.raw_messages import RawStamped
    point = RawStamped(lambda x: PointStamped(header=Header(frame_id='base_link'),
                                              point=Point(x=x[0], y=x[1], z=x[2])), 3)
    p = deserialize_message(point([0.5, -0.25, 1e-3], ns=3 * NS + 7), PointStamped)
    assert (p.point.x, p.point.y, p.point.z) == (0.5, -0.25, 1e-3)
    assert p.header.frame_id == 'base_link' and (p.header.stamp.sec,
                                                 p.header.stamp.nanosec) == (3, 7)
    depth = RawStamped(lambda x: Vector3Stamped(header=Header(frame_id='base_link'),
                                                vector=Vector3(x=x[0], y=x[1], z=x[2])), 3)
    d = deserialize_message(depth([0.0, 2e-4, -1.0], ns=NS), Vector3Stamped)
    assert (d.vector.x, d.vector.y, d.vector.z) == (0.0, 2e-4, -1.0)
    state = JointState(name=['a'], effort=[1.0])
    state.header.stamp.sec, state.header.stamp.nanosec = 1_798_000_000, 999_999_999
    assert cdr_stamp_ns(serialize_message(state)) == 1_798_000_000 * NS + 999_999_999
    assert cdr_stamp_ns(point([0, 0, 0], ns=42)) == 42
    with pytest.raises(MessageError, match='malformed CDR'):
        cdr_stamp_ns(b'\x00\x01\x00\x00\x01')
