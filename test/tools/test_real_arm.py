"""The realistic plant: friction models, a perturbed plant with payload, effort as a sensor,
stamp jitter and drops, and the stream rules the observer node and replay share."""

import numpy as np
import pinocchio as pin
import pytest

from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.estimation.stream import EstimationStream, run_stream
from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation.observers import make_observer
from almega_fto_ros.core.sim.plant import add_payload, perturbed_inertias, with_inertias
from almega_fto_ros.core.scenario import build_plant, load_scenario
from almega_fto_ros.core.sim.simulator import EffortSensor, StreamTiming
from almega_fto_ros.errors import ParameterError

V = np.array([-1.0, -0.05, 0.0, 0.003, 0.5])


def test_friction_models_follow_their_formulas():
    n = len(V)
    cv = Friction.from_params(n, coulomb=8.0, viscous=6.0, epsilon=0.01)
    assert np.array_equal(cv.torque(V), 8.0 * np.tanh(V / 0.01) + 6.0 * V)
    st = Friction.from_params(n, model='stribeck', coulomb=8.0, static=12.0,
                              stribeck_velocity=0.1, viscous=6.0, offset=0.5)
    level = 8.0 + 4.0 * np.exp(-(V / 0.1) ** 2)
    assert np.allclose(st.torque(V), level * np.tanh(V / 0.01) + 6.0 * V + 0.5, atol=1e-12)
    # just off zero the Stribeck level is the static one, at speed the Coulomb one
    assert st.torque(np.full(n, 0.05))[0] == pytest.approx(12 - 4 * (1 - np.exp(-0.25)) + 0.8,
                                                           rel=0.05)
    sg = Friction.from_params(n, model='sigmoid', phi1=17.0, phi2=40.0, phi3=0.02,
                              viscous=5.0, offset=0.6)
    expected = (17 / (1 + np.exp(-40 * (V + 0.02))) - 17 / (1 + np.exp(-40 * 0.02)) + 5 * V
                + 0.6)
    assert np.allclose(sg.torque(V), expected, atol=1e-12)
    assert sg.torque(np.zeros(n)) == pytest.approx(np.full(n, 0.6), abs=1e-12)
    # round trip through the parameters
    again = Friction.from_values(sg.to_params(), n)
    assert np.array_equal(again.torque(V), sg.torque(V))


@pytest.mark.parametrize('kwargs, name', [
    (dict(model='lugre'), 'friction.model'), (dict(phi2=0.0), 'friction.phi2'),
    (dict(stribeck_velocity=-1.0), 'friction.stribeck_velocity'),
    (dict(coulomb=-1.0), 'friction.coulomb'), (dict(phi1=[1.0, 2.0]), 'friction.phi1')])
def test_friction_parameter_errors_name_the_parameter(kwargs, name):
    with pytest.raises(ParameterError) as exc:
        Friction.from_params(3, **kwargs)
    assert name in str(exc.value)


