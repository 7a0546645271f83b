"""Simulator core: accuracy (energy, convergence), saturation, joint stops, noise, profiles."""

import numpy as np
import pytest

from almega_fto_ros.core.sim.disturbances import (Pulse, Sinusoid, Step, Sum, ToolForce,
                                                  ToolWeight, disturbance_from_params)
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.sim.simulator import SensorNoise, Simulator
from almega_fto_ros.errors import ParameterError


def total_energy(model, q, v):
    """Kinetic plus potential energy [J]."""
    return model.kinetic_energy(q, v) + model.potential_energy(q)


@pytest.mark.parametrize('name', ['planar2', 'almega16_3axis'])
def test_energy_is_conserved_without_torque_or_friction(name, planar2):
    """Free motion under gravity, no friction: energy drift over 10 s below 1e-7 relative.

    RK4 at 1 ms on the swinging arm; the bound is stated in the README.
    """
    model = planar2 if name == 'planar2' else RobotModel.from_name(name)
    sim = Simulator(model, 1e-3, substeps=1)
    q0 = 0.5 * (model.position_lower + model.position_upper) + 0.3
    sim.reset(q0, np.full(model.n, 0.5))
    e0 = total_energy(model, sim.q, sim.v)
    scale = abs(e0) + model.kinetic_energy(sim.q, sim.v) + 1.0
    worst = 0.0
    for _ in range(10000):
        sim.step(np.zeros(model.n))
        worst = max(worst, abs(total_energy(model, sim.q, sim.v) - e0))
    assert worst / scale < 1e-7, worst / scale


def test_rk4_converges_at_fourth_order_under_step_halving(planar2):
    """Halving the substep divides the end-state error by ~16 (RK4), ~2 for Euler."""
    def end_state(substeps, integrator):
        sim = Simulator(planar2, 1e-2, substeps=substeps, integrator=integrator)
        sim.reset([0.4, -0.6], [1.0, 0.5])
        for k in range(100):
            sim.step(np.array([5.0 * np.sin(k * 0.01), 1.0]))
        return np.concatenate([sim.q, sim.v])

    ref = end_state(256, 'rk4')
    e1 = np.abs(end_state(2, 'rk4') - ref).max()
    e2 = np.abs(end_state(4, 'rk4') - ref).max()
    assert 12 < e1 / e2 < 20, e1 / e2
    e1 = np.abs(end_state(64, 'euler') - ref).max()
    e2 = np.abs(end_state(128, 'euler') - ref).max()
    assert 1.7 < e1 / e2 < 2.3, e1 / e2


def test_zero_order_hold_torque_and_saturation(planar2):
    """Commands beyond the URDF effort limit are clipped, reported, and the sample says so."""
    sim = Simulator(planar2, 1e-3)
    sim.reset([0.0, 0.0])
    s = sim.step([500.0, -20.0])
    np.testing.assert_array_equal(s.tau, [200.0, -20.0])
    np.testing.assert_array_equal(s.saturated, [True, False])
    assert s.t == pytest.approx(1e-3)


def test_joint_stops_hold_the_limit_and_count_as_disturbance(planar2):
    """With stops enforced, pushing into a limit stays within 0.05 rad of it, and the stop
    torque appears in the true disturbance balancing the push; without stops it passes."""
    push = np.array([150.0, 0.0])
    sim = Simulator(planar2, 1e-3, substeps=2, enforce_joint_limits=True)
    sim.reset([2.9, 0.0])
    for _ in range(3000):
        s = sim.step(push + planar2.gravity(sim.q))
    assert planar2.position_upper[0] < s.q_true[0] < planar2.position_upper[0] + 0.05
    assert s.tau_d[0] == pytest.approx(-150.0, rel=0.02)
    free = Simulator(planar2, 1e-3, enforce_joint_limits=False)
    free.reset([2.9, 0.0])
    for _ in range(1000):
        free.step(push + planar2.gravity(free.q))
    assert free.q[0] > planar2.position_upper[0] + 0.5


