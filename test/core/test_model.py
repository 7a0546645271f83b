"""Dynamics core: Pinocchio-style identities on seeded random states, loading and errors."""

import numpy as np
import pinocchio as pin
import pytest

from almega_fto_ros.core.dynamics.model import Friction, RobotModel, as_vector
from almega_fto_ros.errors import ModelError, ParameterError

from conftest import DATA


def random_states(model, count=10, seed=0):
    """Yield seeded random (q, v, a) within the joint limits."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = rng.uniform(model.position_lower, model.position_upper)
        yield q, rng.uniform(-2, 2, model.n), rng.uniform(-5, 5, model.n)


def test_gravity_is_rnea_at_rest(any_model):
    """G(q) = rnea(q, 0, 0)."""
    m = any_model
    for q, _, _ in random_states(m):
        z = np.zeros(m.n)
        np.testing.assert_allclose(m.gravity(q), pin.rnea(m.pin_model, m.pin_data, q, z, z),
                                   atol=1e-9)


def test_coriolis_times_velocity_is_nonlinear_effects(any_model):
    """C(q, v) v = rnea(q, v, 0) - G(q)."""
    m = any_model
    for q, v, _ in random_states(m):
        z = np.zeros(m.n)
        expected = pin.rnea(m.pin_model, m.pin_data, q, v, z) - m.gravity(q)
        np.testing.assert_allclose(m.coriolis_matrix(q, v) @ v, expected, atol=1e-9)


def test_property_1_mdot_equals_c_plus_ct(any_model):
    """Property 1, eq. (3): dM/dt = C + C^T, dM/dt by central differences along v."""
    m = any_model
    h = 1e-6
    for q, v, _ in random_states(m):
        mdot = (m.mass_matrix(q + h * v) - m.mass_matrix(q - h * v)) / (2 * h)
        C = m.coriolis_matrix(q, v)
        np.testing.assert_allclose(mdot, C + C.T, atol=1e-6 * max(1.0, np.abs(mdot).max()))
        # and M_dot - 2C is skew-symmetric
        S = mdot - 2 * C
        np.testing.assert_allclose(S, -S.T, atol=1e-5 * max(1.0, np.abs(S).max()))


def test_mass_matrix_symmetric_positive_definite(any_model):
    """M(q) is symmetric positive definite and equals inv(computeMinverse)."""
    m = any_model
    for q, _, _ in random_states(m):
        M = m.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0
        Minv = pin.computeMinverse(m.pin_model, m.pin_data, q)
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        np.testing.assert_allclose(M @ Minv, np.eye(m.n), atol=1e-8)


def test_forward_and_inverse_dynamics_agree(any_model):
    """Eq. (1): forward dynamics inverts inverse dynamics, friction included."""
    m = any_model.copy()
    m.friction = Friction(np.full(m.n, 3.0), np.full(m.n, 2.0), 0.05)
    for q, v, a in random_states(m):
        tau = m.inverse_dynamics(q, v, a)
        np.testing.assert_allclose(m.forward_dynamics(q, v, tau), a, atol=1e-8)
        terms = m.terms(q, v)
        np.testing.assert_allclose(tau, terms.M @ a + terms.C @ v + terms.G + terms.tau_f,
                                   atol=1e-8)


def test_friction_model_eq2():
    """tau_f = F_c tanh(v/eps) + F_v v tends to Coulomb + viscous away from v = 0."""
    f = Friction.from_params(2, coulomb=[5.0, 2.0], viscous=[1.0, 0.5], epsilon=1e-3)
    np.testing.assert_allclose(f.torque(np.array([1.0, -2.0])), [6.0, -3.0], atol=1e-9)
    np.testing.assert_allclose(f.torque(np.zeros(2)), [0.0, 0.0])


def test_tool_jacobian_matches_finite_difference_of_position(any_model):
    """The linear rows of the tool Jacobian are d(tool position)/dq."""
    m = any_model
    h = 1e-6
    for q, _, _ in random_states(m, 5):
        J = m.tool_jacobian(q)
        for i in range(m.n):
            dq = np.zeros(m.n)
            dq[i] = h
            fd = (m.tool_position(q + dq) - m.tool_position(q - dq)) / (2 * h)
            np.testing.assert_allclose(J[:3, i], fd, atol=1e-6)


def test_three_axis_model_equals_locked_six_axis():
    """The 3-axis research model equals the six-axis URDF with the wrist locked at zero."""
    m3 = RobotModel.from_name('almega16_3axis')
    m6 = RobotModel.from_name('almega16', ['joint_1', 'joint_2', 'joint_3'])
    for q, v, _ in random_states(m3):
        np.testing.assert_allclose(m3.mass_matrix(q), m6.mass_matrix(q), atol=1e-9)
        np.testing.assert_allclose(m3.gravity(q), m6.gravity(q), atol=1e-9)
        np.testing.assert_allclose(m3.tool_position(q), m6.tool_position(q), atol=1e-12)


def test_missing_joint_names_are_refused():
    """A joint the URDF lacks raises ModelError naming it and listing the movable joints."""
    with pytest.raises(ModelError, match="no movable joint.*'wrist'.*shoulder"):
        RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'wrist'])


def test_duplicate_joint_names_are_refused_and_empty_means_the_chain():
    """joint_names must be distinct; empty means the URDF's movable joints to the tool."""
    with pytest.raises(ParameterError, match='joint_names'):
        RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'shoulder'])
    model = RobotModel.from_urdf_file(DATA / 'planar2.urdf', [])
    assert model.joint_names == ['shoulder', 'elbow']


def test_joint_order_must_follow_the_chain():
    """Joints listed tip-first are refused with the tree order in the message."""
    with pytest.raises(ModelError, match='base to the tip'):
        RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['elbow', 'shoulder'])


def test_missing_urdf_file_is_refused(tmp_path):
    """A missing URDF file raises ModelError with the path."""
    with pytest.raises(ModelError, match='cannot read URDF file .*nope.urdf'):
        RobotModel.from_urdf_file(tmp_path / 'nope.urdf', ['a'])


def test_unparsable_urdf_is_refused():
    """Text that is not a URDF raises ModelError."""
    with pytest.raises(ModelError, match='cannot parse URDF'):
        RobotModel.from_urdf_xml('<robot name="x"><link', ['a'])


def test_missing_tool_frame_is_refused():
    """A tool frame the URDF lacks raises ModelError naming it."""
    with pytest.raises(ModelError, match="no frame 'flange'"):
        RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'],
                                  tool_frame='flange')


def test_unknown_packaged_model_is_refused():
    """An unknown model name raises ParameterError listing the packaged ones."""
    with pytest.raises(ParameterError, match="parameter 'model' = 'ur5'.*almega16"):
        RobotModel.from_name('ur5')


def test_as_vector_validates_length_sign_and_finiteness():
    """Per-joint arrays: scalars broadcast; wrong length, NaN and sign are refused by name."""
    np.testing.assert_array_equal(as_vector('kp', 2.0, 3), [2.0, 2.0, 2.0])
    with pytest.raises(ParameterError, match="'kp' = \\[1.0, 2.0\\].*3 numbers"):
        as_vector('kp', [1.0, 2.0], 3)
    with pytest.raises(ParameterError, match='finite'):
        as_vector('kp', [1.0, float('nan'), 2.0], 3)
    with pytest.raises(ParameterError, match='> 0'):
        as_vector('kp', [1.0, 0.0, 2.0], 3, positive=True)
    with pytest.raises(ParameterError, match='number'):
        as_vector('kp', 'abc', 3)