def test_perturbed_plant_and_payload_leave_the_nominal_model_alone():
    nominal = RobotModel.from_name('almega16_3axis')
    before = [pin.Inertia(i) for i in nominal.pin_model.inertias]
    inertias = perturbed_inertias(nominal, 0.25, 0.02, seed=16)
    for j, (new, old) in enumerate(zip(inertias, before[1:])):
        assert 0.75 <= new.mass / old.mass <= 1.25
        assert np.all(np.abs(new.lever - old.lever) <= 0.02 + 1e-12)
        assert np.all(np.linalg.eigvalsh(new.inertia) > 0)
    loaded = add_payload(nominal, inertias, 5.0, [0.0, 0.0, 0.05], 0.06)
    plant = with_inertias(nominal, loaded)
    total = sum(i.mass for i in list(plant.pin_model.inertias)[1:])
    assert total == pytest.approx(sum(i.mass for i in inertias) + 5.0, rel=1e-12)
    for a, b in zip(nominal.pin_model.inertias, before):
        assert np.allclose(a.toDynamicParameters(), b.toDynamicParameters(), atol=0)
    # the payload's weight at its centre of mass, through the tool Jacobian: J^T F
    q = np.array([0.3, -0.4, 0.7])
    unloaded = with_inertias(nominal, inertias)
    dG = plant.gravity(q) - unloaded.gravity(q)
    frame = nominal.pin_model.getFrameId(nominal.tool_frame)
    pin.framesForwardKinematics(plant.pin_model, plant.pin_data, q)
    J = pin.computeFrameJacobian(plant.pin_model, plant.pin_data, q, frame,
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    R = plant.pin_data.oMf[frame].rotation
    r = R @ np.array([0.0, 0.0, 0.05])
    F = np.array([0.0, 0.0, -5.0 * 9.81])
    wrench = np.concatenate([F, np.cross(r, F)])
    assert np.allclose(dG, -(J.T @ wrench), atol=1e-9)


def test_effort_sensor_noise_bias_scale_and_quantum():
    sensor = EffortSensor(1.0, 0.01, np.array([1.5, -2.0]), np.array([1.0, 1.1]), seed=3)
    tau = np.array([100.0, -50.0])
    samples = np.array([sensor.measure(tau) for _ in range(20000)])
    assert np.mean(samples, axis=0) == pytest.approx([101.5, -57.0], abs=0.03)
    assert np.std(samples, axis=0) == pytest.approx([1.0, 1.0], rel=0.03)
    assert np.allclose(samples / 0.01, np.round(samples / 0.01), atol=1e-6)


def test_stream_timing_jitter_and_drop_runs():
    timing = StreamTiming(5e-5, 0.01, 8, seed=5)
    dt, N = 1e-3, 100_000
    out = [timing.next(k * dt, dt, k == 0) for k in range(N)]
    stamps = np.array([s for s, _ in out])
    received = np.array([r for _, r in out])
    assert np.all(np.diff(stamps) > 0)
    err = stamps - np.arange(N) * dt
    assert np.std(err) == pytest.approx(5e-5, rel=0.05)
    steps = np.diff(np.flatnonzero(received))
    assert steps.max() == 9 and steps.min() == 1    # 1 ms to 9 ms, as real 1 kHz logs
    # a gap starts at 1 % of the samples; its mean length is 4.5 samples
    assert (~received).mean() == pytest.approx(0.01 * 4.5 / (1 + 0.01 * 4.5), rel=0.1)


def _stream(max_gap=0.05, **kwargs):
    model = RobotModel.from_name('almega16_3axis')
    obs = make_observer('gmo', model, K0=100.0)
    return EstimationStream(obs, CollisionDetector.from_params(3, 8.0, 12.0), 1000.0, max_gap,
                            **kwargs)


def test_stream_rules_in_seconds():
    s = _stream()
    q, v, tau = np.zeros(3), np.zeros(3), np.zeros(3)
    G = s.observer.model.gravity(q)
    assert s.push(0, q, v, G).initialised
    assert s.push(1_000_000, q, v, G).used
    assert s.push(1_000_000, q, v, G).rejected == 'repeated stamp'
    out = s.push(10_000_000, q, v, G)             # a 9 ms gap at 1 kHz: bridged
    assert out.used and not out.initialised and (s.gaps, s.states_missed) == (1, 8)
    out = s.push(70_000_000, q, v, G)             # 60 ms > max_gap = 50 ms: held back
    assert out.held and s.gap_resets == 0
    out = s.push(71_000_000, q, v, G)             # the stream goes on from it: re-initialised
    held = out.earlier
    assert held.initialised and s.gap_resets == 1 and 'max_gap = 0.05 s' in held.events[0]
    assert held.ns == 70_000_000 and out.used
    out = s.push(5_000_000, q, v, tau)            # backwards: held back
    assert out.held
    out = s.push(6_000_000, q, v, tau)            # the stream goes on from it: a new stream
    assert out.earlier.initialised and s.restarts_detected == 1 and out.used
    # effort conversion: tau = scale * effort + offset
    c = _stream(effort_scale=[2.0, 2.0, 2.0], effort_offset=[1.0, 0.0, 0.0])
    assert np.array_equal(c.torque(np.array([1.0, 2.0, 3.0])), [3.0, 4.0, 6.0])
    # run-time changes (the node's parameter callback): validated before any is applied
    with pytest.raises(ParameterError):
        c.configure(max_gap=0.1, effort_scale=[1.0, 1.0])
    assert c.max_gap == 0.05
    c.configure(max_gap=0.1, effort_offset=0.0)
    assert c.max_gap_ns == 100_000_000 and np.array_equal(c.torque(np.ones(3)), [2.0] * 3)


def test_run_stream_equals_the_closed_loop_with_jitter_and_drops():
    """The offline loop's observer sees the stream through the same rules as replay does."""
    sc = load_scenario('real_arm', {'almega_sim': {'duration': 2.0}})
    res = run_closed_loop(sc, ['gmo'])
    assert (~res.received).sum() > 5 and np.any(res.stamp != res.t)
    obs_v = sc.values['fto_observer']
    from almega_fto_ros.core.estimation.stream import build_stream
    from almega_fto_ros.core.scenario import build_model
    stream = build_stream(obs_v, build_model(obs_v), 'gmo')
    ns = np.round(res.stamp[res.received] * 1e9).astype(np.int64)
    out = run_stream(stream, ns, res.q[res.received], res.v[res.received],
                     res.effort[res.received])
    assert np.array_equal(out.tau_hat, res.tau_hat['gmo'][res.received])


def test_real_arm_plant_differs_and_the_nominal_observer_sees_phantom_torque():
    sc = load_scenario('real_arm', {'almega_sim': {'duration': 8.0}})
    plant = build_plant(sc.values['almega_sim'])
    nominal = RobotModel.from_name('almega16_3axis')
    q = np.array([0.2, -0.3, 0.5])
    assert np.max(np.abs(plant.gravity(q) - nominal.gravity(q))) > 20.0
    res = run_closed_loop(sc, ['gmo'])
    err = res.tau_hat['gmo'][res.t > 1.0] - res.tau_d[res.t > 1.0]
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    # measured 2026-12-15: about 5 / 26 / 10 N·m RMS (model error, not noise)
    assert rms[1] > 15.0 and np.all(rms > 2.0), rms
    assert np.std(res.effort - res.tau) == pytest.approx(1.0, rel=0.05)


def test_identification_runs_on_the_real_arm_plant():
    """The identification scenario's plant is real_arm's: same perturbation, payload, friction,
    sensors and timing (the scenarios repeat the block; this keeps them equal)."""
    a = load_scenario('real_arm').values['almega_sim']
    b = load_scenario('identification').values['almega_sim']
    groups = ('plant', 'friction', 'effort_sensor', 'timing', 'noise')
    keys = [k for k in a if k.split('.')[0] in groups]
    assert len(keys) > 20 and {k: a[k] for k in keys} == {k: b[k] for k in keys}
    ident = load_scenario('identification').values['effort_controller']
    assert ident['reference.type'] == 'fourier' and ident['reference.harmonics'] == 5
