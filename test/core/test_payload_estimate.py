"""Payload estimation (core/identification/payload.py, payload_fit.py): the regressor, the rest
estimate's determined and undetermined directions and refusals, and the estimate at rest on
realistic plants holding a 2 kg part (the Almega 16 of ``real_arm`` and a UR5), from 1 s of
rest per pose (test/payload_runs.py makes the runs).
"""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from almega_fto_ros.core import params as P
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.identification.payload import (bare, fit_static, payload_parameters,
                                                        payload_regressor, payload_values,
                                                        PayloadEstimateError, rest_pose,
                                                        RestPose)
from almega_fto_ros.core.identification.payload_rest import RestEstimator
from almega_fto_ros.core.scenario import build_model, load_scenario
from almega_fto_ros.core.sim.plant import add_payload, with_inertias

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from arm_recordings import nominal  # noqa: E402
from payload_runs import arm_model, PART, RestPoses, run  # noqa: E402

TRUE = payload_parameters(PART['mass'], PART['com'], [0.4 * 2.0 * 0.06 ** 2] * 3 + [0.0] * 3)


def models():
    return {'almega3': RobotModel.from_name('almega16_3axis'),
            'almega6': RobotModel.from_name('almega16'), 'ur5': nominal('ur5'),
            'panda': nominal('panda')}


@pytest.mark.parametrize('name', ['almega3', 'almega6', 'ur5', 'panda'])
def test_regressor_is_the_torque_of_the_payload(name):
    """Y(q, q_dot, q_ddot) pi equals the inverse dynamics of the arm holding the part minus
    the arm's, at random states (gravity, Coriolis and inertia terms)."""
    model = models()[name]
    inertias = [model.pin_model.inertias[j] for j in range(1, model.n + 1)]
    held = with_inertias(model, add_payload(model, inertias, 2.0, PART['com'], 0.06))
    rng = np.random.default_rng(4)
    for _ in range(3):
        q, v, a = rng.standard_normal((3, model.n))
        expected = held.inverse_dynamics(q, v, a) - model.inverse_dynamics(q, v, a)
        got = payload_regressor(model, q, v, a) @ TRUE
        np.testing.assert_allclose(got, expected, atol=1e-10 * max(1, np.abs(expected).max()))
    np.testing.assert_allclose(payload_values(TRUE)[:4], [2.0, *PART['com']], atol=1e-15)


def _poses(model, qs, sigma=0.05):
    """Exact rest poses of the TRUE part (no declared payload)."""
    out = []
    for q in qs:
        q = np.asarray(q, dtype=float)
        tau_hat = -(payload_regressor(model, q) @ TRUE)
        out.append(RestPose(q, -tau_hat, np.full(model.n, sigma), 1000, 1.0, 0.0))
    return out


def test_almega_3axis_never_determines_the_com_along_its_joint_axes():
    """One vertical and two parallel horizontal axes: one pose gives the mass and one com
    direction, a second orientation a second one, the com along the horizontal axes (the
    tool's y axis here) never; the undetermined direction keeps the prior."""
    model = models()['almega3']
    one = fit_static(model, _poses(model, [[0.3, -0.4, 0.8]]), np.zeros(10))
    assert one.mass == pytest.approx(2.0, rel=1e-9)
    assert list(one.determined[:4]) == [True, False, False, False]
    assert len(one.undetermined) == 1 and 'com determined only along' in one.summary()
    two = fit_static(model, _poses(model, [[0.3, -0.4, 0.8], [-0.3, 0.5, -0.3]]),
                     payload_parameters(1.0, [0.0, 0.01, 0.0]))
    assert list(two.determined[:4]) == [True, True, False, True]
    np.testing.assert_allclose(two.com[[0, 2]], [PART['com'][0], PART['com'][2]], atol=1e-9)
    assert two.com[1] == pytest.approx(0.01)          # the prior's, not the part's -0.03
    assert 'com along [0.00, 1.00, 0.00] (tool frame) not determined' in two.summary()
    assert np.isinf(two.std[2]) and np.all(np.isfinite(two.std[[0, 1, 3]]))


