"""Tests of the shared metrics on synthetic signals with known answers."""

import json
import math

import numpy as np
import pytest

from almega_fto_ros.core.analysis.metrics import (detection_delay, estimation_error_stats,
                                                  false_positives, MetricsTable, settling_time,
                                                  tracking_error_stats)
from almega_fto_ros.errors import ParameterError

DT = 0.001


def test_rms_of_sine_error():
    """RMS and max of a sine error are known exactly.

    An error 0.01 sin t over whole periods has RMS 0.01/sqrt(2) = 0.00707 (to 1e-6) and max
    0.01; a second joint with error 0.02 sin t scales both by 2.
    """
    t = np.arange(0.0, 20 * np.pi, DT)
    tau = np.column_stack([np.cos(t), 2 * np.sin(3 * t)])
    e = np.column_stack([0.01 * np.sin(t), 0.02 * np.sin(t)])
    stats = estimation_error_stats(t, tau, tau + e, t_from=0.0)
    np.testing.assert_allclose(stats.rms, [0.01 / math.sqrt(2), 0.02 / math.sqrt(2)], atol=1e-6)
    np.testing.assert_allclose(stats.max_abs, [0.01, 0.02], atol=1e-8)
    assert abs(stats.rms[0] - 0.00707) < 1e-4


def test_t_from_excludes_transient():
    """A large error before t_from is ignored; the stats are those of the rest only."""
    t = np.arange(0.0, 2.0, DT)
    e = np.where(t < 0.5, 100.0, 0.1)
    stats = estimation_error_stats(t, np.zeros_like(t), e, t_from=0.5)
    np.testing.assert_allclose(stats.rms, [0.1], rtol=1e-12)
    np.testing.assert_allclose(stats.max_abs, [0.1], rtol=1e-12)
    with pytest.raises(ParameterError):
        estimation_error_stats(t, np.zeros_like(t), e, t_from=5.0)


def test_settling_time_of_exponential_decay():
    """Settling time of an exponential decay is T ln(50).

    After a step of size S at t_step, an error S exp(-(t - t_step)/T) enters the 2 % band for
    good at T ln(50); the function finds it to within one sample.
    """
    t = np.arange(0.0, 1.0, DT)
    t_step, S = 0.2, np.array([10.0, -4.0])
    T = np.array([0.05, 0.02])
    tau_true = np.where(t[:, None] >= t_step, S, 0.0)
    err = np.where(t[:, None] >= t_step, S * np.exp(-(t[:, None] - t_step) / T), 0.0)
    ts = settling_time(t, tau_true, tau_true - err, t_step, S, band=0.02)
    np.testing.assert_allclose(ts, T * np.log(50.0), atol=DT)


def test_settling_time_never_zero_step_and_immediate():
    """Settling time is NaN if never settled or no step, 0 if immediate.

    An error that stays outside the band gives NaN, a zero step gives NaN, and an error already
    inside the band at t_step gives 0.
    """
    t = np.arange(0.0, 1.0, DT)
    tau_true = np.ones((t.size, 3))
    err = np.column_stack([np.full(t.size, 0.5), np.zeros(t.size), np.zeros(t.size)])
    ts = settling_time(t, tau_true, tau_true + err, 0.3, [1.0, 0.0, 1.0])
    assert math.isnan(ts[0]) and math.isnan(ts[1]) and ts[2] == 0.0
    err[-1, 2] = 1.0                                   # outside at the very last sample
    assert math.isnan(settling_time(t, tau_true, tau_true + err, 0.3, 1.0)[2])


def test_tracking_relative_error():
    """Tracking error 0.001 sin t is 0.1 % of a sin t reference.

    q = 0.999 sin t against q_des = sin t: RMS 0.001/sqrt(2) rad, max 0.001 rad and a relative
    error of exactly 0.1 % (RMS error / RMS reference); a zero reference gives NaN.
    """
    t = np.arange(0.0, 4 * np.pi, DT)
    q_des = np.column_stack([np.sin(t), np.sin(t), np.zeros_like(t)])
    q = np.column_stack([0.999 * np.sin(t), np.sin(t), np.zeros_like(t)])
    st = tracking_error_stats(t, q_des, q)
    np.testing.assert_allclose(st.rms[:2], [0.001 / math.sqrt(2), 0.0], atol=1e-7)
    np.testing.assert_allclose(st.max_abs[:2], [0.001, 0.0], atol=1e-9)
    np.testing.assert_allclose(st.relative_percent[:2], [0.1, 0.0], rtol=1e-9)
    assert math.isnan(st.relative_percent[2])          # zero reference: no relative figure


