"""The compiled kernel against the Python reference: same estimates, flags and counters.

Every observer the kernel implements (GMO, momentum FTO at alpha = 1, 0.7 and per joint), with
each friction model, on the 3- and 6-axis Almega, a UR5 and a Panda, over streams with gaps,
long gaps, restarts, an outlier stamp and jittered stamps, through the Python classes and
through the compiled ones: state by state (``EstimationStream.push``, the node's path) and in
one batch (``run_stream``, replay's path).

Bound: the C++ keeps the Python's order of operations except in the matrix-vector products
(numpy's BLAS sums in another order) and in numpy's vectorized tanh and power, so single
updates differ by a few units of roundoff (measured <= 5e-14 relative); over a stream the
observer carries these differences, measured <= 2e-13 of the largest estimate. The test allows
1e-11 of it: far below any physical effect, far above roundoff.
"""

import os

import numpy as np
import pytest

from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.estimation.stream import EstimationStream, run_stream
from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation.observers import make_observer, OBSERVERS
from almega_fto_ros.core.scenario import resolve_package_uri
from almega_fto_ros.errors import MessageError, ParameterError

UR5 = 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'
PANDA = 'package://example-robot-data/robots/panda_description/urdf/panda.urdf'
RTOL = 1e-11

#: Set by ``scripts/test.sh --ci``: a kernel that is not built fails the kernel's tests.
REQUIRE = 'ALMEGA_FTO_REQUIRE_KERNEL'
needs_kernel = pytest.mark.skipif(not kernel.available() and not os.environ.get(REQUIRE),
                                  reason=kernel.describe())


def arm(name: str) -> RobotModel:
    if name == 'ur5':
        return RobotModel.from_urdf_file(resolve_package_uri(UR5), None)
    if name == 'panda':
        return RobotModel.from_urdf_file(resolve_package_uri(PANDA), [],
                                         base_frame='panda_link0', tool_frame='panda_hand')
    return RobotModel.from_name(name)


def friction(model: str, n: int) -> Friction:
    return Friction.from_params(n, coulomb=3.0, viscous=1.5, model=model, static=5.0,
                                stribeck_velocity=0.05, phi1=4.0, phi2=30.0, phi3=0.01,
                                offset=0.2, epsilon=0.01)


def recording(model: RobotModel, N: int = 1200, seed: int = 0):
    """A 1 kHz stream with jitter, a bridged gap, a long gap, a restart, an outlier stamp,
    a repeated stamp, velocity reversals and a 40 N·m contact from state 700 to 800.

    The effort is the model's inverse dynamics minus the contact, plus noise, written as a
    raw effort for ``effort_scale`` 1.1 and ``effort_offset`` 0.5 (see :func:`stream`)."""
    rng = np.random.default_rng(seed)
    n = model.n
    k = np.arange(N)
    w = 1.0 + 0.5 * np.arange(n)
    t = k * 1e-3
    q = 0.4 * np.sin(w * t[:, None])
    v = 0.4 * w * np.cos(w * t[:, None])
    a = -0.4 * w * w * np.sin(w * t[:, None])
    contact = 40.0 * ((k > 700) & (k < 800))[:, None]
    torque = (np.array([model.inverse_dynamics(q[i], v[i], a[i]) for i in range(N)])
              - contact + 0.3 * rng.standard_normal((N, n)))
    tau = (torque - 0.5) / 1.1
    stamps = k * 1_000_000 + rng.integers(-100_000, 100_000, N)    # +-10 % jitter
    stamps[300:] += 2_000_000          # a bridged gap of 3 periods
    stamps[500:] += 80_000_000         # a gap longer than max_gap = 50 ms
    stamps[600] += 3_300_000_000       # an outlier stamp 3.3 s ahead
    stamps[650] = stamps[649]          # a repeated stamp
    stamps[900:] -= 400_000_000        # a restart (the stamps go back 0.4 s)
    return stamps.astype(np.int64), q, v, tau


def stream(observer, n: int, compiled: bool, rate_hz=1000.0) -> EstimationStream:
    det = (kernel.CompiledDetector if compiled else CollisionDetector)(n, 15.0, 30.0, 0.8, 0.002)
    return EstimationStream(observer, det, rate_hz, 0.05, effort_scale=1.1, effort_offset=0.5)


CONFIGS = [('gmo', {'K0': 120.0}), ('fto_momentum', {}), ('fto_momentum', {'alpha': 0.7}),
           ('fto_momentum', {'alpha': 'per joint', 'theta': 0.8})]


