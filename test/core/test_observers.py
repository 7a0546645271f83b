"""Tests of the disturbance observers (GMO, full/reduced/momentum FTO); the implicit solve they
share is test_implicit.py's.

Plants:

- ``rotor1.urdf``: one joint about the vertical axis (no gravity, no Coriolis, constant
  inertia I), integrated in closed form under the zero-order-hold torque and the disturbance
  (exact, so every error measured is the observer's own);
- ``planar2.urdf``: a two-link arm in the vertical plane with gravity, Coriolis and friction,
  integrated with RK4 on substeps of h/20 (``RobotModel.forward_dynamics``, i.e. pin.aba).

Every sample follows the observers' convention: q_k, v_k at the end of the interval, tau_k
the torque held over it. Lines starting ``FIGURE`` (``pytest -s``) print the measured figures.
"""

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from almega_fto_ros.core.dynamics.model import Friction, RobotModel
from almega_fto_ros.core.estimation.observers import (FullFTO, GMO, make_observer, MomentumFTO,
                                                      OBSERVERS, ReducedFTO)
from almega_fto_ros.errors import ParameterError

DATA = Path(__file__).resolve().parents[1] / 'data'
H = 1e-3                 # sample interval [s]
STEP = 20.0              # step disturbance [N·m]
T_STEP = 0.1005          # step time, inside an interval [s]
NAMES = ['gmo', 'fto_full', 'fto_reduced', 'fto_momentum']


# --- helpers ---------------------------------------------------------------------------------


def rotor() -> RobotModel:
    """Return the 1-DoF rotor model (I = 0.25 kg·m², no friction)."""
    return RobotModel.from_urdf_file(DATA / 'rotor1.urdf', ['spin'])


def planar(friction: bool = True) -> RobotModel:
    """Return the 2-link planar arm, with Coulomb + viscous friction by default."""
    fr = Friction(np.array([0.4, 0.2]), np.array([0.3, 0.1]), 0.05) if friction else None
    return RobotModel.from_urdf_file(DATA / 'planar2.urdf', ['shoulder', 'elbow'],
                                     friction=fr)


def _disturbance_integrals(kind: str, t0: float, t1: float):
    """Return the single and double integrals of tau_d over [t0, t1] (from t0)."""
    if kind == 'sin':
        return np.cos(t0) - np.cos(t1), np.cos(t0) * (t1 - t0) - (np.sin(t1) - np.sin(t0))
    d = max(0.0, t1 - max(t0, T_STEP))
    return STEP * d, 0.5 * STEP * d * d


def true_disturbance(kind: str, t: np.ndarray) -> np.ndarray:
    """Return tau_d(t): ``sin t`` or a STEP at T_STEP [N·m]."""
    return np.sin(t) if kind == 'sin' else np.where(t >= T_STEP, STEP, 0.0)


def run_rotor(name: str, kind: str, duration: float, **gains):
    """Run an observer on the exact rotor plant; return (t, tau_hat_d, tau_d) per sample.

    The rotor carries an actuator torque ``0.2 sin(5 t)`` (held over each interval) besides
    the disturbance, so that the observer's known-input path is exercised.
    """
    model = rotor()
    inertia = model.mass_matrix(np.zeros(1))[0, 0]
    obs = make_observer(name, model, **gains)
    q, v = np.zeros(1), np.zeros(1)
    obs.reset(q, v)
    n = int(round(duration / H))
    t = np.arange(n + 1) * H
    est = np.zeros(n + 1)
    for k in range(1, n + 1):
        tau = 0.2 * np.sin(5.0 * t[k - 1])
        d1, d2 = _disturbance_integrals(kind, t[k - 1], t[k])
        q = q + v * H + (0.5 * tau * H * H + d2) / inertia
        v = v + (tau * H + d1) / inertia
        est[k] = obs.update(q, v, [tau], H)[0]
    return t, est, true_disturbance(kind, t)


def rms_one_period(t, est, true, start: float = 0.4) -> float:
    """Return the RMS of ``true - est`` over one period 2 pi of ``sin t`` from ``start``."""
    sel = (t >= start) & (t < start + 2.0 * np.pi)
    return float(np.sqrt(np.mean((true[sel] - est[sel]) ** 2)))


