"""Tests of the two-level collision detector: levels, duration, hysteresis, latch, isolation."""

import numpy as np
import pytest

from almega_fto_ros.core.estimation.collision import CollisionDetector, CollisionState
from almega_fto_ros.errors import MessageError, ParameterError

DT = 0.001


def run(detector: CollisionDetector, t: np.ndarray, tau: np.ndarray) -> list:
    """Feed samples (t[k], tau[k]) and return the list of states."""
    return [detector.update(tk, xk) for tk, xk in zip(t, tau)]


def rising_edges(values) -> int:
    """Count False -> True transitions (a True first value counts)."""
    v = np.asarray(values, dtype=bool)
    return int(np.count_nonzero(v & ~np.concatenate(([False], v[:-1]))))


def test_quiet_below_thresholds_with_noise_and_short_spikes():
    """Noise below the thresholds never raises a flag.

    Bounded noise below the contact level, plus 2-sample spikes above the collision level
    that last less than min_duration, over 10 s at 1 kHz.
    """
    rng = np.random.default_rng(1)
    n, N = 3, 10000
    det = CollisionDetector.from_params(n, contact=[5.0, 4.0, 3.0], collision=20.0,
                                        min_duration=0.002)
    t = np.arange(N) * DT
    tau = rng.uniform(-0.95, 0.95, size=(N, n)) * det.contact_threshold
    spikes = rng.choice(np.arange(10, N - 10, 7), size=200, replace=False)
    tau[spikes] = 1.5 * det.collision_threshold        # 2 samples span 1 ms < 2 ms
    tau[spikes + 1] = -1.5 * det.collision_threshold
    states = run(det, t, tau)
    assert not any(s.contact or s.collision for s in states)
    assert det.state.first_detection_time is None
    assert det.state.isolated_link is None


def test_enters_after_min_duration_and_not_before():
    """A level is entered after min_duration, not before.

    A step above the contact level at t = 0.1 s is reported at t = 0.1 + min_duration, not one
    sample earlier: the span between sample times is what counts.
    """
    det = CollisionDetector.from_params(2, contact=5.0, collision=20.0, min_duration=0.005)
    t = np.arange(300) * DT
    tau = np.zeros((t.size, 2))
    tau[t >= 0.1 - 1e-12, 1] = 6.0
    states = run(det, t, tau)
    flags = np.array([s.contact for s in states])
    # exactly the samples from 0.105 s on: none before (also none during the 5 ms above the
    # level), every one after
    np.testing.assert_array_equal(flags, t >= 0.105 - 1e-12)
    assert flags.sum() == t.size - 105
    assert det.state.first_detection_time == pytest.approx(0.105, abs=1e-12)
    assert det.state.contact_joints == [1] and not det.state.collision


def test_min_duration_zero_enters_on_first_sample():
    """With min_duration = 0 a single sample above the threshold enters the level."""
    det = CollisionDetector.from_params(1, contact=1.0, collision=2.0, min_duration=0.0)
    assert not det.update(0.0, [0.5]).contact
    assert det.update(0.001, [1.01]).contact


def test_hysteresis_prevents_toggling():
    """Hysteresis prevents toggling near the threshold.

    A signal oscillating between 0.85 and 1.05 x threshold enters once and stays (ratio 0.8),
    while the same signal without hysteresis (ratio 1) toggles every period.
    """
    thr = 10.0
    t = np.arange(0, 2.0, DT)
    sig = thr * (0.95 + 0.10 * np.sin(2 * np.pi * 5.0 * t))       # 0.85 .. 1.05 x thr
    tau = sig[:, None]
    with_h = CollisionDetector.from_params(1, contact=thr, collision=100.0,
                                           hysteresis_ratio=0.8, min_duration=0.002)
    flags = np.array([s.contact for s in run(with_h, t, tau)])
    assert rising_edges(flags) == 1
    first = int(np.argmax(flags))
    assert flags[first:].all()
    no_h = CollisionDetector.from_params(1, contact=thr, collision=100.0,
                                         hysteresis_ratio=1.0, min_duration=0.002)
    flags_no_h = np.array([s.contact for s in run(no_h, t, tau)])
    assert rising_edges(flags_no_h) == 10                          # 5 Hz for 2 s