def gains_for(gains: dict, n: int) -> dict:
    if gains.get('alpha') == 'per joint':
        return {**gains, 'alpha': list(np.linspace(0.55, 1.0, n))}
    return gains


def push_all(s: EstimationStream, stamps, q, v, tau):
    """The node's path: state by state, held states decided by the next one."""
    N, n = len(q), len(q[0])
    est = np.full((N, n), np.nan)
    flags = np.zeros((N, 2), dtype=bool)
    held = None
    for k in range(N):
        out = s.push(int(stamps[k]), q[k], v[k], tau[k])
        for j, o in ((held, out.earlier), (k, out)):
            if o is None or o.held:
                continue
            if o.used:
                est[j] = o.tau_hat
                flags[j] = o.detector.contact, o.detector.collision
        held = k if out.held else held if out.earlier is None else None
    return est, flags


@needs_kernel
@pytest.mark.parametrize('arm_name', ['almega16_3axis', 'almega16', 'ur5', 'panda'])
@pytest.mark.parametrize('friction_model', ['coulomb_viscous', 'stribeck', 'sigmoid'])
def test_compiled_equals_python(arm_name, friction_model):
    """Both paths give the same estimates (to RTOL of the largest), flags and counters, state
    by state and in one batch, for every configuration of the kernel's observers."""
    model = arm(arm_name)
    n = model.n
    model.friction = friction(friction_model, n)
    stamps, q, v, tau = recording(model)
    for name, gains in CONFIGS:
        gains = gains_for(gains, n)
        ref = stream(OBSERVERS[name](model.copy(), **gains), n, False)
        assert type(ref.observer) is OBSERVERS[name] and not ref.fused
        res_py = run_stream(ref, stamps, q, v, tau)
        comp = stream(make_observer(name, model.copy(), **gains), n, True)
        assert isinstance(comp.observer, kernel.COMPILED[name]) and comp.fused
        res_c = run_stream(comp, stamps, q, v, tau)
        scale = np.nanmax(np.abs(res_py.tau_hat))
        assert scale > 10.0                      # the contact is seen
        np.testing.assert_array_equal(res_py.used, res_c.used)
        np.testing.assert_allclose(res_c.tau_hat, res_py.tau_hat, rtol=0, atol=RTOL * scale)
        np.testing.assert_array_equal(res_py.contact, res_c.contact)
        np.testing.assert_array_equal(res_py.collision, res_c.collision)
        assert res_py.collision.any() and not res_py.collision[:700].any()
        assert res_py.counters == res_c.counters
        assert res_py.counters['stamp_outliers'] == 1 and res_py.counters['gap_resets'] == 1
        assert res_py.counters['restarts_detected'] == 1
        assert res_py.rejected == res_c.rejected == {'outlier stamp': 1, 'repeated stamp': 1}
        # the node's path, state by state (the compiled one fuses observer and detector)
        est, flags = push_all(stream(make_observer(name, model.copy(), **gains), n, True),
                              stamps, q, v, tau)
        np.testing.assert_allclose(est, res_py.tau_hat, rtol=0, atol=RTOL * scale)
        np.testing.assert_array_equal(flags[:, 1], res_py.collision)
        # the observers' own state
        a, b = ref.observer.state(), comp.observer.state()
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_allclose(b[key], a[key], rtol=RTOL, atol=RTOL * scale)


