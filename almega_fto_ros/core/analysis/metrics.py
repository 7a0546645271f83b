"""The figures every tool reports: estimation, settling, tracking and detection metrics.

The ``simulate`` command and the bag report both call this module, so a simulated run and a
recorded ROS run of the same scenario are scored by the same code.

Conventions:

- ``t`` is a 1-D array of sample times [s], shape (N,), finite and non-decreasing.
- Per-joint signals have shape (N, n); a 1-D signal of shape (N,) is treated as one joint.
- Statistics are over samples (RMS = sqrt(mean(e^2)) over the selected samples), which is the
  time average for uniform sampling, the case of every tool here.
- NaN in a signal propagates to the statistics of its joint (a diverged estimate shows as NaN,
  it is not hidden).
- Mismatched shapes, an empty selection or a bad window raise :class:`ParameterError`.
"""

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Optional, Sequence

import numpy as np

from ...errors import ParameterError


class ErrorStats(NamedTuple):
    """Per-joint error statistics.

    Attributes:
        rms: Root mean square of the error per joint, shape (n,) [signal unit].
        max_abs: Maximum absolute error per joint, shape (n,) [signal unit].
    """

    rms: np.ndarray
    max_abs: np.ndarray


class TrackingStats(NamedTuple):
    """Per-joint tracking error statistics of e = q_des - q.

    Attributes:
        rms: RMS of e per joint, shape (n,) [rad].
        max_abs: max |e| per joint, shape (n,) [rad].
        relative_percent: 100 x RMS(e) / RMS(q_des) per joint [%]; NaN where RMS(q_des) = 0.
    """

    rms: np.ndarray
    max_abs: np.ndarray
    relative_percent: np.ndarray


class FalsePositives(NamedTuple):
    """Flag activity outside the event windows.

    Attributes:
        count: Number of rising edges of the flag outside every window.
        duration: Total time the flag was True outside every window [s] (each sample's value
            held until the next sample).
    """

    count: int
    duration: float


# --- validation -----------------------------------------------------------------------------


def _time(t) -> np.ndarray:
    """Return ``t`` as a validated 1-D float array (finite, non-decreasing, non-empty)."""
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError('t', f'array of shape {arr.shape}', 'a non-empty 1-D array [s]')
    if not np.all(np.isfinite(arr)):
        raise ParameterError('t', 'array with non-finite values', 'finite sample times [s]')
    if np.any(np.diff(arr) < 0):
        raise ParameterError('t', 'decreasing sample times', 'non-decreasing sample times [s]')
    return arr


def _signal(name: str, value, n_samples: int) -> np.ndarray:
    """Return a per-joint signal as a float array of shape (N, n)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] != n_samples:
        raise ParameterError(name, f'array of shape {np.shape(value)}',
                             f'shape ({n_samples}, n) matching t')
    return arr


def _pair(names: tuple, t, a, b) -> tuple:
    """Validate t and two signals of the same shape; return them as arrays."""
    t = _time(t)
    a = _signal(names[0], a, t.size)
    b = _signal(names[1], b, t.size)
    if a.shape != b.shape:
        raise ParameterError(names[1], f'array of shape {b.shape}',
                             f'the shape of {names[0]} {a.shape}')
    return t, a, b


def _flag(name: str, value, n_samples: int) -> np.ndarray:
    """Return a 1-D boolean flag of length N."""
    arr = np.asarray(value)
    if arr.shape != (n_samples,):
        raise ParameterError(name, f'array of shape {arr.shape}', f'shape ({n_samples},) like t')
    return arr.astype(bool)


def _finite_scalar(name: str, value) -> float:
    """Return ``value`` as a finite float or raise ParameterError."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not math.isfinite(x):
        raise ParameterError(name, value, 'a finite number')
    return x


def _window(name: str, t: np.ndarray, t_from: float) -> np.ndarray:
    """Return the mask t >= t_from, refusing an empty selection."""
    t_from = _finite_scalar(name, t_from)
    mask = t >= t_from
    if not mask.any():
        raise ParameterError(name, t_from, f'a time <= the last sample {t[-1]} s')
    return mask