def settling_time(t, est, true, band: float = 0.02 * STEP) -> float:
    """Return the 2 % settling time after the step [s] (to the first sample that stays in)."""
    outside = np.nonzero((t >= T_STEP) & (np.abs(true - est) > band))[0]
    return 0.0 if len(outside) == 0 else float(t[outside[-1] + 1] - T_STEP)


def settle_theory(poles: int, rate: float) -> float:
    """Return the continuous 2 % settling time of an FTO with an ``poles``-fold pole at -rate.

    The error after a step is ``e^{-x} sum_{i<poles} x^i / i!`` with ``x = rate t``.
    """
    x = 5.0
    for _ in range(60):
        terms = [x ** i / np.prod(np.arange(1, i + 1)) for i in range(poles)]
        f = np.exp(-x) * sum(terms) - 0.02
        df = -np.exp(-x) * x ** (poles - 1) / np.prod(np.arange(1, poles))
        x -= f / df
    return x / rate


def error_rms_theory(num, den, omega: float = 1.0) -> float:
    """Return the RMS of ``|num(jw)/den(jw)| sin`` for polynomial coefficient lists."""
    s = 1j * omega
    return abs(np.polyval(num, s) / np.polyval(den, s)) / np.sqrt(2.0)


def rk4_step(model: RobotModel, q, v, tau, dist, t0: float, h: float, sub: int = 20):
    """Integrate q_ddot = aba(q, v, tau + tau_d(t)) (friction in the model) over h by RK4."""
    hs = h / sub
    for j in range(sub):
        t = t0 + j * hs

        def acc(tt, qq, vv):
            return model.forward_dynamics(qq, vv, tau + dist(tt))

        a1 = acc(t, q, v)
        a2 = acc(t + hs / 2, q + hs / 2 * v, v + hs / 2 * a1)
        a3 = acc(t + hs / 2, q + hs / 2 * v + hs * hs / 4 * a1, v + hs / 2 * a2)
        a4 = acc(t + hs, q + hs * v + hs * hs / 2 * a2, v + hs * a3)
        q, v = q + hs * v + hs * hs / 6 * (a1 + a2 + a3), v + hs / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, v


@lru_cache(maxsize=None)
def planar_trajectory(kind: str, duration: float = 1.0):
    """Return (Q, V, TAU, D) samples of the planar arm tracking a sinusoid under tau_d.

    ``kind`` is ``'const'`` (tau_d = [4, -2.5] N·m) or ``'sin'`` (tau_d = 3 sin t on both).
    A PD + gravity controller, computed from the state at t_{k-1}, gives tau_k.
    """
    if kind == 'const':
        def dist(t):
            return np.array([4.0, -2.5])
    else:
        def dist(t):
            return 3.0 * np.sin(t) * np.ones(2)
    plant = planar()
    q, v = np.array([0.3, 0.6]), np.zeros(2)
    kp, kd = np.array([400.0, 200.0]), np.array([40.0, 20.0])
    n = int(round(duration / H))
    Q, V, TAU, D = [q], [v], [np.zeros(2)], [dist(0.0)]
    for k in range(1, n + 1):
        t0 = (k - 1) * H
        q_ref = np.array([0.3 + 0.5 * np.sin(2 * t0), 0.6 + 0.8 * np.sin(3 * t0)])
        v_ref = np.array([np.cos(2 * t0), 2.4 * np.cos(3 * t0)])
        tau = plant.gravity(q) + kp * (q_ref - q) + kd * (v_ref - v)
        q, v = rk4_step(plant, q, v, tau, dist, t0, H)
        Q.append(q)
        V.append(v)
        TAU.append(tau)
        D.append(dist(k * H))
    return tuple(np.array(x) for x in (Q, V, TAU, D))


