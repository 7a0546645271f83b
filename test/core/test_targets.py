"""The observer targets on the paper's Table 1 scenario, closed loop at 1 kHz (issue targets).

Observer friction model equal to the simulator's; the figures are checked against linear
theory (alpha = 1, GMO) and against the finite-time targets (alpha < 1).
"""

import numpy as np
import pytest
from scipy_free_roots import settling_double_pole, settling_first_order

from almega_fto_ros.core.analysis import metrics
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.analysis.evaluation import TRANSIENT, evaluate, events_from_params
from almega_fto_ros.core.scenario import load_scenario

K1, K2, K0 = 200.0, 10000.0, 100.0


def steady_rms(res, name, t_until=None):
    """Per-joint RMS estimation error after the transient (and before t_until) [N·m]."""
    t = res.t
    mask = (t >= TRANSIENT) & (t < (t_until if t_until is not None else np.inf))
    e = res.tau_hat[name][mask] - res.tau_d[mask]
    return np.sqrt(np.mean(e ** 2, axis=0))


def fto_theory_rms(omega=1.0, amp=1.0):
    """RMS of e on tau_d = amp sin(omega t): |s(s+K1)/(s^2+K1 s+K2)| at s = j omega."""
    s = 1j * omega
    return amp * abs(s * (s + K1) / (s * s + K1 * s + K2)) / np.sqrt(2)


def gmo_theory_rms(omega=1.0, amp=1.0):
    """RMS of e on amp sin(omega t) for the GMO: |s/(s+K0)| at s = j omega."""
    s = 1j * omega
    return amp * abs(s / (s + K0)) / np.sqrt(2)


@pytest.fixture(scope='module')
def table1():
    """The paper's Table 1 run (alpha = 1), with the GMO side by side."""
    return run_closed_loop(load_scenario('paper_table1'), ['fto_momentum', 'gmo'])


@pytest.fixture(scope='module')
def step_linear():
    """Table 1 plus a 20 N·m step at t = 5 s, alpha = 1, with the GMO."""
    return run_closed_loop(load_scenario('paper_step'), ['fto_momentum', 'gmo'], duration=6.0)


@pytest.fixture(scope='module')
def step_finite_time():
    """Table 1 plus the step, momentum FTO with alpha = 0.7."""
    sc = load_scenario('paper_step', {'fto_observer': {'alpha': 0.7}})
    return run_closed_loop(sc, ['fto_momentum'])


def test_linear_fto_rms_matches_theory(table1):
    """alpha = 1, K1 = 200, K2 = 10000: RMS error on sin t within 1.2 % of linear theory
    (0.0141 N·m) on every joint (docs/RESULTS.md: +0.7 %, measured 0.01424 / 0.01424 /
    0.01425 N·m)."""
    theory = fto_theory_rms()
    assert theory == pytest.approx(0.014141, rel=1e-3)
    rms = steady_rms(table1, 'fto_momentum')
    np.testing.assert_allclose(rms, theory, rtol=0.012)


def test_gmo_rms_matches_theory(table1):
    """GMO, K0 = 100: RMS error on sin t within 0.6 % of theory (0.00707 N·m; measured
    +0.2 to +0.4 %, docs/RESULTS.md)."""
    np.testing.assert_allclose(steady_rms(table1, 'gmo'), gmo_theory_rms(), rtol=0.006)


def test_linear_fto_settling_matches_theory(step_linear):
    """alpha = 1: 2 % settling after the 20 N·m step within 4 % of the double-pole theory
    (58.3 ms; measured 59 ms, the 1 ms grid); GMO within 4 % of its first-order theory
    (39.1 ms; measured 40 ms). docs/RESULTS.md has both."""
    t_fto = settling_double_pole(100.0)
    assert t_fto == pytest.approx(0.0583, abs=2e-4)
    ts = metrics.settling_time(step_linear.t, step_linear.tau_d,
                               step_linear.tau_hat['fto_momentum'], 5.0, np.full(3, 20.0))
    np.testing.assert_allclose(ts, t_fto, rtol=0.04)
    ts = metrics.settling_time(step_linear.t, step_linear.tau_d, step_linear.tau_hat['gmo'],
                               5.0, np.full(3, 20.0))
    np.testing.assert_allclose(ts, settling_first_order(K0), rtol=0.04)


#: The finite-time form's figures (docs/RESULTS.md's table, α = 0.7): RMS on sin t 0.000307
#: N·m, 46 x more accurate than α = 1, 12 ms settling; the bounds are 1.5 x of each.
FINITE_TIME_RMS = 1.5 * 0.000307
FINITE_TIME_GAIN = 46.0 / 1.5


def test_finite_time_fto_beats_linear(step_finite_time, table1):
    """Momentum FTO with alpha = 0.7, same K1, K2: RMS on sin t <= 1.5 x 0.000307 N·m, at
    least 46 / 1.5 times smaller than alpha = 1's on every joint (measured 2.7e-4 / 1.8e-4 /
    3.6e-4 N·m, 52 / 81 / 40 x), and 2 % settling after the step <= 15 ms (12 ms measured):
    the finite-time advantage."""
    res = step_finite_time
    rms = steady_rms(res, 'fto_momentum', t_until=5.0)
    assert np.all(rms <= FINITE_TIME_RMS), rms
    linear = steady_rms(table1, 'fto_momentum')
    assert np.all(linear / rms >= FINITE_TIME_GAIN), linear / rms
    ts = metrics.settling_time(res.t, res.tau_d, res.tau_hat['fto_momentum'], 5.0,
                               np.full(3, 20.0))
    assert np.all(ts <= 0.015), ts