def test_six_axis_arm_completes_the_com_from_a_second_orientation():
    """A 6-axis arm's pose misses only the com along gravity; two orientations give all."""
    model = models()['ur5']
    qs = [[0.0, -1.2, 1.0, -0.5, 1.2, 0.0], [0.5, -1.0, 1.4, 0.8, -0.6, 0.7]]
    one = fit_static(model, _poses(model, qs[:1]), np.zeros(10))
    assert one.determined[0] and one.determined[1:4].sum() < 3 and len(one.undetermined) == 1
    two = fit_static(model, _poses(model, qs), np.zeros(10))
    assert two.determined[:4].all() and not two.undetermined
    np.testing.assert_allclose(two.com, PART['com'], atol=1e-9)
    # the uncertainty follows the noise: 10x the torque noise, 10x the std
    noisy = fit_static(model, _poses(model, qs, sigma=0.5), np.zeros(10))
    assert noisy.std[0] == pytest.approx(10 * two.std[0], rel=1e-6)


def test_refusals_name_the_reason():
    """Refused: the mass not determined (the Almega upright: joints 2 and 3 on one vertical,
    gravity moves them alike), the arm moving, a window not yet full, no state."""
    model = models()['almega3']
    with pytest.raises(PayloadEstimateError, match='the mass is not determined'):
        fit_static(model, _poses(model, [[0.0, 0.0, 0.4]]), np.zeros(10))
    t = np.arange(0.0, 1.0, 1e-3)
    q = np.zeros((t.size, 3)) + [0.3, -0.4, 0.8]
    q[:, 1] += 0.05 * t                                   # 0.05 rad/s on joint_2
    tau = np.zeros_like(q)
    with pytest.raises(PayloadEstimateError, match='the arm moves: joint_2 at 0.05 rad/s'):
        rest_pose(model, t, q, tau, np.zeros(10), still_speed=0.01)
    est = RestEstimator(model.copy(), window=1.0)
    with pytest.raises(PayloadEstimateError, match='no state received yet'):
        est.estimate(np.zeros(10))
    for k in range(500):
        est.push(k * 1e-3, q[0], tau[0])
    with pytest.raises(PayloadEstimateError, match=r'0.499 s of states since the observer '
                       r'started or the payload changed: payload.estimate_window = 1 s needed'):
        est.estimate(np.zeros(10))
    assert not est.poses
    small = RestEstimator(model.copy(), window=1.0, capacity=100)
    for k in range(300):
        small.push(k * 1e-3, q[0], tau[0])
    with pytest.raises(PayloadEstimateError, match='holds more than the 100 states kept'):
        small.estimate(np.zeros(10))


#: The rest runs: scenario, poses (the first held from the start), figures asserted.
REST = {
    'almega3': dict(scenario='real_arm', hold=1.5, mass_tol=0.01, com_tol=0.005,
                    poses=[[0.3, -0.4, 0.8], [-0.3, 0.5, -0.3], [0.6, 0.2, 1.4]]),
    'ur5': dict(scenario='ur5_real', hold=3.0, mass_tol=0.002, com_tol=0.001,
                poses=[[0.0, -1.2, 1.0, -0.5, 1.2, 0.0], [0.5, -1.0, 1.4, 0.8, -0.6, 0.7],
                       [-0.4, -1.6, 0.8, -1.5, 0.4, -0.8]]),
}