def run_planar(name: str, kind: str, **gains) -> np.ndarray:
    """Run an observer (its own model instance) over a planar trajectory; return estimates."""
    Q, V, TAU, _ = planar_trajectory(kind)
    obs = make_observer(name, planar(), **gains)
    obs.reset(Q[0], V[0])
    return np.array([obs.tau_d_hat] + [obs.update(Q[k], V[k], TAU[k], H)
                                       for k in range(1, len(Q))])


# --- registry, validation --------------------------------------------------------------------


def test_registry_and_unknown_name():
    """Check the registry names and that an unknown observer name is refused.

    The ParameterError names 'observer', the value and the valid choices.
    """
    assert OBSERVERS == {'gmo': GMO, 'fto_full': FullFTO, 'fto_reduced': ReducedFTO,
                         'fto_momentum': MomentumFTO}
    model = planar()
    for name in NAMES:
        obs = make_observer(name, model)
        assert obs.name == name and obs.n == 2
    with pytest.raises(ParameterError) as info:
        make_observer('luenberger', model)
    assert info.value.name == 'observer' and info.value.value == 'luenberger'
    assert 'fto_momentum' in info.value.expected


@pytest.mark.parametrize('name, bad_alphas, good_alphas', [
    ('fto_full', [2.0 / 3.0, 0.6, 1.0001, -1.0], [0.6667, 0.8, 1.0]),
    ('fto_reduced', [0.5, 0.3, 1.01], [0.5001, 0.7, 1.0]),
    ('fto_momentum', [0.5, 0.0, 1.5], [0.5001, 0.7, 1.0]),
])
def test_alpha_range_per_form(name, bad_alphas, good_alphas):
    """Check that alpha outside the form's range is refused.

    Full order 2/3 < alpha <= 1, the others 1/2 < alpha <= 1; refused at construction and by
    set_gains, with the range in the message.
    """
    model = planar()
    for alpha in bad_alphas:
        with pytest.raises(ParameterError) as info:
            make_observer(name, model, alpha=alpha)
        assert info.value.name == 'alpha' and '< alpha <= 1' in info.value.expected
        obs = make_observer(name, model)
        with pytest.raises(ParameterError):
            obs.set_gains(alpha=alpha)
    for alpha in good_alphas:
        make_observer(name, model, alpha=alpha)


@pytest.mark.parametrize('name', NAMES)
def test_gain_validation(name):
    """Check that bad gains are refused with the parameter's name.

    Non-positive, non-finite, non-numeric, wrong-length gains and unknown names are refused;
    a scalar broadcasts per joint; a refused set_gains changes nothing (atomic).
    """
    model = planar()
    cls = OBSERVERS[name]
    gain = 'K0' if name == 'gmo' else 'K2'
    for bad in (0.0, -5.0, [10.0, 0.0], [1.0, 2.0, 3.0], float('nan'), 'fast', [[1.0, 2.0]]):
        with pytest.raises(ParameterError) as info:
            cls(model, **{gain: bad})
        assert info.value.name == gain
    with pytest.raises(ParameterError) as info:
        cls(model, K9=1.0)
    assert info.value.name == 'K9'
    for theta in (0.49, 1.01):
        with pytest.raises(ParameterError):
            cls(model, theta=theta)
    obs = cls(model, **{gain: 50.0})
    np.testing.assert_array_equal(obs.gains[gain], [50.0, 50.0])
    before = obs.gains
    with pytest.raises(ParameterError):
        obs.set_gains(**{gain: [1.0, 2.0]}, theta=2.0)
    assert all(np.array_equal(before[k], v) for k, v in obs.gains.items())
    obs.set_gains(**{gain: [1.0, 2.0]})
    np.testing.assert_array_equal(obs.gains[gain], [1.0, 2.0])


@pytest.mark.parametrize('name', NAMES)
def test_sample_validation(name):
    """Check that dt <= 0 or non-finite and malformed q, v, tau are refused."""
    obs = make_observer(name, planar())
    obs.reset(np.zeros(2), np.zeros(2))
    for dt in (0.0, -1e-3, float('nan'), float('inf'), None, 'x'):
        with pytest.raises(ParameterError) as info:
            obs.update(np.zeros(2), np.zeros(2), np.zeros(2), dt)
        assert info.value.name == 'dt'
    for key, args in (('q', (np.zeros(3), np.zeros(2), np.zeros(2))),
                      ('v', (np.zeros(2), [0.0], np.zeros(2))),
                      ('tau', (np.zeros(2), np.zeros(2), [0.0, float('nan')]))):
        with pytest.raises(ParameterError) as info:
            obs.update(*args, H)
        assert info.value.name == key


