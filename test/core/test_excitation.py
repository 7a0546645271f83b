"""Regressor, base parameters, Fourier excitation, the 'fourier' reference and ``excite``."""

import csv
import inspect
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from almega_fto_ros.cli import excite
from almega_fto_ros.core import params as P
from almega_fto_ros.core.control.controller import Reference
from almega_fto_ros.core.identification.excitation import (evaluate_excitation,
                                                           excitation_limits,
                                                           optimize_excitation, structural_base)
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.dynamics.regressor import (base_parameters, condition_number,
                                                    joint_torque_regressor, model_parameters,
                                                    parameter_names, set_model_parameters)
from almega_fto_ros.core.control.trajectories import FourierTrajectory
from almega_fto_ros.errors import ParameterError

pytest.importorskip('scipy')

#: Actuated joints of the example-robot-data arms.
UR5_JOINTS = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
              'wrist_2_joint', 'wrist_3_joint']
PANDA_JOINTS = [f'panda_joint{i}' for i in range(1, 8)]

#: Base-parameter counts (no friction): the 3-axis Almega, UR5 and Panda (fingers locked).
EXPECTED_RANK = {'almega16_3axis': 15, 'ur5': 36, 'panda': 43}


def erd_urdf(relative: str) -> Path:
    """Return an example-robot-data URDF, or skip the test if it is not installed."""
    cmeel = pytest.importorskip('cmeel')
    path = (Path(cmeel.__file__).resolve().parents[1] / 'cmeel.prefix' / 'share'
            / 'example-robot-data' / 'robots' / relative)
    if not path.is_file():
        pytest.skip(f'example-robot-data not installed ({path})')
    return path


def load(name: str) -> RobotModel:
    """Return the Almega 3-axis model, UR5 or Panda (its 7 arm joints)."""
    if name == 'ur5':
        return RobotModel.from_urdf_file(erd_urdf('ur_description/urdf/ur5_robot.urdf'),
                                         UR5_JOINTS)
    if name == 'panda':
        return RobotModel.from_urdf_file(erd_urdf('panda_description/urdf/panda.urdf'),
                                         PANDA_JOINTS, base_frame='panda_link0',
                                         tool_frame='panda_hand')
    return RobotModel.from_name(name)


@pytest.fixture(params=list(EXPECTED_RANK))
def arm(request):
    """(name, model) of each arm the regressor is checked on."""
    return request.param, load(request.param)


def random_data(model: RobotModel, count: int, seed: int):
    """Return seeded random (q, v, a), shape (count, n), positions inside the limits."""
    rng = np.random.default_rng(seed)
    lo = np.maximum(model.position_lower, -math.pi)
    hi = np.minimum(model.position_upper, math.pi)
    return (rng.uniform(lo, hi, (count, model.n)), rng.uniform(-2, 2, (count, model.n)),
            rng.uniform(-5, 5, (count, model.n)))


def stacked_rnea(model: RobotModel, q, v, a) -> np.ndarray:
    """Return rnea of every sample, stacked sample by sample [N·m]."""
    return np.concatenate([pin.rnea(model.pin_model, model.pin_data, q[k], v[k], a[k])
                           for k in range(len(q))])


# --- regressor ------------------------------------------------------------------------------

def test_regressor_times_parameters_is_rnea(arm):
    """W(q, v, a) @ theta = rnea(q, v, a) on random data, to 1e-9 N·m."""
    _, m = arm
    q, v, a = random_data(m, 30, seed=1)
    W = joint_torque_regressor(m, q, v, a)
    assert W.shape == (30 * m.n, 10 * m.n)
    np.testing.assert_allclose(W @ model_parameters(m), stacked_rnea(m, q, v, a),
                               rtol=0, atol=1e-9)


def test_regressor_on_the_other_models(any_model):
    """The identity also holds for the planar test arm and the 6-axis Almega."""
    m = any_model
    q, v, a = random_data(m, 10, seed=2)
    np.testing.assert_allclose(joint_torque_regressor(m, q, v, a) @ model_parameters(m),
                               stacked_rnea(m, q, v, a), rtol=0, atol=1e-9)