def test_sensor_noise_is_seeded_and_quantized(planar2):
    """Same seed, same noise; positions land on the encoder grid; velocity noise has the
    configured standard deviation."""
    def run(seed):
        sim = Simulator(planar2, 1e-3, noise=SensorNoise(1e-3, 0.01, seed))
        sim.reset([0.1234567, 0.0])
        return np.array([sim.step(planar2.gravity(sim.q)).v for _ in range(2000)])
    a, b = run(1), run(1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, run(2))
    assert np.std(a[:, 1]) == pytest.approx(0.01, rel=0.1)
    sim = Simulator(planar2, 1e-3, noise=SensorNoise(1e-3, 0.0, 0))
    s = sim.reset([0.1234567, 0.0])
    assert s.q[0] == pytest.approx(0.123, abs=1e-12)
    assert s.q_true[0] == 0.1234567


def test_disturbance_profiles(planar2):
    """Profiles: timing of step/pulse, sum, tool force = J^T F, payload = J_v^T m g."""
    q, v = np.array([0.3, 0.4]), np.zeros(2)
    step = Step(np.array([20.0, 20.0]), 5.0)
    assert not step.torque(4.999, q, v, planar2).any()
    np.testing.assert_array_equal(step.torque(5.0, q, v, planar2), [20.0, 20.0])
    pulse = Pulse(np.array([1.0, 2.0]), 1.0, 0.5)
    assert pulse.torque(1.2, q, v, planar2)[1] == 2.0
    assert not pulse.torque(1.5, q, v, planar2).any()
    total = Sum([Sinusoid(np.ones(2)), step])
    np.testing.assert_allclose(total.torque(6.0, q, v, planar2), np.sin(6.0) + 20.0)
    force = np.array([10.0, 0.0, -5.0])
    tf = ToolForce(force, np.zeros(3), 0.0, 1.0)
    J = planar2.tool_jacobian(q)
    np.testing.assert_allclose(tf.torque(0.5, q, v, planar2), J[:3].T @ force)
    assert not tf.torque(1.0, q, v, planar2).any()
    pay = ToolWeight(2.0)
    np.testing.assert_allclose(pay.torque(0.0, q, v, planar2),
                               J[:3].T @ np.array([0.0, 0.0, -2.0 * 9.81]))


def test_disturbance_parameters_are_validated():
    """Unknown type or field, wrong length and bad duration are refused by name."""
    with pytest.raises(ParameterError, match="disturbance.d.type' = 'ramp'"):
        disturbance_from_params('d', {'type': 'ramp'}, 2)
    with pytest.raises(ParameterError, match='disturbance.d.t0'):
        disturbance_from_params('d', {'type': 'step', 't0': 1.0}, 2)
    with pytest.raises(ParameterError, match='disturbance.d.value'):
        disturbance_from_params('d', {'type': 'step', 'value': [1.0, 2.0, 3.0]}, 2)
    with pytest.raises(ParameterError, match='disturbance.d.duration'):
        disturbance_from_params('d', {'type': 'pulse', 'duration': 0.0}, 2)
    with pytest.raises(ParameterError, match="renamed 'tool_weight'.*plant.part"):
        disturbance_from_params('d', {'type': 'payload', 'mass': 1.0}, 2)


def test_simulator_parameters_are_validated(planar2):
    """dt, substeps, integrator and command length are checked."""
    with pytest.raises(ParameterError, match="'dt'"):
        Simulator(planar2, 0.0)
    with pytest.raises(ParameterError, match="'substeps'"):
        Simulator(planar2, 1e-3, substeps=0)
    with pytest.raises(ParameterError, match="'integrator' = 'rk45'"):
        Simulator(planar2, 1e-3, integrator='rk45')
    sim = Simulator(planar2, 1e-3)
    sim.reset([0.0, 0.0])
    with pytest.raises(ParameterError, match="'tau'"):
        sim.step([1.0, 2.0, 3.0])
