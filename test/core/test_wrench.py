"""Tests of the joint-torque to tool-wrench mapping tau_d = J^T F_ext, damped near singularity."""

from pathlib import Path

import numpy as np
import pytest

from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation.wrench import WrenchEstimator
from almega_fto_ros.errors import MessageError, ParameterError

DATA = Path(__file__).resolve().parents[1] / 'data'
ALMEGA = Path(__file__).resolve().parents[2] / 'urdf' / 'almega16.urdf'
JOINTS6 = [f'joint_{i}' for i in range(1, 7)]

# A generic 6R arm (anthropomorphic with a spherical-like wrist), kinematics only, so that the
# 6-D case is tested whether or not the Almega 16 description is present.
_AXES = ['0 0 1', '0 1 0', '0 1 0', '1 0 0', '0 1 0', '1 0 0']
_OFFSETS = ['0 0 0.3', '0 0 0.2', '0.5 0 0', '0.3 0 0.05', '0.2 0 0', '0.1 0 0']
ARM6_URDF = '<?xml version="1.0"?>\n<robot name="arm6">\n  <link name="base_link"/>\n' + ''.join(
    f'  <joint name="joint_{i + 1}" type="revolute">\n'
    f'    <parent link="{"base_link" if i == 0 else f"link_{i}"}"/>\n'
    f'    <child link="link_{i + 1}"/>\n'
    f'    <origin xyz="{_OFFSETS[i]}" rpy="0 0 0"/>\n    <axis xyz="{_AXES[i]}"/>\n'
    f'    <limit lower="-3" upper="3" effort="100" velocity="3"/>\n  </joint>\n'
    f'  <link name="link_{i + 1}">\n    <inertial><mass value="1.0"/>'
    f'<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>\n'
    f'  </link>\n' for i in range(6)) + (
    '  <joint name="tool_joint" type="fixed">\n    <parent link="link_6"/>\n'
    '    <child link="tool0"/>\n    <origin xyz="0.1 0 0" rpy="0 0 0"/>\n  </joint>\n'
    '  <link name="tool0"/>\n</robot>\n')


@pytest.fixture(scope='module')
def planar2() -> RobotModel:
    """Load the 2-link vertical planar arm of test/data."""
    return RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'])


def regular_q(model: RobotModel, rng: np.random.Generator, rows: slice,
              sigma: float = 0.1) -> np.ndarray:
    """Draw a configuration whose mapped Jacobian rows have sigma_min >= sigma."""
    while True:
        q = rng.uniform(-2.0, 2.0, model.n)
        Jm = model.tool_jacobian(q)[rows]
        if np.linalg.svd(Jm, compute_uv=False)[min(Jm.shape) - 1] >= sigma:
            return q


def check_wrench_recovery(model: RobotModel, seed: int, trials: int = 20) -> None:
    """Check that a random wrench F is recovered from tau = J^T F to 1e-9 relative."""
    rng = np.random.default_rng(seed)
    est = WrenchEstimator(model)
    assert not est.force_only
    for _ in range(trials):
        q = regular_q(model, rng, slice(0, 6))
        F = rng.normal(0.0, 20.0, 6)
        out = est.estimate(q, model.tool_jacobian(q).T @ F)
        np.testing.assert_allclose(out.wrench, F, rtol=0, atol=1e-9 * np.abs(F).max())
        assert not out.damped and out.damping == 0.0


def check_force_recovery(model: RobotModel, seed: int, trials: int = 20, **kwargs) -> None:
    """Check that a random tool force f is recovered from tau = J_v^T f, torque zero."""
    rng = np.random.default_rng(seed)
    est = WrenchEstimator(model, **kwargs)
    assert est.force_only
    for _ in range(trials):
        q = regular_q(model, rng, slice(0, 3))
        f = rng.normal(0.0, 20.0, 3)
        out = est.estimate(q, model.tool_jacobian(q)[:3].T @ f)
        np.testing.assert_allclose(out.wrench[:3], f, rtol=0, atol=1e-9 * np.abs(f).max())
        np.testing.assert_array_equal(out.wrench[3:], 0.0)
        assert not out.damped


def test_planar_force_recovered_away_from_singularity(planar2):
    """A planar tool force is recovered away from singularity.

    On the planar arm (n = 2) a tool force in the x-z plane is recovered to 1e-9 N from
    tau = J_v^T F; the unobservable y component and the torque are reported as zero.
    """
    rng = np.random.default_rng(3)
    est = WrenchEstimator(planar2)
    assert est.force_only
    for _ in range(50):
        q = np.array([rng.uniform(-2.5, 2.5), rng.choice([-1, 1]) * rng.uniform(0.4, 2.6)])
        F = np.array([rng.normal(0, 30), 0.0, rng.normal(0, 30)])
        tau = planar2.tool_jacobian(q)[:3].T @ F
        out = est.estimate(q, tau)
        assert not out.damped
        np.testing.assert_allclose(out.wrench[[0, 2]], F[[0, 2]], rtol=0, atol=1e-9)
        assert out.wrench[1] == 0.0 and np.all(out.wrench[3:] == 0.0)
        np.testing.assert_allclose(est.wrench(q, tau), out.wrench, rtol=0, atol=0)