# --- reset semantics -------------------------------------------------------------------------


@pytest.mark.parametrize('name', NAMES)
def test_reset_state_and_fixed_point(name):
    """Check that reset starts at tau_d0 with zero error and that this is a fixed point.

    After reset(q, v, tau_d0) the state equals the measured p, q_dot or q and the estimate
    tau_d0; on the exact rotor with tau_d = tau_d0 constant the estimate stays at tau_d0
    within 1e-9 N·m over 200 samples.
    """
    model = rotor()
    inertia = model.mass_matrix(np.zeros(1))[0, 0]
    obs = make_observer(name, model, **({} if name == 'gmo' else {'alpha': 0.8}))
    q, v, d = np.array([0.2]), np.array([1.5]), 3.0
    obs.reset(q, v, tau_d0=d)
    assert obs.initialized
    np.testing.assert_array_equal(obs.tau_d_hat, [d])
    st = obs.state()
    expected = {'gmo': {'p_hat': inertia * v - d / 100.0, 'r': [d]},
                'fto_full': {'z1': q, 'z2': v, 'z3': [d / inertia]},
                'fto_reduced': {'z1': v, 'z2': [d / inertia]},
                'fto_momentum': {'z1': inertia * v, 'z2': [d]}}[name]
    assert set(st) == set(expected)
    for key, value in expected.items():
        np.testing.assert_allclose(st[key], value, rtol=1e-15)
    for k in range(200):
        tau = 0.5 * np.cos(0.01 * k)
        q = q + v * H + 0.5 * (tau + d) * H * H / inertia
        v = v + (tau + d) * H / inertia
        est = obs.update(q, v, [tau], H)
    assert abs(est[0] - d) <= 1e-9


@pytest.mark.parametrize('name', NAMES)
def test_update_before_reset_resets_from_first_sample(name):
    """Check that an update() before reset() resets from that sample.

    The first call returns zeros; afterwards the observer behaves exactly like one reset at
    that sample; reset() again restarts it.
    """
    traj = planar_trajectory('const')
    Q, V, TAU, _ = traj
    auto = make_observer(name, planar())
    manual = make_observer(name, planar())
    assert not auto.initialized
    np.testing.assert_array_equal(auto.update(Q[5], V[5], TAU[5], H), np.zeros(2))
    manual.reset(Q[5], V[5])
    for k in range(6, 60):
        np.testing.assert_array_equal(auto.update(Q[k], V[k], TAU[k], H),
                                      manual.update(Q[k], V[k], TAU[k], H))
    assert np.any(auto.tau_d_hat != 0.0)
    auto.reset(Q[60], V[60])
    np.testing.assert_array_equal(auto.tau_d_hat, np.zeros(2))


def test_estimate_and_state_are_copies_and_set_gains_keeps_state():
    """Check that returned arrays are copies and that set_gains keeps the state."""
    Q, V, TAU, _ = planar_trajectory('const')
    obs = make_observer('fto_momentum', planar(), alpha=0.8)
    obs.reset(Q[0], V[0])
    for k in range(1, 30):
        est = obs.update(Q[k], V[k], TAU[k], H)
    est[:] = 1e9
    obs.tau_d_hat[:] = 1e9
    obs.state()['z2'][:] = 1e9
    assert np.all(np.abs(obs.tau_d_hat) < 1e3) and np.all(np.abs(obs.state()['z2']) < 1e3)
    before = obs.state()
    obs.set_gains(K1=300.0, alpha=0.9)
    assert all(np.array_equal(before[k], v) for k, v in obs.state().items())