def test_detection_delay():
    """Detection delay runs from the event to the first True after it.

    Earlier Trues are ignored and a flag that never rises after the event gives NaN.
    """
    t = np.arange(0.0, 1.0, DT)
    flag = (t >= 0.513 - 1e-12)
    flag[100:110] = True                               # before the event: not a detection
    assert detection_delay(t, flag, 0.5) == pytest.approx(0.013, abs=1e-12)
    assert detection_delay(t, flag, 0.5123) == pytest.approx(0.0007, abs=1e-12)
    assert detection_delay(t, flag, 0.513) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(detection_delay(t, np.zeros(t.size, bool), 0.5))
    assert math.isnan(detection_delay(t, t < 0.3, 0.5))


def test_false_positives_counts_edges_and_time_outside_windows():
    """False positives: edges and flagged time outside the windows.

    Rising edges outside the windows are counted and the flagged time outside them is summed
    (zero-order hold), with overlapping windows merged.
    """
    t = np.arange(0.0, 10.0, 0.1)
    flag = np.zeros(t.size, bool)
    flag[10:15] = True       # 1.0 .. 1.5, outside: edge, 0.5 s
    flag[30:40] = True       # 3.0 .. 4.0, inside window (2.9, 4.5): no edge, no time
    flag[48:52] = True       # 4.8 .. 5.2, window (5.0, 6.0) covers 5.0.. -> edge at 4.8, 0.2 s
    flag[70:72] = True       # 7.0 .. 7.2, outside: edge, 0.2 s
    fp = false_positives(t, flag, [(5.0, 6.0), (2.9, 4.5), (3.0, 3.5)])
    assert fp.count == 3
    assert fp.duration == pytest.approx(0.5 + 0.2 + 0.2, abs=1e-9)
    none = false_positives(t, flag)
    assert none.count == 4 and none.duration == pytest.approx(2.1, abs=1e-9)
    start = false_positives(t, np.ones(t.size, bool))    # True from the first sample
    assert start.count == 1 and start.duration == pytest.approx(t[-1], abs=1e-9)


@pytest.mark.parametrize('call', [
    lambda t, x: estimation_error_stats(t, x, x[:-1], 0.0),
    lambda t, x: estimation_error_stats(t[:-1], x, x, 0.0),
    lambda t, x: estimation_error_stats(t, x, x[:, :1], 0.0),
    lambda t, x: settling_time(t, x, x[:-1], 0.1, 1.0),
    lambda t, x: settling_time(t, x, x, 0.1, [1.0, 2.0, 3.0]),
    lambda t, x: settling_time(t, x, x, 0.1, 1.0, band=1.5),
    lambda t, x: tracking_error_stats(t, x, x[1:]),
    lambda t, x: detection_delay(t, np.zeros(t.size - 1, bool), 0.1),
    lambda t, x: false_positives(t, np.zeros(t.size + 1, bool), []),
    lambda t, x: false_positives(t, np.zeros(t.size, bool), [(2.0, 1.0)]),
    lambda t, x: false_positives(t, np.zeros(t.size, bool), [(1.0,)]),
    lambda t, x: estimation_error_stats(t[::-1], x, x, 0.0),
    lambda t, x: detection_delay(t, np.zeros(t.size, bool), float('nan')),
])
def test_mismatched_or_invalid_inputs_raise(call):
    """Invalid metric inputs raise ParameterError.

    Mismatched lengths or shapes, decreasing times, bad bands, steps or windows.
    """
    t = np.arange(0.0, 1.0, 0.01)
    x = np.zeros((t.size, 2))
    with pytest.raises(ParameterError):
        call(t, x)


def test_metrics_table_text_and_dict():
    """The table prints fixed-width text and strict JSON.

    The text has aligned columns with units in the headers; the dict is strict JSON (NaN ->
    None) with the same values.
    """
    table = MetricsTable(['joint_1', 'joint_2', 'j3'], title='estimation error')
    table.add('rms', [0.00707107, 12.5, float('nan')], 'N·m').add('settling', 0.0123, 's')
    text = table.to_text()
    lines = text.splitlines()
    assert lines[0] == 'estimation error'
    assert 'rms [N·m]' in lines[1] and 'settling [s]' in lines[1]
    assert len({len(line) for line in lines[1:]}) == 1
    assert '0.007071' in lines[3] and 'nan' in lines[5]
    d = json.loads(json.dumps(table.to_dict(), allow_nan=False))
    assert d['joints'] == ['joint_1', 'joint_2', 'j3']
    assert d['columns']['rms'] == {'unit': 'N·m', 'values': [0.00707107, 12.5, None]}
    assert d['columns']['settling']['values'] == [0.0123] * 3
    with pytest.raises(ParameterError):
        table.add('bad', [1.0, 2.0])