# --- estimation and tracking ----------------------------------------------------------------


def estimation_error_stats(t, tau_true, tau_hat, t_from: float = 0.0) -> ErrorStats:
    """Per-joint RMS and max |tau_hat - tau_true| after the initial transient.

    Args:
        t: Sample times, shape (N,) [s].
        tau_true: True disturbance tau_d, shape (N, n) [N·m].
        tau_hat: Estimate tau_d_hat, shape (N, n) [N·m].
        t_from: Only samples with t >= t_from are scored [s].

    Returns:
        :class:`ErrorStats` with ``rms`` and ``max_abs`` per joint [N·m].

    Raises:
        ParameterError: On mismatched shapes, bad times or no sample at or after ``t_from``.
    """
    t, a, b = _pair(('tau_true', 'tau_hat'), t, tau_true, tau_hat)
    e = (b - a)[_window('t_from', t, t_from)]
    return ErrorStats(np.sqrt(np.mean(e ** 2, axis=0)), np.max(np.abs(e), axis=0))


class ResidualStats(NamedTuple):
    """Per-joint statistics of an observer's residual on a contact-free motion.

    The residual tau_hat_d there is the phantom external torque: model error and sensor noise
    seen through the observer; its peak sets the collision thresholds.

    Attributes:
        rms: Root mean square per joint, shape (n,) [N·m].
        max_abs: Maximum |tau_hat_d| per joint, shape (n,) [N·m].
        p999: 99.9th percentile of |tau_hat_d| per joint, shape (n,) [N·m].
        samples: Number of samples scored.
    """

    rms: np.ndarray
    max_abs: np.ndarray
    p999: np.ndarray
    samples: int


def residual_stats(residual) -> ResidualStats:
    """Return RMS, max and 99.9th percentile of |residual| per joint (NaN rows skipped).

    Args:
        residual: The estimate on a contact-free motion, shape (N, n) [N·m].

    Raises:
        ParameterError: On a wrong shape or no finite row.
    """
    r = np.asarray(residual, dtype=float)
    if r.ndim != 2:
        raise ParameterError('residual', r.shape, 'an (N, n) array')
    r = r[np.all(np.isfinite(r), axis=1)]
    if not len(r):
        raise ParameterError('residual', 'no finite sample', 'at least one scored sample')
    a = np.abs(r)
    return ResidualStats(np.sqrt(np.mean(r ** 2, axis=0)), a.max(axis=0),
                         np.percentile(a, 99.9, axis=0), len(r))


def settling_time(t, tau_true, tau_hat, t_step: float, step_size,
                  band: float = 0.02) -> np.ndarray:
    """Per joint, the time after a step until |error| stays within band x |step_size| for good.

    The settling time of joint i is t[k] - t_step for the first sample k with t[k] >= t_step
    such that every sample from k to the end has |tau_hat_i - tau_true_i| <= band x
    |step_size_i|. It is exact to one sample interval.

    Args:
        t: Sample times, shape (N,) [s].
        tau_true: True disturbance, shape (N, n) [N·m].
        tau_hat: Estimate, shape (N, n) [N·m].
        t_step: Time of the step [s].
        step_size: Step height per joint (scalar broadcast) [N·m]; a joint with a zero step
            gets NaN (nothing to settle).
        band: Relative tolerance band, in (0, 1).

    Returns:
        Settling time per joint, shape (n,) [s]; NaN if the error is outside the band at the
        last sample (never settled), or for a zero step.

    Raises:
        ParameterError: On mismatched shapes, a bad band or step, or no sample at or after
            ``t_step``.
    """
    t, a, b = _pair(('tau_true', 'tau_hat'), t, tau_true, tau_hat)
    n = a.shape[1]
    band = _finite_scalar('band', band)
    if not 0.0 < band < 1.0:
        raise ParameterError('band', band, 'a relative band in (0, 1)')
    step = np.asarray(step_size, dtype=float)
    if step.ndim == 0:
        step = np.full(n, float(step))
    if step.shape != (n,) or not np.all(np.isfinite(step)):
        raise ParameterError('step_size', step_size, f'a finite number or {n} finite numbers')
    mask = _window('t_step', t, t_step)
    t_step = float(t_step)
    ts = t[mask]
    err = np.abs(b - a)[mask]
    out = np.full(n, np.nan)
    for i in range(n):
        if step[i] == 0.0:
            continue
        outside = ~(err[:, i] <= band * abs(step[i]))   # NaN counts as outside
        if not outside.any():
            out[i] = ts[0] - t_step
            continue
        last = int(np.flatnonzero(outside)[-1])
        if last + 1 < ts.size:
            out[i] = ts[last + 1] - t_step
    return out