def test_compensation_reduces_tracking_error(step_finite_time):
    """tau = tau_ctrl - tau_hat_d (paper Fig. 2) reduces the tracking error under the paper's
    disturbance plus the step: RMS and max drop on every joint, and joint 3 meets the paper's
    0.1 % requirement only with compensation."""
    sc = load_scenario('paper_step', {'fto_observer': {'alpha': 0.7},
                                      'effort_controller': {'compensate_disturbance': True}})
    comp = run_closed_loop(sc, ['fto_momentum'])
    base = metrics.tracking_error_stats(step_finite_time.t, step_finite_time.q_des,
                                        step_finite_time.q_true)
    with_c = metrics.tracking_error_stats(comp.t, comp.q_des, comp.q_true)
    assert np.all(with_c.rms < 0.85 * base.rms), (with_c.rms, base.rms)
    assert np.all(with_c.max_abs < 0.6 * base.max_abs), (with_c.max_abs, base.max_abs)
    assert np.all(with_c.relative_percent < 0.1)


def test_paper_tracking_requirement(table1):
    """The paper's Table 1 set-up tracks sin t on all three joints with an error below 0.1 %
    (RMS error / RMS reference) with the configured gains at 1 kHz."""
    st = metrics.tracking_error_stats(table1.t, table1.q_des, table1.q_true)
    assert np.all(st.relative_percent < 0.1), st.relative_percent
    assert np.all(st.max_abs < 1e-3), st.max_abs


@pytest.mark.parametrize('observer', ['gmo', 'fto_full', 'fto_reduced', 'fto_momentum'])
def test_every_observer_recovers_a_constant_disturbance(observer):
    """Arm holding a pose under gravity and friction, constant tau_d = [15, -10, 5] N·m:
    every observer's estimate is within 1e-6 N·m of it after 1 s."""
    over = {'almega_sim': {'disturbances': ['c'], 'disturbance.c.type': 'constant',
                           'disturbance.c.value': [15.0, -10.0, 5.0],
                           'initial_position': [0.3, 0.4, 0.2], 'initial_velocity': 0.0},
            'effort_controller': {'reference.type': 'constant',
                                  'reference.offset': [0.3, 0.4, 0.2]},
            'fto_observer': {'alpha': 0.8, 'K1': 300.0, 'K2': 30000.0, 'K3': 1000000.0}}
    res = run_closed_loop(load_scenario('paper_table1', over), [observer], duration=1.5)
    err = np.abs(res.tau_hat[observer][res.t >= 1.0] - [15.0, -10.0, 5.0]).max()
    assert err < 1e-6, err


def test_evaluation_tables_report_the_same_figures(step_finite_time):
    """The metrics tables (what simulate prints) carry exactly the figures the metrics give
    on the same run: the settling time after the step (the <= 15 ms target), the steady-state
    RMS outside the step's 0.1 s, the tracking RMS, the detection delay and no false
    positive; the printed text shows them."""
    res = step_finite_time
    sc = load_scenario('paper_step')
    tables = evaluate(res.joint_names, res.t, res.q_des, res.q_true, res.tau_d, res.tau_hat,
                      events_from_params(sc.values['almega_sim'], 3), res.collision)
    assert set(tables) == {'tracking', 'fto_momentum', 'collision'}
    cols = tables['fto_momentum'].columns
    settle = metrics.settling_time(res.t, res.tau_d, res.tau_hat['fto_momentum'], 5.0,
                                   np.full(3, 20.0))
    assert cols['settle 2% step20'][0] == 'ms'
    np.testing.assert_array_equal(cols['settle 2% step20'][1], settle * 1e3)
    assert np.all(cols['settle 2% step20'][1] <= 15.0)
    steady = (res.t >= TRANSIENT) & ~((res.t >= 5.0) & (res.t < 5.1))
    e = res.tau_hat['fto_momentum'][steady] - res.tau_d[steady]
    np.testing.assert_allclose(cols['rms'][1], np.sqrt(np.mean(e ** 2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(cols['max'][1], np.abs(e).max(axis=0), rtol=1e-12)
    tracking = metrics.tracking_error_stats(res.t, res.q_des, res.q_true)
    np.testing.assert_array_equal(tables['tracking'].columns['rms'][1], tracking.rms)
    coll = tables['collision'].columns
    delay = metrics.detection_delay(res.t, res.collision, 5.0)
    np.testing.assert_array_equal(coll['delay step20'][1], [delay * 1e3])
    assert 0 < delay <= 0.015, delay
    assert coll['false positives'][1][0] == 0
    text = tables['fto_momentum'].to_text()
    for value in settle * 1e3:
        assert f'{value:.4g}' in text, (value, text)


def test_noise_no_false_positive_in_60_s_and_fast_detection():
    """Default sensor noise, package default observer (momentum FTO, alpha = 1, the tuning
    step's choice on the realistic plant) and thresholds: no collision flag over 60 s of the
    paper trajectory, and the 20 N·m step at t = 60 s is detected within 10 ms (measured
    8 ms)."""
    sc = load_scenario('noise')
    res = run_closed_loop(sc)
    assert sc.values['fto_observer']['alpha'] == 1.0
    before = res.t < 60.0
    assert not res.collision[before].any(), res.t[before][res.collision[before]][:5]
    delay = metrics.detection_delay(res.t, res.collision, 60.0)
    assert delay <= 0.010, delay
    noise_rms = steady_rms(res, res.primary, t_until=60.0)
    assert np.all(noise_rms < 0.6), noise_rms   # measured 0.44 / 0.34 / 0.06 N·m
