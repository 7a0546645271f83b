"""The collision reaction (core/control/reaction.py): each strategy's law, the latched and
unlatched rules, the flag-to-reaction time, parameter validation, and the closed loop on
`contact`."""

import math

import numpy as np
import pytest

from almega_fto_ros.core import params as P
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.sim.contact import contact_metrics
from almega_fto_ros.core.control.reaction import MODES, ReactionConfig
from almega_fto_ros.core.scenario import build_model, build_reactive_controller, load_scenario
from almega_fto_ros.errors import ParameterError


def controller(**reaction):
    """The package's controller on the 3-axis model with ``reaction.*`` overrides."""
    values = P.with_defaults(P.CONTROLLER, {f'reaction.{k}': v for k, v in reaction.items()})
    return build_reactive_controller(values, build_model(values))


Q = np.array([0.3, 0.2, 0.6])
V = np.array([0.5, -0.4, 0.2])
TAU_HAT = np.array([30.0, -20.0, 5.0])


def test_none_keeps_tracking_and_records_the_flag():
    """strategy none: the command is the tracking law's, flag or not; no reaction counted."""
    ctrl = controller(strategy='none')
    ref = controller(strategy='none').tracking
    for k, flag in enumerate((False, True, True)):
        t = 0.001 * k
        tau = ctrl.cycle(t, Q, V, 0.001, TAU_HAT, flag)
        np.testing.assert_array_equal(tau, ref.cycle(t, Q, V, 0.001, TAU_HAT))
    assert ctrl.state.mode == 'tracking' and ctrl.state.reactions == 0
    assert ctrl.state.flag_time == 0.001 and math.isnan(ctrl.state.delay)


def test_stop_holds_the_position_at_the_flag():
    """strategy stop: tau = G(q) + Kp (q_flag - q) - Kd q_dot from the flag's own state."""
    ctrl = controller(strategy='stop')
    ctrl.cycle(0.0, Q, V, 0.0, TAU_HAT, False)
    ctrl.cycle(0.001, Q, V, 0.001, TAU_HAT, True)
    assert ctrl.state.mode == 'stopping' and ctrl.state.delay == 0.0
    q2 = Q + 0.01
    tau = ctrl.cycle(0.002, q2, V, 0.001, TAU_HAT, True)
    m = ctrl.model
    expected = m.gravity(q2) + ctrl.tracking.kp * (Q - q2) - ctrl.tracking.kd * V
    np.testing.assert_allclose(tau, np.clip(expected, -m.effort_limit, m.effort_limit),
                               rtol=1e-12)
    np.testing.assert_array_equal(ctrl.q_des, Q)


def test_float_is_gravity_and_friction_compensation():
    """strategy float: tau = G(q) + tau_f(q_dot) - D q_dot, whatever the reference and the
    estimate."""
    ctrl = controller(strategy='float', damping=[5.0, 4.0, 1.0])
    tau = ctrl.cycle(0.5, Q, V, 0.001, TAU_HAT, True)
    m = ctrl.model
    np.testing.assert_allclose(tau, m.gravity(Q) + m.friction_torque(V)
                               - np.array([5.0, 4.0, 1.0]) * V, rtol=1e-12)
    assert ctrl.state.mode == 'floating'


def test_reflex_retracts_for_its_duration_then_holds():
    """reflex: G + tau_f + K_R tau_hat - D_R q_dot for reflex_duration, then a hold there."""
    ctrl = controller(strategy='reflex', reflex_gain=[2.0, 1.0, 0.5], damping=10.0,
                      reflex_duration=0.01)
    m = ctrl.model
    tau = ctrl.cycle(1.0, Q, V, 0.001, TAU_HAT, True)
    expected = (m.gravity(Q) + m.friction_torque(V) + np.array([2.0, 1.0, 0.5]) * TAU_HAT
                - 10.0 * V)
    np.testing.assert_allclose(tau, np.clip(expected, -m.effort_limit, m.effort_limit),
                               rtol=1e-12)
    ctrl.cycle(1.009, Q, V, 0.001, TAU_HAT, True)
    assert ctrl.state.mode == 'retracting'
    q_end = Q - 0.02
    tau = ctrl.cycle(1.010, q_end, V, 0.001, TAU_HAT, True)
    assert ctrl.state.mode == 'holding'
    expected = m.gravity(q_end) - ctrl.tracking.kd * V
    np.testing.assert_allclose(tau, np.clip(expected, -m.effort_limit, m.effort_limit),
                               rtol=1e-12)