def test_regressor_rows_are_sample_major_and_one_sample_is_a_vector():
    """Row k*n + i is sample k joint i; a (n,) state is one sample."""
    m = load('almega16_3axis')
    q, v, a = random_data(m, 3, seed=3)
    W = joint_torque_regressor(m, q, v, a)
    np.testing.assert_array_equal(W[3:6], joint_torque_regressor(m, q[1], v[1], a[1]))
    with pytest.raises(ParameterError):
        joint_torque_regressor(m, q, v, a[:2])
    with pytest.raises(ParameterError):
        joint_torque_regressor(m, q[:, :2], v[:, :2], a[:, :2])


def test_base_rank_is_deterministic_and_reconstructs(arm):
    """The base rank is the same on two data sets; W_base theta_base = W theta on both."""
    name, m = arm
    theta = model_parameters(m)
    data = [random_data(m, 40 * m.n, seed=s) for s in (10, 11)]
    Ws = [joint_torque_regressor(m, *d) for d in data]
    bases = [base_parameters(W) for W in Ws]
    assert [b.rank for b in bases] == [EXPECTED_RANK[name]] * 2
    b = bases[0]
    assert sorted(np.concatenate([b.independent, b.dependent]).tolist()) == list(
        range(10 * m.n))
    assert b.K.shape == (b.rank, 10 * m.n - b.rank)
    for W in Ws:  # the second data set did not find this base set: it still holds
        tau = W @ theta
        np.testing.assert_allclose(b.regressor(W) @ b.base(theta), tau, rtol=0,
                                   atol=1e-9 * max(1.0, np.abs(tau).max()))
    # Changing a parameter along a dependent direction does not change the torques.
    delta = np.zeros(10 * m.n)
    d = b.dependent[-1]
    delta[d] = 1.0
    delta[b.independent] = -b.K[:, list(b.dependent).index(d)]
    np.testing.assert_allclose(Ws[1] @ delta, 0.0, atol=1e-9)
    assert len(b.names(parameter_names(m))) == b.rank


def test_base_parameter_errors():
    """A non-finite regressor or a tolerance outside (0, 1) is refused."""
    with pytest.raises(ParameterError):
        base_parameters(np.full((4, 2), np.nan))
    with pytest.raises(ParameterError) as err:
        base_parameters(np.eye(3), tol=2.0)
    assert err.value.name == 'tol'
    assert base_parameters(np.zeros((4, 3))).rank == 0