def test_level_left_below_ratio_times_threshold():
    """The contact level is left at the first sample below ratio x threshold, not before."""
    det = CollisionDetector.from_params(1, contact=10.0, collision=50.0, hysteresis_ratio=0.8,
                                        min_duration=0.0)
    assert det.update(0.000, [11.0]).contact
    assert det.update(0.001, [8.01]).contact
    assert det.update(0.002, [8.0]).contact          # not strictly below 8.0
    assert not det.update(0.003, [7.99]).contact


def test_collision_latches_until_reset():
    """The collision level latches until reset().

    A 10 ms pulse above the collision level sets a latch that stays after the pulse (while
    contact clears); only reset() clears it, and a later pulse latches again.
    """
    det = CollisionDetector.from_params(2, contact=5.0, collision=20.0, min_duration=0.002)
    t = np.arange(0, 0.5, DT)
    tau = np.zeros((t.size, 2))
    pulse = (t >= 0.1 - 1e-12) & (t < 0.11 - 1e-12)
    tau[pulse, 0] = -30.0
    states = run(det, t, tau)
    coll = np.array([s.collision for s in states])
    cont = np.array([s.contact for s in states])
    k = int(np.argmax(coll))
    assert t[k] == pytest.approx(0.102, abs=1e-12)
    assert coll[k:].all() and not coll[:k].any()
    assert not cont[-1]
    assert det.state.collision_joints == [0] and det.state.isolated_link == 0
    assert det.state.collision_time == pytest.approx(0.102, abs=1e-12)
    det.reset()
    assert det.state == CollisionState()
    s = det.update(0.0, [0.0, 0.0])
    assert not s.collision and s.first_detection_time is None
    for tk in (0.010, 0.011, 0.012):
        s = det.update(tk, [0.0, 25.0])
    assert s.collision and s.collision_joints == [1] and s.collision_time == pytest.approx(0.012)


def test_isolation_reports_joints_and_most_distal_link():
    """Isolation lists the joints and the most distal link.

    Joints above threshold are listed; isolated_link is the highest of them (a contact on link
    k excites residuals 0..k), the collision joints taking precedence when latched.
    """
    det = CollisionDetector.from_params(6, contact=2.0, collision=10.0, min_duration=0.0)
    s = det.update(0.0, [6.0, -3.0, 2.5, 1.0, 0.1, 0.0])
    assert s.contact_joints == [0, 1, 2] and s.isolated_link == 2 and not s.collision
    s = det.update(0.001, [0.0, 3.0, 0.0, -4.0, 0.0, 0.0])   # a force through joint 3's axis
    assert s.contact_joints == [1, 3] and s.isolated_link == 3
    s = det.update(0.002, [12.0, 11.0, 3.0, 3.0, 3.0, 0.0])
    assert s.collision_joints == [0, 1] and s.contact_joints == [0, 1, 2, 3, 4]
    assert s.isolated_link == 1


def test_isolation_on_planar_arm_tool_force():
    """A tool force on the planar arm isolates the forearm.

    It excites both residuals, so link 1 (the forearm, joint index 1) is isolated.
    """
    from pathlib import Path

    from almega_fto_ros.core.dynamics.model import RobotModel
    model = RobotModel.from_urdf_file(
        Path(__file__).resolve().parents[1] / 'data' / 'planar2.urdf', ['shoulder', 'elbow'])
    tau = model.tool_jacobian(np.array([0.3, -0.8]))[:3].T @ np.array([0.0, 0.0, -30.0])
    det = CollisionDetector.from_params(2, contact=2.0, collision=5.0, min_duration=0.0)
    s = det.update(0.0, tau)
    assert s.collision_joints == [0, 1] and s.isolated_link == 1


def test_non_uniform_time_steps_use_time_not_counts():
    """Non-uniform samples: duration is measured in time, not counts.

    Many closely spaced samples spanning less than min_duration do not enter the level; few
    widely spaced samples spanning more do; with random steps the level is entered exactly at
    the first sample min_duration after the run began.
    """
    det = CollisionDetector.from_params(1, contact=1.0, collision=5.0, min_duration=0.002)
    for k in range(20):                                   # 20 samples over 1.9 ms
        assert not det.update(k * 1e-4, [2.0]).contact
    det.reset()
    assert not det.update(0.0, [2.0]).contact
    assert det.update(0.003, [2.0]).contact              # 2 samples, 3 ms apart

    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(1e-4, 3e-3, size=2000))
    t_on = t[400]
    tau = np.where(t >= t_on, 2.0, 0.5)[:, None]
    det.reset()
    flags = np.array([s.contact for s in run(det, t, tau)])
    expected = int(np.flatnonzero(t - t_on >= 0.002 - 1e-12)[0])
    assert int(np.argmax(flags)) == expected
    assert flags[expected:].all()