@pytest.mark.parametrize('name', sorted(REST))
def test_rest_estimate_on_a_realistic_plant(name):
    """The plant of the scenario (perturbed inertials, a tool, sigmoid friction, torque and
    velocity noise, jitter, drops) holds the 2 kg part; the observer (the scenario's, with
    the arm's true model and no payload declared) runs on the stream; at the end of each rest
    (1.5 s; 3 s on the UR5, whose wrist settles slowly), the last 1 s is a pose. Mass
    within 5 %, com within 1 cm in the components the poses determine (docs/PAYLOAD.md)."""
    cfg = REST[name]
    sc = load_scenario(cfg['scenario'])
    arm = arm_model(sc.values[P.SIM])
    identified = os.environ.get('PAYLOAD_ARM_PARAMS')    # the docs' identified-model figure
    if identified and name == 'almega3':
        arm = bare(build_model(load_scenario(cfg['scenario'], extra_files=[identified])
                               .values[P.OBSERVER]))
    est = RestEstimator(arm.copy(), window=1.0)
    ref = RestPoses(cfg['poses'], hold=cfg['hold'], move=1.5)
    ends = ref.rest_ends()
    results = []

    def on_state(t, q, v, tau_hat):
        est.push(t, q, tau_hat)
        if ends and t >= ends[0]:
            ends.pop(0)
            results.append(est.estimate(np.zeros(10)))

    run(cfg['scenario'], ref, ref.rest_ends()[-1] + 0.002, arm, on_state=on_state)
    assert len(results) == 3
    last = results[-1]
    error = last.com_error(PART['com'])     # across the directions the poses leave open
    print(f'\n{name}: ' + '\n  '.join(r.summary() for r in results)
          + f'\n  mass error {100 * (last.mass / 2.0 - 1):+.2f} %, com error '
          f'{np.round(1e3 * error, 1)} mm (determined {last.determined[1:4]})')
    # the bounds are 5 % and 1 cm; these are 1.5-2x the figures measured
    assert abs(last.mass - 2.0) <= cfg['mass_tol'] * 2.0
    assert last.com_null.shape[0] == (1 if name == 'almega3' else 0)
    assert np.all(np.abs(error) <= cfg['com_tol'])


def test_estimate_at_rest_declares_the_part_in_the_closed_loop():
    """EstimateAtRest as the cell program's declaration (closed loop, ``pick_ur5``: the part
    picked at 3.5 s in the rest 3-5 s): one pose from 3.95-4.95 s gives the mass within 5 % and
    the com within 1 cm across gravity; declared from the next state, the observer's estimate
    of the part's weight (tens of N·m) drops to the model's error."""
    from almega_fto_ros.core.closed_loop import run_closed_loop
    from almega_fto_ros.core.identification.payload_rest import EstimateAtRest
    sc = load_scenario('pick_ur5')
    part = sc.values[P.SIM]
    # the UR5's soft wrist (kp 27 N·m/rad) still creeps at 0.012 rad/s 1.5 s after the pick
    teller = EstimateAtRest([4.95], still_speed=0.02)
    result = run_closed_loop(sc, duration=5.2, teller=teller)
    (t, est, why), = teller.outcomes
    assert est is not None, why
    true_com = np.array(part['plant.part.com'])
    assert abs(est.mass - part['plant.part.mass']) <= 0.05 * part['plant.part.mass']
    assert est.com_null.shape == (1, 3)              # one pose of a 6-axis arm: along gravity
    error = est.com_error(true_com)
    assert np.all(np.abs(error) <= 0.01), (est.summary(), error)
    hat = result.tau_hat[result.primary]
    before = np.abs(hat[(result.t > 4.0) & (result.t < 4.95)]).max()
    after = np.abs(hat[result.t > 5.1]).max()
    print(f'\npick_ur5 at rest: {est.summary()}; |tau_hat| {before:.3g} -> {after:.3g} N·m')
    assert before > 5.0 and after < 0.1 * before


def test_simulate_estimate_payload_option_refusals(capsys):
    """``simulate --estimate-payload``: times it cannot read, and with --tell-payload."""
    from almega_fto_ros.cli import simulate
    assert simulate.main(['--scenario', 'pick_ur5', '--estimate-payload', 'soon']) == 2
    assert "'--estimate-payload' = 'soon'" in capsys.readouterr().err
    assert simulate.main(['--scenario', 'pick_ur5', '--estimate-payload', '4.95',
                          '--tell-payload', '0']) == 2
    assert 'no --tell-payload with it' in capsys.readouterr().err