def test_planar_stretched_singularity_is_finite_and_bounded(planar2):
    """The stretched singularity gives a finite, bounded estimate.

    At and near q2 = 0 the estimate is finite, flagged as damped, and its norm stays below
    |tau| / eps (the bound that damping = eps guarantees).
    """
    est = WrenchEstimator(planar2, damping=0.05, singular_threshold=0.05)
    rng = np.random.default_rng(5)
    for q2 in (0.0, 1e-12, 1e-6, 1e-3, 1e-2, -1e-2):
        q = np.array([rng.uniform(-1, 1), q2])
        tau = rng.normal(0, 50, 2)
        out = est.estimate(q, tau)
        assert np.all(np.isfinite(out.wrench))
        assert out.damped and out.damping > 0.0
        assert np.linalg.norm(out.wrench) <= np.linalg.norm(tau) / 0.05 * (1 + 1e-12)


def test_damped_gain_continuous_through_threshold(planar2):
    """The damped estimate is continuous through the threshold.

    Sweeping the elbow through the damping threshold, no jump between neighbouring angles
    exceeds 1 % of the largest estimate.
    """
    est = WrenchEstimator(planar2)
    tau = np.array([10.0, 5.0])
    q2 = np.linspace(0.0, 0.3, 3001)
    F = np.array([est.wrench(np.array([0.2, a]), tau) for a in q2])
    steps = np.linalg.norm(np.diff(F, axis=0), axis=1)
    assert np.all(np.isfinite(F))
    assert steps.max() < 0.01 * np.linalg.norm(F, axis=1).max()


def test_undamped_pseudo_inverse_finite_at_exact_singularity(planar2):
    """Undamped, an exactly singular direction is dropped.

    With damping = 0 the pseudo-inverse drops the zero singular value instead of dividing by
    zero: the result is finite and reproduces the observable torque.
    """
    est = WrenchEstimator(planar2, damping=0.0)
    q = np.zeros(2)
    J = planar2.tool_jacobian(q)[:3]
    F = np.array([0.0, 0.0, 12.0])
    out = est.estimate(q, J.T @ F)
    assert not out.damped and np.all(np.isfinite(out.wrench))
    np.testing.assert_allclose(J.T @ out.wrench[:3], J.T @ F, atol=1e-9)


def test_generic_6r_wrench_recovered():
    """On a generic 6R arm a known 6-D wrench is recovered from tau = J^T F to 1e-9."""
    check_wrench_recovery(RobotModel.from_urdf_xml(ARM6_URDF, JOINTS6), seed=11)


def test_generic_3_axis_force_recovered_torque_zero():
    """The same arm reduced to 3 axes (wrist locked) recovers a tool force, torque zero."""
    check_force_recovery(RobotModel.from_urdf_xml(ARM6_URDF, JOINTS6[:3]), seed=12)


def test_6_axis_force_only_least_squares():
    """With force_only=True on 6 axes a pure tool force is recovered by least squares."""
    check_force_recovery(RobotModel.from_urdf_xml(ARM6_URDF, JOINTS6), seed=13,
                         force_only=True)


@pytest.mark.skipif(not ALMEGA.exists(), reason='urdf/almega16.urdf not present')
def test_almega16_wrench_recovered():
    """On the Almega 16 (6 axes) a known 6-D wrench is recovered from tau = J^T F."""
    check_wrench_recovery(RobotModel.from_urdf_file(ALMEGA, JOINTS6), seed=21)


@pytest.mark.skipif(not ALMEGA.exists(), reason='urdf/almega16.urdf not present')
def test_almega16_3_axis_force_recovered_torque_zero():
    """On the 3-axis Almega 16 model a known tool force is recovered, torque zero."""
    check_force_recovery(RobotModel.from_urdf_file(ALMEGA, JOINTS6[:3]), seed=22)


@pytest.mark.parametrize('kwargs', [dict(damping=-0.1), dict(damping=float('nan')),
                                    dict(damping='x'), dict(singular_threshold=-1.0),
                                    dict(force_only=False)])
def test_invalid_parameters_refused(planar2, kwargs):
    """Invalid estimator parameters raise ParameterError.

    Negative or non-finite damping or threshold, and a 6-D wrench asked of a 2-joint arm.
    """
    with pytest.raises(ParameterError):
        WrenchEstimator(planar2, **kwargs)


@pytest.mark.parametrize('q, tau', [([0.0, 0.1], [1.0]), ([0.0, np.nan], [1.0, 1.0]),
                                    ([0.0, 0.1], [np.inf, 1.0])])
def test_malformed_input_raises_message_error(planar2, q, tau):
    """A wrong length or a non-finite q or tau_hat raises MessageError."""
    with pytest.raises(MessageError):
        WrenchEstimator(planar2).wrench(q, tau)