def test_non_finite_or_malformed_input_raises_and_keeps_state():
    """Malformed input raises MessageError and keeps the state.

    NaN/Inf torque, a wrong length, a NaN or decreasing time leave the state, timers included,
    as if the sample had never arrived.
    """
    det = CollisionDetector.from_params(2, contact=1.0, collision=5.0, min_duration=0.002)
    det.update(0.000, [2.0, 0.0])
    det.update(0.001, [2.0, 0.0])
    before = det.state
    for t, tau in ((0.0015, [np.nan, 0.0]), (0.0015, [0.0, np.inf]), (0.0015, [1.0]),
                   (np.nan, [0.0, 0.0]), (0.0005, [0.0, 0.0]), (0.0015, 'ab')):
        with pytest.raises(MessageError):
            det.update(t, tau)
        assert det.state == before
    assert det.update(0.002, [2.0, 0.0]).contact         # the run begun at t = 0 continues


@pytest.mark.parametrize('kwargs', [
    dict(contact=0.0, collision=1.0),
    dict(contact=-1.0, collision=1.0),
    dict(contact=[1.0, 1.0], collision=2.0),
    dict(contact=2.0, collision=1.0),
    dict(contact=1.0, collision=[2.0, 0.5, 2.0]),
    dict(contact=np.nan, collision=1.0),
    dict(contact=1.0, collision=2.0, hysteresis_ratio=0.0),
    dict(contact=1.0, collision=2.0, hysteresis_ratio=1.2),
    dict(contact=1.0, collision=2.0, min_duration=-0.001),
    dict(contact=1.0, collision=2.0, min_duration=float('inf')),
])
def test_invalid_parameters_refused(kwargs):
    """Invalid detector parameters raise ParameterError.

    Non-positive or wrong-length thresholds, collision < contact, a ratio outside (0, 1] and a
    negative or infinite min_duration are refused.
    """
    with pytest.raises(ParameterError):
        CollisionDetector.from_params(3, **kwargs)


def test_error_names_parameter():
    """The error message names the parameter with its prefix."""
    with pytest.raises(ParameterError, match='fto_observer.collision_threshold'):
        CollisionDetector.from_params(2, contact=5.0, collision=1.0, prefix='fto_observer')


def test_scalars_broadcast_and_defaults():
    """Scalars broadcast and from_params has sane defaults.

    Defaults are finite, per joint, with collision >= contact.
    """
    det = CollisionDetector.from_params(4)
    assert det.contact_threshold.shape == (4,)
    assert np.all(det.collision_threshold >= det.contact_threshold)
    assert det.hysteresis_ratio == 0.8 and det.min_duration == 0.002


def test_set_thresholds_validated_and_applied():
    """set_thresholds applies new values atomically; an invalid set changes nothing."""
    det = CollisionDetector.from_params(2, contact=5.0, collision=20.0, min_duration=0.0)
    assert not det.update(0.0, [3.0, 0.0]).contact
    with pytest.raises(ParameterError):
        det.set_thresholds(contact=2.0, collision=1.0)
    np.testing.assert_array_equal(det.contact_threshold, [5.0, 5.0])
    np.testing.assert_array_equal(det.collision_threshold, [20.0, 20.0])
    det.set_thresholds(contact=[2.0, 4.0])
    np.testing.assert_array_equal(det.collision_threshold, [20.0, 20.0])
    assert det.update(0.001, [3.0, 0.0]).contact_joints == [0]
    with pytest.raises(ParameterError):
        det.set_thresholds(contact=30.0)                 # would exceed collision
    det.set_thresholds(hysteresis_ratio=1.0, min_duration=0.01)
    assert det.hysteresis_ratio == 1.0 and det.min_duration == 0.01