def tracking_error_stats(t, q_des, q, t_from: float = 0.0) -> TrackingStats:
    """Per-joint RMS, max and relative value of the tracking error e = q_des - q.

    ``relative_percent = 100 x RMS(e) / RMS(q_des)`` over the same samples: the error in % of
    the reference's RMS amplitude (for q_des = A sin t this is the error relative to
    A / sqrt(2)). The paper's requirement is a tracking error below 0.1 %.

    Args:
        t: Sample times, shape (N,) [s].
        q_des: Reference positions, shape (N, n) [rad].
        q: Measured positions, shape (N, n) [rad].
        t_from: Only samples with t >= t_from are scored [s].

    Returns:
        :class:`TrackingStats` (rms [rad], max_abs [rad], relative_percent [%]).

    Raises:
        ParameterError: On mismatched shapes, bad times or no sample at or after ``t_from``.
    """
    t, ref, meas = _pair(('q_des', 'q'), t, q_des, q)
    mask = _window('t_from', t, t_from)
    e = (ref - meas)[mask]
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    ref_rms = np.sqrt(np.mean(ref[mask] ** 2, axis=0))
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = np.where(ref_rms > 0, 100.0 * rms / np.where(ref_rms > 0, ref_rms, 1.0), np.nan)
    return TrackingStats(rms, np.max(np.abs(e), axis=0), rel)


# --- detection ------------------------------------------------------------------------------


def detection_delay(t, collision_flag, t_event: float) -> float:
    """Delay from an event to the first True of the flag at or after it.

    Args:
        t: Sample times, shape (N,) [s].
        collision_flag: Detector output per sample, shape (N,) (truthy = detected).
        t_event: Time the event (e.g. the collision) began [s].

    Returns:
        t[k] - t_event for the first k with t[k] >= t_event and flag[k] True [s]; NaN if the
        flag is never True from t_event on.

    Raises:
        ParameterError: On a flag whose length differs from t, bad times or t_event.
    """
    t = _time(t)
    flag = _flag('collision_flag', collision_flag, t.size)
    t_event = _finite_scalar('t_event', t_event)
    hits = np.flatnonzero(flag & (t >= t_event))
    return float(t[hits[0]] - t_event) if hits.size else math.nan


def _merge(windows: Sequence) -> list:
    """Validate (t0, t1) windows and merge overlapping ones; return sorted disjoint windows."""
    spans = []
    for w in windows:
        try:
            t0, t1 = (float(x) for x in w)
        except (TypeError, ValueError):
            raise ParameterError('event_windows', windows, 'a list of (t0, t1) pairs [s]') \
                from None
        if not (math.isfinite(t0) and math.isfinite(t1) and t0 <= t1):
            raise ParameterError('event_windows', windows, 'finite pairs with t0 <= t1 [s]')
        spans.append((t0, t1))
    merged = []
    for t0, t1 in sorted(spans):
        if merged and t0 <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], t1))
        else:
            merged.append((t0, t1))
    return merged