@pytest.mark.parametrize('name, change', [
    ('gmo', {'K0': 300.0}),
    ('fto_momentum', {'K1': 400.0, 'K2': 4e4}),
])
def test_run_time_gain_change_is_bumpless(name, change):
    """Check that a run-time gain change does not make the estimate jump.

    After 0.5 s on the moving arm with a constant disturbance, set_gains changes the gains;
    the next estimate differs from that of an unchanged twin by less than 1e-3 N·m. For the
    GMO, whose eq. (6) scales by K0, p_hat is shifted to keep r (unshifted, r would triple).
    In the FTOs the estimate is a state, kept as it is; only the correction of the current
    error changes (which is not small where that error is not, e.g. the velocity forms'
    tracking lag, or when alpha changes the scale of ⌊e⌋^alpha).
    """
    Q, V, TAU, _ = planar_trajectory('const')
    changed, twin = make_observer(name, planar()), make_observer(name, planar())
    for obs in (changed, twin):
        obs.reset(Q[0], V[0])
        for k in range(1, 500):
            obs.update(Q[k], V[k], TAU[k], H)
    changed.set_gains(**change)
    after = changed.update(Q[500], V[500], TAU[500], H)
    assert np.max(np.abs(after - twin.update(Q[500], V[500], TAU[500], H))) < 1e-3


# --- accuracy on the exact rotor -------------------------------------------------------------


def test_gmo_matches_first_order_lag():
    """Check the GMO against its continuous first-order lag, eq. (9).

    K0 = 100 /s, h = 1 ms: the RMS error on tau_d = sin t equals |s / (s + K0)| / sqrt 2
    (0.00707 N·m) within 1 %, and the 2 % settling after a 20 N·m step equals ln(50) / K0
    (39 ms) within 10 %.
    """
    t, est, true = run_rotor('gmo', 'sin', 6.7, K0=100.0)
    rms = rms_one_period(t, est, true)
    theory = error_rms_theory([1.0, 0.0], [1.0, 100.0])
    print(f'FIGURE gmo K0=100 sin t: RMS {rms:.6g} N·m (theory {theory:.6g})')
    assert abs(rms / theory - 1.0) <= 0.01
    t, est, true = run_rotor('gmo', 'step', 0.3, K0=100.0)
    ts = settling_time(t, est, true)
    print(f'FIGURE gmo K0=100 step: 2% settling {ts * 1e3:.1f} ms (theory '
          f'{np.log(50) / 100 * 1e3:.1f})')
    assert abs(ts / (np.log(50.0) / 100.0) - 1.0) <= 0.1


@pytest.mark.parametrize('name', ['fto_momentum', 'fto_reduced'])
def test_fto_alpha1_matches_continuous_theory(name):
    """Check the two-state FTOs with alpha = 1 against continuous theory.

    K1 = 200, K2 = 10000 (Table 1), h = 1 ms: the RMS error on sin t equals
    |s (s + K1) / (s^2 + K1 s + K2)| / sqrt 2 = 0.01414 N·m within 1 %, and the 2 % settling
    after a 20 N·m step equals the double pole's (58.3 ms) within 10 %. On the rotor
    (constant M) the reduced form must match as well as the momentum form.
    """
    gains = dict(K1=200.0, K2=1e4, alpha=1.0)
    t, est, true = run_rotor(name, 'sin', 6.7, **gains)
    rms = rms_one_period(t, est, true)
    theory = error_rms_theory([1.0, 200.0, 0.0], [1.0, 200.0, 1e4])
    t, est_s, true_s = run_rotor(name, 'step', 0.3, **gains)
    ts, ts_theory = settling_time(t, est_s, true_s), settle_theory(2, 100.0)
    print(f'FIGURE {name} alpha=1 sin t: RMS {rms:.6g} N·m (theory {theory:.6g}, '
          f'{(rms / theory - 1) * 100:+.2f} %); step settling {ts * 1e3:.1f} ms '
          f'(theory {ts_theory * 1e3:.1f})')
    assert abs(rms / theory - 1.0) <= 0.01
    assert abs(ts / ts_theory - 1.0) <= 0.1


