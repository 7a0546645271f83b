"""The compiled kernel takes every input layout a numpy user passes, as the Python reference does.

Rows of a Fortran-ordered table, columns picked from a wider log (``identify``'s case),
every-other-element views, reversed views, read-only arrays, integer arrays and lists: each
layout goes through the Python classes and through the compiled ones, on every public call
(``update``, ``reset``, the fused observer + detector step of the stream, the batch of a
recording, the detector alone, run-time gains and thresholds), and both give the same
estimates and the same public state after every call. Bound as ``test_kernel.py``: the two
paths agree to roundoff, RTOL of the largest estimate.
"""

import numpy as np
import pytest

from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.estimation.observers import make_observer, OBSERVERS
from almega_fto_ros.core.estimation.stream import run_stream
from almega_fto_ros.errors import MessageError, ParameterError
from test_kernel import arm, friction, needs_kernel, push_all, recording, RTOL, stream


def _readonly(x: np.ndarray) -> np.ndarray:
    x = x.copy()
    x.setflags(write=False)
    return x


def _picked(x: np.ndarray) -> np.ndarray:
    """The columns of a wider table picked by index (rows strided, as ``identify`` reads)."""
    wide = np.concatenate([x, np.zeros_like(x)], axis=1)
    return wide[:, list(range(x.shape[1]))]


#: Layouts of an (N, n) float table, each giving the same values (int: see ``as_layout``).
LAYOUTS = {
    'C': lambda x: x,
    'fortran': np.asfortranarray,
    'picked columns': _picked,
    'every other': lambda x: np.repeat(x, 2, axis=1)[:, ::2],
    'reversed': lambda x: np.ascontiguousarray(x[:, ::-1])[:, ::-1],
    'read-only': _readonly,
    'int': lambda x: np.rint(x).astype(np.int64),
    'list': lambda x: x.tolist(),
}


def as_layout(name: str, x: np.ndarray):
    """``x`` in layout ``name``; the int layout rounds (both paths get the same integers)."""
    out = LAYOUTS[name](x)
    if name not in ('int', 'list'):
        assert np.array_equal(out, x)
        if x.shape[0] > 1 and name != 'C':      # the rows are views the kernel cannot map
            assert not (out[0].flags.c_contiguous and out.flags.writeable)
    return out


def assert_same_observer(cc, py, scale: float) -> None:
    """The public state of a compiled and a Python observer agree."""
    assert cc.initialized == py.initialized
    np.testing.assert_allclose(cc.tau_d_hat, py.tau_d_hat, rtol=0, atol=RTOL * scale)
    a, b = py.state(), cc.state()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_allclose(b[key], a[key], rtol=RTOL, atol=RTOL * scale)
    for key, value in py.gains.items():
        np.testing.assert_array_equal(cc.gains[key], value)


@pytest.fixture(scope='module')
def data():
    model = arm('almega16_3axis')
    model.friction = friction('coulomb_viscous', model.n)
    stamps, q, v, tau = recording(model)
    return model, stamps, q, v, tau


@needs_kernel
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
@pytest.mark.parametrize('name, change', [('gmo', {'K0': 40.0}),
                                          ('fto_momentum', {'alpha': 0.8, 'K2': 5e3})])
def test_observer_calls_take_every_layout(data, layout, name, change):
    """update (first call initialising, and after reset with tau_d0), run-time gains given in
    the layout: every returned estimate and the public state after each call agree."""
    model, stamps, q, v, tau = data
    n = model.n
    Q, V, T = (as_layout(layout, x) for x in (q, v, tau))
    scale = max(float(np.abs(tau).max()), 1.0)
    for start in ('first update', 'reset'):
        py = OBSERVERS[name](model.copy())
        cc = make_observer(name, model.copy())
        assert isinstance(cc, kernel.COMPILED[name])
        if start == 'reset':
            tau_d0 = as_layout(layout, np.arange(1.0, n + 1)[None, :] * 2.0)[0]
            for o in (py, cc):
                o.reset(Q[0], V[0], tau_d0=tau_d0)
            assert_same_observer(cc, py, scale)
        for k in range(1, 300):
            if k == 150:
                gains = {key: as_layout(layout, np.full((1, n), val))[0]
                         for key, val in change.items()}
                py.set_gains(**gains)
                cc.set_gains(**gains)
                assert_same_observer(cc, py, scale)
            a = py.update(Q[k], V[k], T[k], 1e-3)
            b = cc.update(Q[k], V[k], T[k], 1e-3)
            assert b is not None
            np.testing.assert_allclose(b, a, rtol=0, atol=RTOL * scale)
            assert_same_observer(cc, py, scale)
        assert np.abs(py.tau_d_hat).max() > 1e-3       # an estimate, not its reset value


