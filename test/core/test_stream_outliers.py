"""One state with a wrong stamp is one rejected sample; a latch survives every stream event.

The stream rules of ``core/estimation/stream.py`` (module docstring, "outlier stamps"): a state
whose stamp jumps (backwards, or more than ``max_gap`` ahead) is held back until the next state
shows whether the stream goes on from it (a genuine restart or gap) or from before it (the jump was
a corrupted stamp). A latched collision is released only by ``reset``. Each case runs
through the Python reference and the compiled kernel, state by state and as a batch.
"""

import numpy as np
import pytest

from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.estimation.stream import EstimationStream, run_stream
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation.observers import OBSERVERS

PATHS = ['python'] + (['compiled'] if kernel.available() else [])
MS = 1_000_000


def make(path: str) -> EstimationStream:
    model = RobotModel.from_name('almega16_3axis')
    if path == 'python':
        obs, det = OBSERVERS['fto_momentum'](model, alpha=0.7), CollisionDetector(3, 5.0, 20.0)
    else:
        obs = kernel.COMPILED['fto_momentum'](model, alpha=0.7)
        det = kernel.CompiledDetector(3, 5.0, 20.0)
    return EstimationStream(obs, det, 1000.0, 0.05)


def states(N: int = 600, push_from: int = 100):
    """An arm at rest at 1 kHz, pushed with 60 N·m on joint 2 from ``push_from`` to 150 (a
    latched collision), then free again."""
    model = RobotModel.from_name('almega16_3axis')
    q = np.array([0.1, 0.4, -0.3])
    G = model.gravity(q)
    tau = np.tile(G, (N, 1))
    tau[push_from:150, 1] -= 60.0
    return (np.arange(N, dtype=np.int64) * MS, np.tile(q, (N, 1)), np.zeros((N, 3)), tau)


def push_all(s: EstimationStream, stamps, q, v, tau) -> list:
    """Every outcome of a stream, decided ones (``earlier``) in their order."""
    outs = []
    for k in range(len(stamps)):
        out = s.push(int(stamps[k]), q[k], v[k], tau[k])
        if out.earlier is not None:
            outs.append(out.earlier)
        if not out.held:
            outs.append(out)
    return outs


@pytest.mark.parametrize('path', PATHS)
@pytest.mark.parametrize('ahead_s', [0.0671, 3.3, -0.5])
def test_one_bad_stamp_is_one_rejection_and_the_latch_holds(path, ahead_s):
    """A state stamped 67 ms or 3.3 s ahead, or 0.5 s back, among regular states: no reset,
    one rejection ('outlier stamp'), the latched collision held, the estimates of the other
    states those of the stream without it."""
    stamps, q, v, tau = states()
    bad = stamps.copy()
    bad[300] += int(ahead_s * 1e9)
    s = make(path)
    outs = push_all(s, bad, q, v, tau)
    assert len(outs) == len(stamps)
    assert [o.ns for o in outs] == list(bad)               # every state reported, in order
    rejected = [o for o in outs if o.rejected]
    assert len(rejected) == 1 and rejected[0].rejected == 'outlier stamp'
    assert rejected[0].ns == bad[300]
    assert not any(o.events for o in outs)                  # no reset logged
    assert (s.resets, s.gap_resets, s.restarts_detected, s.stamp_outliers) == (0, 0, 0, 1)
    assert s.detector.state.collision and s.detector.state.collision_joints == [1]
    # the states after it continue the stream as if it had not come (state 301 bridges
    # the missing period, as a lost message)
    clean = make(path)
    keep = np.ones(len(stamps), dtype=bool)
    keep[300] = False
    ref = run_stream(clean, stamps[keep], q[keep], v[keep], tau[keep])
    est = np.array([o.tau_hat for o in outs if o.used])
    np.testing.assert_allclose(est, ref.tau_hat, rtol=0, atol=1e-12)
    # replay of the same stream (batch) equals the node's path
    res = run_stream(make(path), bad, q, v, tau)
    assert res.rejected == {'outlier stamp': 1} and not res.used[300]
    np.testing.assert_allclose(res.tau_hat[res.used], est, rtol=0, atol=1e-12)
    assert res.collision[-1] and res.counters['stamp_outliers'] == 1


@pytest.mark.parametrize('path', PATHS)
def test_genuine_restart_and_gap_are_recognised_and_keep_the_latch(path):
    """A stream that really goes on from the jumped stamp: a restart (stamps back 1 s) and a
    long gap (0.3 s) re-initialise the observer one state late; the latch stays through both
    and only reset releases it."""
    stamps, q, v, tau = states()
    st = stamps.copy()
    st[250:] -= 1_000_000_000              # the driver restarted: stamps from -0.75 s
    st[400:] += 300 * MS                   # a gap of 0.3 s > max_gap
    s = make(path)
    outs = push_all(s, st, q, v, tau)
    assert s.restarts_detected == 1 and s.gap_resets == 1 and s.stamp_outliers == 0
    events = [(o.ns, o.events) for o in outs if o.events]
    assert [ns for ns, _ in events] == [st[250], st[400]]
    assert 'collision latch kept' in events[0][1][0] and 'max_gap' in events[1][1][0]
    assert all(o.used for o in outs)
    assert s.detector.state.collision                       # latched since the push
    s.reset()
    assert not s.detector.state.collision
    res = run_stream(make(path), st, q, v, tau)
    assert res.used.all() and res.collision[-1] and res.rejected == {}
    np.testing.assert_allclose(res.tau_hat, [o.tau_hat for o in outs], rtol=0, atol=1e-12)


def test_a_held_state_at_the_end_is_decided_by_flush():
    """The last state of a recording, if it jumps, is taken as genuine (nothing follows)."""
    stamps, q, v, tau = states(N=50)
    st = stamps.copy()
    st[-1] += 200 * MS
    s = make('python')
    for k in range(50):
        out = s.push(int(st[k]), q[k], v[k], tau[k])
    assert out.held
    last = s.flush()
    assert last.used and last.initialised and s.gap_resets == 1 and s.flush() is None
    res = run_stream(make('python'), st, q, v, tau)
    assert res.used.all() and res.counters['gap_resets'] == 1