def test_latched_stays_until_reset_and_unlatched_resumes_after_the_delay():
    """Latched: the flag clearing changes nothing until reset(); unlatched: tracking resumes
    once the flag has been clear for resume_delay, and a new rising edge reacts again."""
    latched = controller(strategy='float')
    latched.cycle(0.0, Q, V, 0.0, None, True)
    for k in range(1, 2000):
        latched.cycle(0.001 * k, Q, V, 0.001, None, False)
    assert latched.state.mode == 'floating'
    latched.reset()
    latched.cycle(2.0, Q, V, 0.001, None, False)
    assert latched.state.mode == 'tracking'

    free = controller(strategy='float', latched=False, resume_delay=0.1)
    free.cycle(0.0, Q, V, 0.0, None, True)
    modes = [free.cycle(0.001 * k, Q, V, 0.001, None, k < 50) is not None
             and free.state.mode for k in range(1, 300)]
    first_tracking = modes.index('tracking') + 1           # step index of the resumption
    assert first_tracking == 150                           # flag clear from 0.050 s + 0.1 s
    free.cycle(0.400, Q, V, 0.001, None, True)
    assert free.state.mode == 'floating' and free.state.reactions == 2


def test_a_flag_given_late_is_answered_on_the_next_state():
    """Real time: the flag of state k arrives after it; the next cycle reacts (delay 1 h)."""
    ctrl = controller(strategy='stop')
    ctrl.cycle(0.000, Q, V, 0.0, None)
    ctrl.flag(0.000, True)
    ctrl.cycle(0.004, Q, V, 0.004, None)
    assert ctrl.state.mode == 'stopping'
    assert ctrl.state.delay == pytest.approx(0.004, abs=1e-12)


@pytest.mark.parametrize('name, bad', [
    ('strategy', 'brake'), ('reflex_gain', -1.0), ('reflex_gain', [1.0, 2.0]),
    ('damping', -0.5), ('reflex_duration', 0.0), ('resume_delay', -1.0),
    ('latched', 'yes'), ('service_type', 'empty'),
])
def test_bad_reaction_parameters_are_refused_by_name(name, bad):
    """Each reaction parameter is validated: the error names it and the value."""
    with pytest.raises(ParameterError, match=f'reaction.{name}'):
        values = P.with_defaults(P.CONTROLLER, {f'reaction.{name}': bad})
        ReactionConfig.from_params(values, 3)


def run_contact(strategy, scenario='contact'):
    """Run the contact scenario with a strategy; return (result, metrics)."""
    result = run_closed_loop(load_scenario(scenario,
                                           {P.CONTROLLER: {'reaction.strategy': strategy}}))
    m = contact_metrics(result.t, result.contact_force, result.penetration, result.collision,
                        result.reaction_delay)
    return result, m


@pytest.fixture(scope='module')
def contact_runs():
    """The contact scenario with each strategy (3-axis, its default speed)."""
    return {s: run_contact(s) for s in ('none', 'stop', 'float', 'reflex')}


#: The documented figures (README "Collision reaction", docs/collision_reaction.md's table and
#: "How to read it"; measured 2026-12-25 with this file's runs): reflex and float cut the peak
#: to <= 34 % of no reaction (3-axis ω = 1: 34.0 % / 30.4 %; ω = 0.5: 18.9 / 16.9 %; 6-axis
#: 12.6 / 12.4 %), stop to <= 18 % (18.2 / 10.8 / 12.0 %); reflex ends the contact in 26-57 ms
#: (57 / 56 / 26 ms), float in 76 ms on the 3-axis model and 0.67-0.84 s on the 6-axis
#: (0.835 s at ω = 1). The bounds are these figures with the rounding of the docs' last digit.
PEAK_RATIO = 0.345
STOP_PEAK_RATIO = 0.19
REFLEX_DURATION = 0.060
FLOAT_DURATION_3AXIS = 0.080
FLOAT_DURATION_6AXIS = 0.85