@needs_kernel
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_stream_and_batch_take_every_layout(data, layout):
    """The stream state by state (the fused observer + detector call of ``fto_observer``) and
    the batch of a recording (``replay``), the inputs in the layout: the compiled path gives
    the Python one's estimates, flags, counters and observer state."""
    model, stamps, q, v, tau = data
    n = model.n
    Q, V, T = (as_layout(layout, x) for x in (q, v, tau))
    S = stamps.tolist() if layout == 'list' else stamps
    for name in ('gmo', 'fto_momentum'):
        ref = stream(OBSERVERS[name](model.copy()), n, False)
        res_py = run_stream(ref, S, Q, V, T)
        scale = np.nanmax(np.abs(res_py.tau_hat))
        assert scale > 10.0 and res_py.collision.any()
        comp = stream(make_observer(name, model.copy()), n, True)
        res_c = run_stream(comp, S, Q, V, T)
        np.testing.assert_array_equal(res_c.used, res_py.used)
        np.testing.assert_allclose(res_c.tau_hat, res_py.tau_hat, rtol=0, atol=RTOL * scale)
        np.testing.assert_array_equal(res_c.contact, res_py.contact)
        np.testing.assert_array_equal(res_c.collision, res_py.collision)
        assert res_c.counters == res_py.counters and res_c.rejected == res_py.rejected
        assert_same_observer(comp.observer, ref.observer, scale)
        assert comp.detector.state == ref.detector.state
        # state by state: the compiled stream fuses observer and detector in one call
        by_state = stream(make_observer(name, model.copy()), n, True)
        assert by_state.fused
        est, flags = push_all(by_state, S, Q, V, T)
        np.testing.assert_allclose(est, res_py.tau_hat, rtol=0, atol=RTOL * scale)
        used = res_py.used                    # push_all keeps the flags of used states
        np.testing.assert_array_equal(flags[used], np.c_[res_py.contact, res_py.collision][used])
        assert by_state.counters() == res_py.counters
        assert_same_observer(by_state.observer, ref.observer, scale)
        assert by_state.detector.state == ref.detector.state
    terms = kernel.recording_terms(model, Q, V)
    same = kernel.recording_terms(model, np.array(Q, float), np.array(V, float))
    for a, b in zip(terms, same):
        np.testing.assert_array_equal(a, b)


@needs_kernel
@pytest.mark.parametrize('layout', sorted(LAYOUTS))
def test_detector_takes_every_layout(layout):
    """The detector alone: samples and run-time thresholds in the layout, times as floats,
    numpy floats and ints; the same state after every call, the same errors."""
    rng = np.random.default_rng(5)
    x = rng.standard_normal((2000, 4)) * (1.0 + 4.0 * np.sin(np.arange(2000) / 100.0)[:, None]
                                          ** 2)
    X = as_layout(layout, x)
    contact = as_layout(layout, np.array([[2.0, 3.0, 4.0, 5.0]]))[0]
    py = CollisionDetector(4, contact, 6.0, 0.7, 0.003)
    cc = kernel.CompiledDetector(4, contact, 6.0, 0.7, 0.003)
    for k in range(2000):
        t = (float(k), np.float64(k), k)[k % 3] if k >= 1000 else k * 1e-3
        if k == 1000:
            for d in (py, cc):
                d.reset()
        if k == 1500:
            for d in (py, cc):
                d.set_thresholds(contact=as_layout(layout, np.full((1, 4), 1.0))[0])
        assert py.update(t, X[k]) == cc.update(t, X[k]) == cc.state
    assert py.state.collision
    for d in (py, cc):
        with pytest.raises(MessageError, match='shape'):
            d.update(3000.0, X[:2])
        with pytest.raises(MessageError, match='not numeric'):
            d.update(3000.0, ['a', 'b', 'c', 'd'])


@needs_kernel
@pytest.mark.parametrize('name', ['gmo', 'fto_momentum'])
def test_unusable_inputs_are_refused_by_name(data, name):
    """What cannot be converted is refused with the Python class's error, naming the
    argument; the observer is left as it was."""
    model, stamps, q, v, tau = data
    n = model.n
    cc = make_observer(name, model.copy())
    py = OBSERVERS[name](model.copy())
    for o in (cc, py):
        o.reset(q[0], v[0])
        o.update(q[1], v[1], tau[1], 1e-3)
    bad = [('q', (q[2][None, :], v[2], tau[2], 1e-3)),
           ('q', (np.asfortranarray(np.tile(q[2], (2, 1)).T), v[2], tau[2], 1e-3)),
           ('v', (q[2], v[2][::-1][:2], tau[2], 1e-3)),
           ('v', (q[2], ['x'] * n, tau[2], 1e-3)),
           ('tau', (q[2], v[2], np.full(n, np.nan)[::1], 1e-3)),
           ('tau', (q[2], v[2], (np.repeat(tau[2], 2) * np.inf)[::2], 1e-3)),
           ('dt', (q[2], v[2], tau[2], None)),
           ('dt', (q[2], v[2], tau[2], np.float64(0.0)))]
    for arg, call in bad:
        for o in (cc, py):
            with pytest.raises(ParameterError, match=f"'{arg}'"):
                o.update(*call)
    assert_same_observer(cc, py, 1.0)
    with pytest.raises(ParameterError, match="'tau_d0'"):
        cc.reset(q[0], v[0], tau_d0=np.zeros((n, 2))[:, 0][:2])


@needs_kernel
def test_recordings_of_the_wrong_shape_are_refused_by_name(data):
    """The batch of a recording, on both paths: a table of the wrong shape or not numeric is
    refused naming the argument; nothing is run."""
    model, stamps, q, v, tau = data
    n = model.n
    bad = [('q', (stamps, q[:, :2], v, tau)), ('v', (stamps, q, v[:-1], tau)),
           ('effort', (stamps, q, v, tau.ravel())), ('stamp_ns', (stamps[:, None], q, v, tau)),
           ('effort', (stamps, q, v, [['a'] * n] * len(q)))]
    for compiled in (False, True):
        observer = (make_observer('gmo', model.copy()) if compiled
                    else OBSERVERS['gmo'](model.copy()))
        s = stream(observer, n, compiled)
        assert s.fused == compiled
        for arg, call in bad:
            with pytest.raises(ParameterError, match=f"'{arg}'"):
                run_stream(s, *call)
        assert s.updates == 0 and not s.observer.initialized