def false_positives(t, flag, event_windows: Sequence = ()) -> FalsePositives:
    """Count rising edges of ``flag`` outside the event windows and the time flagged there.

    A rising edge is a sample k with flag[k] True and flag[k-1] False (or k = 0 with flag[0]
    True); it is outside when t[k] lies in no closed window [t0, t1]. The flagged time holds
    each sample's value until the next sample (zero-order hold; the last sample adds nothing)
    and counts only the part of each interval outside the windows.

    Args:
        t: Sample times, shape (N,) [s].
        flag: Detector output per sample, shape (N,).
        event_windows: Intervals (t0, t1) [s] during which detections are expected.

    Returns:
        :class:`FalsePositives` (count, duration [s]).

    Raises:
        ParameterError: On a flag whose length differs from t, bad times or windows.
    """
    t = _time(t)
    f = _flag('flag', flag, t.size)
    windows = _merge(event_windows)
    rising = f & ~np.concatenate(([False], f[:-1]))
    inside = np.zeros(t.size, dtype=bool)
    for t0, t1 in windows:
        inside |= (t >= t0) & (t <= t1)
    count = int(np.count_nonzero(rising & ~inside))
    start, end = t[:-1][f[:-1]], t[1:][f[:-1]]
    duration = end - start
    for t0, t1 in windows:
        duration = duration - np.clip(np.minimum(end, t1) - np.maximum(start, t0), 0.0, None)
    return FalsePositives(count, float(np.sum(duration)))


# --- presentation ---------------------------------------------------------------------------


@dataclass
class MetricsTable:
    """A per-joint table of metrics, printable as fixed-width text and exportable to JSON.

    Attributes:
        joint_names: Row labels, one per joint.
        title: Optional caption printed above the table.
        columns: Column name -> (unit, values of shape (n,)), in insertion order.
    """

    joint_names: list
    title: str = ''
    columns: dict = field(default_factory=dict)

    def add(self, name: str, values, unit: str = '') -> 'MetricsTable':
        """Add (or replace) a column and return the table, so calls can be chained.

        Args:
            name: Column name (e.g. ``rms``).
            values: One number per joint (a scalar is broadcast).
            unit: Unit shown in the header and the dict (e.g. ``N·m``).

        Raises:
            ParameterError: If the number of values differs from the number of joints.
        """
        n = len(self.joint_names)
        arr = np.asarray(values, dtype=float)
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        if arr.shape != (n,):
            raise ParameterError(f'column {name}', values, f'{n} values, one per joint')
        self.columns[name] = (unit, arr.copy())
        return self

    def to_text(self, digits: int = 4) -> str:
        """Return the table as plain text with fixed-width, right-aligned columns.

        Args:
            digits: Significant digits per value.
        """
        headers = [f'{name} [{unit}]' if unit else name for name, (unit, _) in
                   self.columns.items()]
        cells = [[_fmt(v, digits) for v in vals] for _, vals in self.columns.values()]
        label_w = max([len('joint')] + [len(str(j)) for j in self.joint_names])
        widths = [max([len(h)] + [len(c) for c in col]) for h, col in zip(headers, cells)]
        lines = [self.title] if self.title else []
        lines.append('  '.join(['joint'.ljust(label_w)]
                               + [h.rjust(w) for h, w in zip(headers, widths)]))
        lines.append('  '.join(['-' * label_w] + ['-' * w for w in widths]))
        for r, joint in enumerate(self.joint_names):
            lines.append('  '.join([str(joint).ljust(label_w)]
                                   + [col[r].rjust(w) for col, w in zip(cells, widths)]))
        return '\n'.join(lines)

    def to_dict(self) -> dict:
        """Return a JSON-ready dict; NaN and infinities become None (JSON has no NaN).

        Layout: ``{'title': str, 'joints': [names], 'columns': {name: {'unit': str,
        'values': [float or None]}}}``.
        """
        return {
            'title': self.title,
            'joints': [str(j) for j in self.joint_names],
            'columns': {name: {'unit': unit, 'values': [_json_number(v) for v in vals]}
                        for name, (unit, vals) in self.columns.items()},
        }


def _fmt(value: float, digits: int) -> str:
    """Format one table cell."""
    return 'nan' if math.isnan(value) else f'{value:.{digits}g}'


def _json_number(value: float) -> Optional[float]:
    """Return a finite float, or None for NaN/Inf."""
    return float(value) if math.isfinite(value) else None