@needs_kernel
def test_compiled_observer_api_matches_python():
    """reset with tau_d0, run-time gain changes (the GMO's bumpless K0), a changed model
    (new inertias, gravity) and the errors are those of the Python classes."""
    model = RobotModel.from_name('almega16')
    n = model.n
    model.friction = friction('coulomb_viscous', n)
    stamps, q, v, tau = recording(model)
    for name, change in (('gmo', {'K0': 40.0}), ('fto_momentum', {'alpha': 0.8, 'K2': 5e3})):
        py = OBSERVERS[name](model.copy())
        cc = make_observer(name, model.copy())
        assert isinstance(cc, OBSERVERS[name])          # a subclass: isinstance holds
        for o in (py, cc):
            o.reset(q[0], v[0], tau_d0=np.arange(n))
        np.testing.assert_array_equal(cc.tau_d_hat, py.tau_d_hat)
        for k in range(1, 400):
            if k == 200:
                py.set_gains(**change)
                cc.set_gains(**change)
            a = py.update(q[k], v[k], tau[k], 1e-3)
            b = cc.update(list(q[k]), v[k], tau[k].tolist(), np.float64(1e-3))
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-11)
        with pytest.raises(ParameterError, match="'q'"):
            cc.update(q[0][:2], v[0], tau[0], 1e-3)
        with pytest.raises(ParameterError, match="'v'"):
            cc.update(q[0], np.full(n, np.nan), tau[0], 1e-3)
        with pytest.raises(ParameterError, match="'dt'"):
            cc.update(q[0], v[0], tau[0], -1e-3)
        with pytest.raises(ParameterError, match='K0|alpha'):
            cc.set_gains(**{k: -1.0 for k in change if k in ('K0', 'alpha')})
    # the kernel sees the model as it is when the observer (re)starts: heavier links, gravity
    heavy = model.copy()
    heavy.pin_model = model.pin_model.copy()
    heavy.pin_data = heavy.pin_model.createData()
    for j in range(1, n + 1):
        heavy.pin_model.inertias[j].mass *= 1.5
    heavy.set_gravity([0.0, 9.81, 0.0])
    py, cc = OBSERVERS['gmo'](heavy), make_observer('gmo', heavy)
    for o in (py, cc):
        o.reset(q[0], v[0])
    for k in range(1, 50):
        np.testing.assert_allclose(cc.update(q[k], v[k], tau[k], 1e-3),
                                   py.update(q[k], v[k], tau[k], 1e-3), rtol=1e-12, atol=1e-11)


@needs_kernel
def test_compiled_detector_matches_python():
    """The compiled detector: levels, hysteresis, min duration, latch, new streams, run-time
    thresholds and errors as the Python one, sample by sample."""
    rng = np.random.default_rng(3)
    py = CollisionDetector(4, [2.0, 3.0, 4.0, 5.0], 6.0, 0.7, 0.003)
    cc = kernel.CompiledDetector(4, [2.0, 3.0, 4.0, 5.0], 6.0, 0.7, 0.003)
    t = 0.0
    for k in range(3000):
        t += 1e-3
        if k == 1500:
            for d in (py, cc):
                d.new_stream()
            t = 0.2
        if k == 2000:
            for d in (py, cc):
                d.set_thresholds(contact=1.0, hysteresis_ratio=0.9)
        if k == 2500:
            for d in (py, cc):
                d.reset()
        x = rng.standard_normal(4) * (1.0 + 4.0 * np.sin(k / 100.0) ** 2)
        assert py.update(t, x) == cc.update(t, x)
    assert py.state.collision_joints and py.state.first_detection_time is not None
    for d in (py, cc):
        with pytest.raises(MessageError, match='earlier than the previous'):
            d.update(t - 1.0, np.zeros(4))
        with pytest.raises(MessageError, match='non-finite tau_hat'):
            d.update(t, np.array([0.0, np.inf, 0.0, 0.0]))
        with pytest.raises(MessageError, match='shape'):
            d.update(t, np.zeros(3))


def test_python_path_is_selectable_and_said(monkeypatch):
    """``ALMEGA_FTO_KERNEL=python`` runs the reference classes; :func:`describe` says which
    path runs; the reduced and full FTO are Python on either path."""
    model = RobotModel.from_name('almega16_3axis')
    monkeypatch.setenv(kernel.ENV, 'python')
    assert not kernel.available() and kernel.describe().startswith('Python reference')
    assert type(make_observer('fto_momentum', model)) is OBSERVERS['fto_momentum']
    assert kernel.detector_class() is CollisionDetector
    monkeypatch.delenv(kernel.ENV)
    for name in ('fto_reduced', 'fto_full'):
        assert type(make_observer(name, model)) is OBSERVERS[name]
    if kernel.available():
        assert kernel.describe().startswith('compiled kernel')


def test_the_kernel_is_built():
    """The set-up (pip install, colcon build) builds the kernel here: a silent fall-back to
    Python would hide a broken build. Required where ``ALMEGA_FTO_REQUIRE_KERNEL`` is set
    (``scripts/test.sh --ci``); elsewhere also, unless the Python path is chosen
    (ALMEGA_FTO_KERNEL=python)."""
    if os.environ.get(REQUIRE):
        assert kernel.built(), kernel.describe()
        return
    if os.environ.get(kernel.ENV, '').lower() == 'python':
        pytest.skip(f'{kernel.ENV}=python: the Python reference is selected')
    assert kernel.built(), kernel.describe()