def test_full_order_alpha1_matches_continuous_theory():
    """Check the full-order FTO with alpha = 1 against continuous theory.

    K = (300, 3e4, 1e6), a triple pole at -100: the RMS error on sin t equals
    |(s^3 + K1 s^2 + K2 s) / (s^3 + K1 s^2 + K2 s + K3)| / sqrt 2 within 1 %, and the 2 %
    step settling the triple pole's (75 ms) within 10 %.
    """
    t, est, true = run_rotor('fto_full', 'sin', 6.7, alpha=1.0)
    rms = rms_one_period(t, est, true)
    theory = error_rms_theory([1.0, 300.0, 3e4, 0.0], [1.0, 300.0, 3e4, 1e6])
    t, est_s, true_s = run_rotor('fto_full', 'step', 0.3, alpha=1.0)
    ts, ts_theory = settling_time(t, est_s, true_s), settle_theory(3, 100.0)
    print(f'FIGURE fto_full alpha=1 sin t: RMS {rms:.6g} N·m (theory {theory:.6g}, '
          f'{(rms / theory - 1) * 100:+.2f} %); step settling {ts * 1e3:.1f} ms '
          f'(theory {ts_theory * 1e3:.1f})')
    assert abs(rms / theory - 1.0) <= 0.01
    assert abs(ts / ts_theory - 1.0) <= 0.1


def test_momentum_fto_finite_time_accuracy_without_chattering():
    """Check the momentum FTO with alpha = 0.7: accurate, fast and free of chattering.

    K1 = 200, K2 = 10000, h = 1 ms: RMS error on sin t <= 1.2e-4 N·m (measured 8.3e-5,
    2026-12-25; 1.5 x), 2 % settling after a 20 N·m step <= 15 ms (12.5 ms), second
    differences on sin t at the signal's own level (<= 1e-5; 1e-6) and the estimate within
    1e-6 N·m of the step 0.1 s after it.
    """
    gains = dict(K1=200.0, K2=1e4, alpha=0.7)
    t, est, true = run_rotor('fto_momentum', 'sin', 6.7, **gains)
    rms = rms_one_period(t, est, true)
    d2 = np.max(np.abs(np.diff(est[t >= 0.4], 2)))
    t, est_s, true_s = run_rotor('fto_momentum', 'step', 0.3, **gains)
    ts = settling_time(t, est_s, true_s)
    rest = np.max(np.abs(est_s - true_s)[t >= T_STEP + 0.1])
    print(f'FIGURE fto_momentum alpha=0.7 sin t: RMS {rms:.3g} N·m, max |second difference| '
          f'{d2:.2g}; step settling {ts * 1e3:.1f} ms, residual {rest:.2g} N·m')
    assert rms <= 1.2e-4, rms
    assert d2 <= 1e-5
    assert ts <= 0.015
    assert rest <= 1e-6


def test_trapezoid_chatters_where_default_theta_does_not():
    """Check the two failure modes that the default theta = 0.6 avoids.

    With the plain trapezoid (theta = 0.5) and alpha = 0.55 the parasitic root at -1 leaves
    a sample-to-sample alternation (> 0.1 N·m) after a 20 N·m step; the default theta
    settles it to < 1e-6 N·m. Backward Euler (theta = 1) adds the half-sample lag: the RMS
    error on sin t at alpha = 1 is > 2 % above the continuous theory.
    """
    rests = {}
    for theta in (0.5, 0.6):
        t, est, true = run_rotor('fto_momentum', 'step', 0.3, alpha=0.55, theta=theta)
        rests[theta] = np.max(np.abs(est - true)[t >= T_STEP + 0.1])
    assert rests[0.5] > 0.1 and rests[0.6] < 1e-6
    t, est, true = run_rotor('fto_momentum', 'sin', 6.7, theta=1.0)
    theory = error_rms_theory([1.0, 200.0, 0.0], [1.0, 200.0, 1e4])
    lagged = rms_one_period(t, est, true) / theory - 1.0
    print(f'FIGURE theta=0.5 alpha=0.55 step residual {rests[0.5]:.3g} N·m vs '
          f'{rests[0.6]:.2g} at theta=0.6; theta=1 alpha=1 RMS {lagged * 100:+.2f} % vs theory')
    assert lagged > 0.02