def test_reflex_and_float_cut_the_peak_force_and_end_the_contact(contact_runs):
    """The documented criterion (3-axis, fast): reflex and float peak <= 34 % of none, reflex
    ends the contact within 57 ms and float within 76 ms (:data:`PEAK_RATIO` ...); stop brakes
    harder (<= 18 %) but clamps (the contact lasts)."""
    none = contact_runs['none'][1]
    assert none.peak_force > 1000.0 and not math.isnan(none.detection_delay)
    assert 1.2 < none.duration < 2.2, none  # the reference comes back after 1.3-2.1 s
    for strategy, longest in (('float', FLOAT_DURATION_3AXIS), ('reflex', REFLEX_DURATION)):
        m = contact_runs[strategy][1]
        assert m.peak_force <= PEAK_RATIO * none.peak_force, (strategy, m, none)
        assert m.duration <= longest, (strategy, m, none)
    stop = contact_runs['stop'][1]
    assert stop.peak_force <= STOP_PEAK_RATIO * none.peak_force, (stop, none)
    assert stop.duration > none.duration        # held against the body to the end


@pytest.mark.parametrize('scenario, omega', [('contact', 0.5), ('contact_almega16', 1.0)])
def test_the_criterion_holds_at_the_slow_speed_and_on_six_axes(scenario, omega):
    """The same criterion at the slow speed (3-axis) and on the 6-axis Almega: peaks <= 34 %,
    reflex within 57 ms, float within 76 ms (3-axis) or 0.84 s (6-axis: the base bounces off
    and the wrist folds)."""
    n = 3 if scenario == 'contact' else 6
    runs = {}
    for strategy in ('none', 'float', 'reflex'):
        overrides = {P.CONTROLLER: {'reaction.strategy': strategy, 'reference.omega': omega},
                     P.SIM: {'initial_velocity': [omega] + [0.0] * (n - 1)}}
        r = run_closed_loop(load_scenario(scenario, overrides))
        runs[strategy] = contact_metrics(r.t, r.contact_force, r.penetration, r.collision,
                                         r.reaction_delay)
    none = runs['none']
    float_longest = FLOAT_DURATION_3AXIS if n == 3 else FLOAT_DURATION_6AXIS
    for strategy, longest in (('float', float_longest), ('reflex', REFLEX_DURATION)):
        assert runs[strategy].peak_force <= PEAK_RATIO * none.peak_force, (strategy, runs)
        assert runs[strategy].duration <= longest, (strategy, runs)


def test_offline_reaction_is_on_the_flag_sample(contact_runs):
    """Offline the controller answers the state that raised the flag: delay 0 (<= 1 period)."""
    for strategy in ('stop', 'float', 'reflex'):
        result, m = contact_runs[strategy]
        assert result.reactions == 1
        assert m.reaction_delay == 0.0
        first = int(np.argmax(result.reaction_mode != MODES.index('tracking')))
        assert result.collision[first] and not result.collision[first - 1]


@pytest.mark.parametrize('strategy', ['none', 'stop'])
def test_a_new_collision_is_reported_once_until_reset(strategy):
    """flag() returns True once per collision (the real-arm action's edge): not again while
    latched, even if the flag toggles; again after reset()."""
    ctrl = controller(strategy=strategy)
    edges = [ctrl.flag(0.001 * k, f) for k, f in enumerate((False, True, True, False, True))]
    assert edges == [False, True, False, False, False]
    ctrl.reset()
    assert ctrl.flag(0.01, False) is False and ctrl.flag(0.011, True) is True
