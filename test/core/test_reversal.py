"""Velocity reversals: the friction integral of the momentum observers, and the closed loop
with the real-time path's late commands (issue 17).

In real time a late answer of the controller makes the simulator hold the previous command
for a few ticks; at a reversal the arm then crosses q_dot = 0 within one 4 ms interval
(|Δq_dot| up to 0.04 rad/s per sample against eps = 0.01 rad/s), and the trapezoid rule on
``F_c tanh(q_dot / eps)`` (F_c = 8 N·m) missed most of the Coulomb swing: excursions of
0.2-0.3 N·m offline (seeds 0 and 3 below), 1.4 N·m seen on the wire. The observers now
integrate the friction exactly for a velocity linear over the interval; and the plant
integrates with steps of at most 1 ms (``max_substep``), so that its own numerical error at a
4 ms control interval does not read as a phantom torque either.
"""

import numpy as np
import pytest

from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.scenario import load_scenario, plant_substeps

MODELS = {
    'coulomb_viscous': dict(coulomb=[8.0, 4.0], viscous=[6.0, 3.0], epsilon=0.01),
    'stribeck': dict(model='stribeck', coulomb=[8.0, 4.0], static=[12.0, 6.0],
                     stribeck_velocity=[0.05, 0.2], viscous=[6.0, 3.0], epsilon=0.01,
                     offset=[0.3, -0.2]),
    'sigmoid': dict(model='sigmoid', phi1=[5.4, 3.0], phi2=[40.0, 80.0], phi3=[0.02, -0.01],
                    viscous=[1.0, 0.5]),
}
#: Velocity pairs [rad/s]: a reversal within one interval, a slow one, equal velocities, a
#: tiny step, a large swing.
PAIRS = [((-0.02, 0.03), (0.05, -0.04)), ((-0.001, 0.0005), (0.002, -0.003)),
         ((0.3, -0.3), (0.3, -0.3)), ((0.2, 0.0), (0.2 + 1e-9, 1e-12)),
         ((-2.0, 1.5), (3.0, -1.0))]


def _fine_mean(friction: Friction, v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
    """The mean of tau_f along the straight path, by a 200001-point trapezoid rule (torque() is
    elementwise: the 200001 velocities in one call, equal to one call per velocity)."""
    s = np.linspace(0.0, 1.0, 200_001)
    values = friction.torque(v0 + (v1 - v0) * s[:, None])
    assert values.shape == (len(s), len(v0)), values.shape
    return np.trapezoid(values, s, axis=0)


@pytest.mark.parametrize('model', sorted(MODELS))
def test_friction_interval_mean_is_the_mean_along_the_velocity_path(model):
    """interval_mean equals the fine quadrature of torque() on every kind of step (1e-6 N·m),
    and torque(v) itself when the two velocities are equal."""
    friction = Friction.from_params(2, **MODELS[model])
    for v0, v1 in PAIRS:
        v0, v1 = np.array(v0), np.array(v1)
        np.testing.assert_allclose(friction.interval_mean(v0, v1),
                                   _fine_mean(friction, v0, v1), atol=1e-6)
    v = np.array([0.004, -0.3])
    np.testing.assert_allclose(friction.interval_mean(v, v), friction.torque(v), atol=1e-14)


def _max_error(rate: float, **timing) -> dict:
    overrides = {'/**': {'rate_hz': rate}, 'almega_sim': timing}
    run = run_closed_loop(load_scenario('paper_table1', overrides=overrides),
                          ['fto_momentum', 'gmo'])
    skip = int(rate)  # from t = 1 s, as the real-time measurements
    held = int((np.abs(np.diff(run.tau, axis=0)).sum(axis=1) == 0).sum())
    return held, {name: np.abs(est - run.tau_d)[skip:].max(axis=0)
                  for name, est in run.tau_hat.items()}


@pytest.mark.parametrize('seed', [0, 3])
def test_late_commands_at_reversals_keep_the_estimate_within_twice_the_lockstep_error(seed):
    """paper_table1 at 250 Hz with the controller's answers late as in real time (a stall
    starts at 2 % of the steps and holds the command for 1-20 steps, 4-80 ms; seeds 0 and 3
    put stalls on reversals): the momentum FTO stays within twice its maximum error of the
    run without stalls (0.038 N·m) on every joint (with the trapezoid friction rule: 0.302
    and 0.225 N·m on joint 3); the GMO within 2.5 times its own (0.77 and 0.60 before)."""
    _, ideal = _max_error(250.0)
    held, late = _max_error(250.0, **{'timing.late_command_probability': 0.02,
                                      'timing.max_late_steps': 20, 'timing.seed': seed})
    assert held > 300, held  # the stalls happened: hundreds of steps with a held command
    assert np.all(late['fto_momentum'] <= 2.0 * ideal['fto_momentum']), (late, ideal)
    assert np.all(late['gmo'] <= 2.5 * ideal['gmo']), (late, ideal)
    assert ideal['fto_momentum'].max() < 0.045, ideal


def test_the_plant_integrates_with_steps_of_at_most_max_substep():
    """At 250 Hz the plant takes four RK4 steps of 1 ms per control interval (max_substep),
    at 1 kHz one; max_substep = 0 leaves substeps as given; substeps above it win."""
    def substeps(rate, **values):
        sim = load_scenario('paper_table1', overrides={
            '/**': {'rate_hz': rate}, 'almega_sim': values}).values['almega_sim']
        return plant_substeps(sim)
    assert substeps(250.0) == 4 and substeps(500.0) == 2 and substeps(1000.0) == 1
    assert substeps(300.0) == 4  # ceil(3.33)
    assert substeps(250.0, max_substep=0.0) == 1
    assert substeps(1000.0, substeps=3) == 3