# --- the moving two-link arm -----------------------------------------------------------------


@pytest.mark.parametrize('name, gains, tol', [
    ('gmo', {}, 5e-4),
    ('fto_momentum', {'alpha': 1.0}, 5e-4),
    ('fto_momentum', {'alpha': 0.7}, 5e-4),
    ('fto_reduced', {'alpha': 0.7}, 0.015),
    ('fto_full', {'alpha': 0.8}, 0.006),
])
def test_constant_disturbance_on_moving_arm(name, gains, tol):
    """Check that each observer recovers a constant disturbance on the moving 2-link arm.

    Gravity, Coriolis and friction act; tau_d = [4, -2.5] N·m is recovered after 0.4 s
    within ``tol``. The momentum forms need no M^-1 and are exact up to discretization
    (measured ~1e-4 N·m); the reduced and full forms estimate M^-1 tau_d, which moves with q:
    their residual is that lag (alpha < 1 shrinks it; see the next test for alpha = 1).
    """
    est = run_planar(name, 'const', **gains)
    err = np.max(np.abs(est - planar_trajectory('const')[3])[400:])
    print(f'FIGURE planar2 const tau_d {name} {gains}: max error after 0.4 s {err:.2g} N·m')
    assert err <= tol


@pytest.mark.parametrize('name, c1, c2', [
    ('fto_reduced', 200.0 / 1e4, (1.0 / 1e4) * (1.0 - 200.0 ** 2 / 1e4)),
    ('fto_full', 3e4 / 1e6, 300.0 / 1e6 - (3e4 / 1e6) ** 2),
])
def test_velocity_forms_lag_is_the_continuous_one(name, c1, c2):
    """Check that the velocity forms' residual on the moving arm is the continuous lag.

    With alpha = 1 the reduced and full forms track w = M^-1 tau_d with the continuous error
    transfer E(s) ~ c1 s + c2 s^2, so tau_hat_d ~ tau_d - M (c1 w' + c2 w''). The estimate
    matches that prediction within 2e-3 N·m (the raw error is ~0.2 N·m); a half-sample
    discretization lag (backward Euler) would miss it by ~4e-3 N·m.
    """
    Q, _, _, D = planar_trajectory('const')
    model = planar()
    M = np.array([model.mass_matrix(q) for q in Q])
    w = np.linalg.solve(M, D[:, :, None])[:, :, 0]
    w1 = np.gradient(w, H, axis=0)
    w2 = np.gradient(w1, H, axis=0)
    predicted = D - np.einsum('kij,kj->ki', M, c1 * w1 + c2 * w2)
    est = run_planar(name, 'const', alpha=1.0)
    raw = np.max(np.abs(est - D)[400:-5])
    miss = np.max(np.abs(est - predicted)[400:-5])
    print(f'FIGURE planar2 {name} alpha=1: raw error {raw:.3g} N·m, vs continuous lag '
          f'prediction {miss:.2g} N·m')
    assert raw > 0.05
    assert miss <= 2e-3


def test_momentum_fto_alpha_below_one_beats_linear_on_sin():
    """Check that alpha < 1 is more accurate than alpha = 1 on a sinusoidal disturbance.

    On the moving 2-link arm with tau_d = 3 sin t per joint, the momentum FTO with
    alpha = 0.7 has an RMS error (after 0.3 s) over 20 times smaller than with alpha = 1
    (same K1 = 200, K2 = 10000).
    """
    true = planar_trajectory('sin')[3]
    rms = {}
    for alpha in (1.0, 0.7):
        err = (run_planar('fto_momentum', 'sin', alpha=alpha) - true)[300:]
        rms[alpha] = float(np.sqrt(np.mean(err ** 2)))
    print(f'FIGURE planar2 3 sin t momentum FTO RMS: alpha=1 {rms[1.0]:.3g}, '
          f'alpha=0.7 {rms[0.7]:.3g} N·m')
    assert rms[0.7] * 20.0 < rms[1.0]