def test_set_model_parameters_copies():
    """The copy carries the new parameters, the original keeps its own."""
    m = load('almega16_3axis')
    theta = model_parameters(m)
    new = theta.copy()
    new[10:20] *= 1.5            # link 2 half as heavy again
    new[23] += 0.3              # link 3's m c_z
    other = set_model_parameters(m, new)
    np.testing.assert_allclose(model_parameters(other), new, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(model_parameters(m), theta)
    assert other.pin_model is not m.pin_model and other.pin_data is not m.pin_data
    q, v, a = random_data(m, 5, seed=4)
    np.testing.assert_allclose(joint_torque_regressor(m, q, v, a) @ new,
                               stacked_rnea(other, q, v, a), rtol=0, atol=1e-9)
    with pytest.raises(ParameterError) as err:
        set_model_parameters(m, new[:5])
    assert err.value.name == 'theta'
    bad = new.copy()
    bad[10] = -1.0
    with pytest.raises(ParameterError) as err:
        set_model_parameters(m, bad)
    assert err.value.name == 'theta[10]'


def test_parameter_names_use_child_links():
    """Names are <child link>.<parameter>, 10 per body in Pinocchio's order."""
    names = parameter_names(load('almega16_3axis'))
    assert len(names) == 30
    assert names[:4] == ['link_1.m', 'link_1.mc_x', 'link_1.mc_y', 'link_1.mc_z']
    assert names[10 + 4:10 + 10] == ['link_2.I_xx', 'link_2.I_xy', 'link_2.I_yy',
                                     'link_2.I_xz', 'link_2.I_yz', 'link_2.I_zz']


def test_condition_number():
    """Scaled cond ignores column units; a rank-deficient regressor is inf."""
    rng = np.random.default_rng(5)
    W = rng.standard_normal((50, 4))
    c = condition_number(W)
    assert c >= 1.0
    assert condition_number(W * [1.0, 1e3, 1e-3, 7.0]) == pytest.approx(c, rel=1e-9)
    assert condition_number(W * [1.0, 1e3, 1e-3, 7.0], scale=False) > 1e5
    assert condition_number(np.eye(3)) == pytest.approx(1.0)
    assert condition_number(np.column_stack([W[:, 0], W[:, 0]])) > 1e12
    assert condition_number(np.column_stack([W[:, 0], 0 * W[:, 0]])) == math.inf
    assert condition_number(W, np.array([2.0, 2.0, 2.0, 2.0])) == pytest.approx(
        condition_number(W, scale=False))


# --- Fourier trajectory ---------------------------------------------------------------------

def example_trajectory(n: int = 3, H: int = 4, seed: int = 6) -> FourierTrajectory:
    """Return a seeded random Fourier trajectory."""
    rng = np.random.default_rng(seed)
    return FourierTrajectory(0.7, rng.standard_normal((n, H)), rng.standard_normal((n, H)),
                             rng.uniform(-1, 1, n))


def test_fourier_derivatives_match_finite_differences():
    """q_dot and q_ddot are the central differences of q and q_dot (h = 1e-5 s)."""
    traj = example_trajectory()
    h = 1e-5
    for t in (0.0, 0.37, 2.9, 11.0):
        q, qd, qdd = traj(t)
        qp, qdp, _ = traj(t + h)
        qm, qdm, _ = traj(t - h)
        np.testing.assert_allclose(qd, (qp - qm) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(qdd, (qdp - qdm) / (2 * h), atol=1e-6)


def test_fourier_formula_sample_period_and_mean():
    """__call__ follows the formula; sample() agrees; it is periodic with mean q0."""
    traj = example_trajectory()
    t = 1.3
    wl = traj.omega_f * np.arange(1, traj.harmonics + 1)
    q_expected = traj.q0 + (traj.a / wl * np.sin(wl * t) - traj.b / wl * np.cos(wl * t)).sum(1)
    np.testing.assert_allclose(traj(t)[0], q_expected, rtol=1e-13, atol=1e-13)
    ts = np.array([0.0, 0.5, t, traj.period + t])
    sampled = traj.sample(ts)
    for k, tk in enumerate(ts):
        for x, y in zip(sampled, traj(tk)):
            np.testing.assert_allclose(x[k], y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sampled[0][3], sampled[0][2], atol=1e-12)
    q = traj.sample(traj.times(64))[0]
    np.testing.assert_allclose(q.mean(axis=0), traj.q0, atol=1e-12)


def test_fourier_validation():
    """Bad shapes, a non-positive omega_f and non-finite values are refused."""
    a = np.ones((2, 3))
    with pytest.raises(ParameterError) as err:
        FourierTrajectory(0.0, a, a, [0, 0])
    assert err.value.name == 'omega_f'
    with pytest.raises(ParameterError) as err:
        FourierTrajectory(1.0, a, np.ones((2, 2)), [0, 0])
    assert err.value.name == 'b'
    with pytest.raises(ParameterError) as err:
        FourierTrajectory(1.0, a, a, [0, 0, 0])
    assert err.value.name == 'q0'
    with pytest.raises(ParameterError):
        FourierTrajectory(1.0, a * np.nan, a, [0, 0])


# --- optimization ---------------------------------------------------------------------------

def check_inside(traj: FourierTrajectory, limits) -> None:
    """Assert the trajectory stays inside the limits on a fine grid."""
    q, qd, qdd = traj.sample(traj.times(5000))
    eps = 1e-9
    assert np.all(q >= limits.q_low - eps) and np.all(q <= limits.q_high + eps)
    assert np.all(np.abs(q - limits.q0) <= limits.amplitude + eps)
    assert np.all(np.abs(qd) <= limits.velocity + eps)
    assert np.all(np.abs(qdd) <= limits.acceleration + eps)


def test_optimized_almega_excitation_respects_limits_and_improves():
    """Short optimization: inside every limit, better condition than the random start."""
    m = load('almega16_3axis')
    traj = optimize_excitation(m, harmonics=3, restarts=1, max_iter=20, seed=1)
    info = traj.info
    limits = info['limits']
    np.testing.assert_allclose(traj.q0, 0.5 * (limits.q_low + limits.q_high))
    span = m.position_upper - m.position_lower
    np.testing.assert_allclose(limits.q_low, m.position_lower + 0.1 * span)
    check_inside(traj, limits)
    assert info['condition'] < info['initial_condition']
    assert info['condition'] < 20.0
    assert info['rank'] == EXPECTED_RANK['almega16_3axis']
    assert info['scale'] <= 1.0
    report = evaluate_excitation(m, traj)
    assert report.condition == pytest.approx(info['condition'], rel=1e-9)
    assert report.rank == info['rank']
    assert limits.violation(report.peaks) <= 1.0 + 1e-9


def test_optimized_panda_excitation_respects_tight_limits():
    """Asymmetric URDF ranges, a given q0, an amplitude cap and a low acceleration limit."""
    m = load('panda')
    q0 = [0.0, 0.2, 0.0, -1.5, 0.0, 1.8, 0.0]
    traj = optimize_excitation(m, harmonics=2, q0=q0, max_amplitude=0.5,
                               velocity_fraction=0.3, acceleration_limit=2.0, restarts=1,
                               max_iter=8, seed=2)
    limits = traj.info['limits']
    np.testing.assert_array_equal(traj.q0, q0)
    assert np.all(limits.amplitude <= 0.5)
    np.testing.assert_allclose(limits.velocity, 0.3 * m.velocity_limit)
    check_inside(traj, limits)
    assert traj.info['condition'] < traj.info['initial_condition']


def test_excitation_argument_errors():
    """Bad harmonics, margins, q0 and limits name the argument."""
    m = load('almega16_3axis')
    cases = [(dict(harmonics=0), 'harmonics'), (dict(position_margin=0.5), 'position_margin'),
             (dict(q0=[0.0, 0.0, 3.0]), 'q0'), (dict(acceleration_limit=-1.0),
                                                'acceleration_limit'),
             (dict(velocity_fraction=0.0), 'velocity_fraction'), (dict(samples=3), 'samples'),
             (dict(restarts=0), 'restarts')]
    for kwargs, name in cases:
        with pytest.raises(ParameterError) as err:
            optimize_excitation(m, **kwargs)
        assert err.value.name == name


def test_structural_base_is_seeded():
    """The reference data set, hence the base columns, depends on its seed only."""
    m = load('almega16_3axis')
    lim = excitation_limits(m)
    b1, s1 = structural_base(m, lim, seed=3)
    b2, s2 = structural_base(m, lim, seed=3)
    np.testing.assert_array_equal(b1.independent, b2.independent)
    np.testing.assert_array_equal(s1, s2)


# --- 'fourier' reference --------------------------------------------------------------------

def test_fourier_reference_from_params():
    """Flat row-major coefficients: the reference equals the trajectory."""
    traj = example_trajectory(n=3, H=2)
    ref = Reference.from_params(3, 'fourier', 1.0, traj.omega_f, 0.0, traj.q0.tolist(),
                                harmonics=2, fourier_a=traj.a.ravel().tolist(),
                                fourier_b=traj.b.ravel().tolist())
    for t in (0.0, 0.25, 3.0):
        for x, y in zip(ref(t), traj(t)):
            np.testing.assert_allclose(x, y, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(ref.amplitude, np.zeros(3))
    assert ref.omega == traj.omega_f
    ts = np.linspace(0, 2, 5)
    q_des = ref(ts[:, None])[0]      # the vectorized call of the bag report
    assert q_des.shape == (5, 3)
    np.testing.assert_allclose(q_des[2], traj(ts[2])[0], atol=1e-14)


def test_fourier_reference_errors():
    """Each bad fourier parameter is named, with the value and what was expected."""
    a6 = [0.1] * 6
    cases = [(dict(harmonics=0, fourier_a=a6, fourier_b=a6), 'reference.harmonics'),
             (dict(harmonics=2, fourier_a=[0.1] * 5, fourier_b=a6), 'reference.fourier_a'),
             (dict(harmonics=2, fourier_a=a6, fourier_b=[0.1] * 5 + [math.nan]),
              'reference.fourier_b'),
             (dict(harmonics=2, fourier_a=[[0.1] * 2] * 3, fourier_b=a6),
              'reference.fourier_a'),
             (dict(harmonics=True, fourier_a=a6, fourier_b=a6), 'reference.harmonics')]
    for kwargs, name in cases:
        with pytest.raises(ParameterError) as err:
            Reference.from_params(3, 'fourier', 1.0, 0.5, 0.0, 0.0, **kwargs)
        assert err.value.name == name
        assert 'expected' in str(err.value)
    with pytest.raises(ParameterError) as err:
        Reference.from_params(3, 'fourier', 1.0, 0.0, 0.0, 0.0, harmonics=2, fourier_a=a6,
                              fourier_b=a6)
    assert err.value.name == 'reference.omega'
    with pytest.raises(ParameterError) as err:   # called without the fourier parameters
        Reference.from_params(3, 'fourier')
    assert err.value.name == 'reference.harmonics'
    err = pytest.raises(ParameterError, Reference.from_params, 3, 'fourier', 1.0, 0.5, 0.0,
                        0.0, harmonics=2, fourier_a=[1.0], fourier_b=a6)
    assert err.value.expected.startswith('a list of n*H = 3*2 = 6 numbers')
    with pytest.raises(ParameterError) as err:
        Reference.from_params(3, 'spline')
    assert 'fourier' in err.value.expected


def test_sin_and_constant_references_are_unchanged():
    """The schema defaults (harmonics 0, [0.0]) leave sin/constant exactly as before."""
    n = 3
    for kwargs in ({}, dict(harmonics=0, fourier_a=[0.0], fourier_b=[0.0])):
        ref = Reference.from_params(n, 'sin', [0.5, 1.0, 0.2], 1.3, 0.4, 0.1, **kwargs)
        t = 0.77
        s, c = np.sin(1.3 * t + 0.4), np.cos(1.3 * t + 0.4)
        amp = np.array([0.5, 1.0, 0.2])
        q, qd, qdd = ref(t)
        np.testing.assert_array_equal(q, 0.1 + amp * s)
        np.testing.assert_array_equal(qd, amp * 1.3 * c)
        np.testing.assert_array_equal(qdd, -amp * 1.3 ** 2 * s)
        assert ref.fourier is None
        const = Reference.from_params(n, 'constant', 1.0, 1.0, 0.0, 0.3, **kwargs)
        np.testing.assert_array_equal(const(5.0)[0], np.full(n, 0.3))
        np.testing.assert_array_equal(const(5.0)[1], np.zeros(n))


# --- excite CLI -----------------------------------------------------------------------------

FAST = ['--harmonics', '2', '--restarts', '1', '--max-iter', '8', '--period', '4',
        '--rate', '50']


def test_excite_writes_csv_and_params_file(tmp_path, capsys):
    """Both files; the params file's reference reproduces the CSV; the plant starts on it."""
    out = tmp_path / 'exc'
    assert excite.main(FAST + ['--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'condition number' in text and 'joint_3' in text
    with (out / 'excitation.csv').open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['t', 'q[0]', 'q[1]', 'q[2]', 'qd[0]', 'qd[1]', 'qd[2]', 'qdd[0]',
                       'qdd[1]', 'qdd[2]']
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (200, 10)                    # 4 s at 50 Hz
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.02)
    doc = yaml.safe_load((out / 'excitation.yaml').read_text())
    ctrl = doc[P.CONTROLLER]['ros__parameters']['reference']
    sim = doc[P.SIM]['ros__parameters']
    assert ctrl['type'] == 'fourier' and ctrl['harmonics'] == 2
    assert ctrl['omega'] == pytest.approx(2 * math.pi / 4)
    for key in ('offset', 'fourier_a', 'fourier_b'):
        assert isinstance(ctrl[key], list) and all(type(x) is float for x in ctrl[key])
    assert len(ctrl['fourier_a']) == len(ctrl['fourier_b']) == 6
    ref = Reference.from_params(3, ctrl['type'], 0.0, ctrl['omega'], 0.0, ctrl['offset'],
                                harmonics=ctrl['harmonics'], fourier_a=ctrl['fourier_a'],
                                fourier_b=ctrl['fourier_b'])
    for row in data[::37]:
        q, qd, qdd = ref(row[0])
        np.testing.assert_allclose(np.concatenate([q, qd, qdd]), row[1:], atol=1e-12)
    q0, qd0, _ = ref(0.0)
    assert all(type(x) is float for x in sim['initial_position'] + sim['initial_velocity'])
    np.testing.assert_allclose(sim['initial_position'], q0, atol=1e-15)
    np.testing.assert_allclose(sim['initial_velocity'], qd0, atol=1e-15)
    flat = P.read_params_file(out / 'excitation.yaml')
    assert flat[P.CONTROLLER]['reference.fourier_a'] == ctrl['fourier_a']


def test_excite_refuses_to_overwrite(tmp_path, capsys):
    """An existing output file: exit 2 with one error line, unless --overwrite."""
    out = tmp_path / 'exc'
    out.mkdir()
    (out / 'excitation.yaml').write_text('keep me\n')
    assert excite.main(FAST + ['--out', str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('excite: error: ') and '\n' not in err and '--overwrite' in err
    assert (out / 'excitation.yaml').read_text() == 'keep me\n'
    assert not (out / 'excitation.csv').exists()
    assert excite.main(FAST + ['--out', str(out), '--overwrite']) == 0
    assert (out / 'excitation.yaml').read_text().startswith('# excite:')


def test_excite_argument_errors(tmp_path, capsys):
    """--joints without --urdf, a bad q0 or an unknown model: exit 2, one line."""
    for extra in (['--joints', 'a,b'], ['--q0', '0,x,0'], ['--model', 'nope'],
                  ['--urdf', str(tmp_path / 'missing.urdf'), '--joints', 'a']):
        assert excite.main(FAST + ['--out', str(tmp_path / 'o')] + extra) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith('excite: error: ') and '\n' not in err
    assert not (tmp_path / 'o').exists()


def test_excite_urdf_arm(tmp_path):
    """A foreign URDF through --urdf/--joints/--tool-frame."""
    urdf = erd_urdf('ur_description/urdf/ur5_robot.urdf')
    argv = FAST + ['--urdf', str(urdf), '--joints', ','.join(UR5_JOINTS), '--tool-frame',
                   'tool0', '--max-iter', '3', '--out', str(tmp_path)]
    assert excite.main(argv) == 0
    doc = yaml.safe_load((tmp_path / 'excitation.yaml').read_text())
    assert len(doc[P.SIM]['ros__parameters']['initial_position']) == 6


def test_excitation_params_file_drives_the_scenario_controller(tmp_path):
    """Layered over a scenario, the file gives the controller the 'fourier' reference."""
    from almega_fto_ros.core import scenario as S
    if 'extra_files' not in inspect.signature(S.load_scenario).parameters:
        pytest.skip('load_scenario has no extra_files')
    assert excite.main(FAST + ['--out', str(tmp_path)]) == 0
    sc = S.load_scenario('paper_table1', extra_files=[str(tmp_path / 'excitation.yaml')])
    values = sc.values[P.CONTROLLER]
    model = S.build_model(values)
    ctrl = S.build_controller(values, model)
    assert ctrl.reference.fourier is not None
    q0, qd0 = S.initial_state(sc.values[P.SIM], model.n)[:2]
    np.testing.assert_allclose(ctrl.reference(0.0)[0], q0, atol=1e-15)
    np.testing.assert_allclose(ctrl.reference(0.0)[1], qd0, atol=1e-15)
