"""Stages 1-3 of the identification: samples onto a uniform grid, zero-phase filtered.

:func:`prepare` (the package docstring, stages 1-2, has the method): stamps read as a clock's
ticks or as exact times, gaps bridged or split, a Butterworth low-pass forward and backward,
central differences of the filtered positions, decimation to about 10 fc rows per second.
"""

import math
from dataclasses import dataclass, field
from typing import Callable, List, Optional, Tuple

import numpy as np

from ...errors import ParameterError
from ..estimation.stream import DEFAULT_MAX_GAP

#: Stamp interpretations of :func:`prepare`.
STAMP_MODES = ('auto', 'grid', 'exact')


@dataclass
class Segment:
    """One contiguous run of the recording on a uniform grid (see :func:`prepare`).

    Attributes:
        t0: Time of grid point 0 [s].
        length: Number of grid points.
        v: The measured joint velocities on the grid (unfiltered) [rad/s], (length, n).
        keep: Grid indices used as data rows.
    """

    t0: float
    length: int
    v: np.ndarray
    keep: np.ndarray


@dataclass
class Prepared:
    """Filtered, differentiated and decimated samples (data rows) of one part of a recording.

    Attributes:
        t: Row times [s], (M,).
        q: Filtered positions [rad], (M, n).
        v: Derivative of the filtered positions [rad/s], (M, n).
        a: Second derivative of the filtered positions [rad/s²], (M, n).
        tau: Filtered torque [N·m], (M, n).
        period: Grid step h [s].
        cutoff: Filter cut-off fc [Hz].
        order: Butterworth order (of one pass).
        segments: The uniform-grid runs the rows come from.
        stamp_mode: ``'grid'`` or ``'exact'`` (how the stamps were read).
        stamp_error: RMS distance of the stamps from the fitted grid [s] (grid mode; 0 else).
        gaps: Gaps bridged (steps of more than 1.5 h and at most max_gap).
        missing: Grid points filled inside bridged gaps.
        splits: Gaps longer than max_gap (segment boundaries).
        discarded: Samples in segments too short to filter.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    period: float
    cutoff: float
    order: int
    segments: List[Segment]
    stamp_mode: str
    stamp_error: float = 0.0
    gaps: int = 0
    missing: int = 0
    splits: int = 0
    discarded: int = 0
    _sos: Optional[np.ndarray] = field(default=None, repr=False)

    @property
    def rows(self) -> int:
        """Number of data rows M."""
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Time covered by the rows' segments [s]."""
        return float(sum(int(s.keep[-1] - s.keep[0]) for s in self.segments if len(s.keep))
                     * self.period)

    def filtered(self, columns: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Return ``columns(v)`` of each segment's measured velocity, filtered, at the rows.

        Args:
            columns: Maps the velocities of a segment, (L, n) [rad/s], to any array (L, ...).

        Returns:
            The zero-phase filtered values at the data rows, (M, ...).
        """
        from scipy.signal import sosfiltfilt
        parts = [sosfiltfilt(self._sos, columns(seg.v), axis=0)[seg.keep]
                 for seg in self.segments]
        if not parts:
            raise ParameterError('prepared', 'no rows', 'a part with usable samples')
        return np.concatenate(parts, axis=0)


def check_arrays(t, q, v, tau) -> Tuple[np.ndarray, ...]:
    """Validate the recording's arrays; return them as float arrays."""
    try:
        t = np.asarray(t, dtype=float)
        q, v, tau = (np.asarray(x, dtype=float) for x in (q, v, tau))
    except (TypeError, ValueError):
        raise ParameterError('t, q, v, tau', '...', 'numeric arrays') from None
    if t.ndim != 1 or t.size < 2:
        raise ParameterError('t', t.shape, 'a 1-D array of sample times [s]')
    for name, x in (('q', q), ('v', v), ('tau', tau)):
        if x.ndim != 2 or x.shape[0] != t.size:
            raise ParameterError(name, x.shape, f'an array of shape ({t.size}, n)')
        if not np.all(np.isfinite(x)):
            raise ParameterError(name, 'non-finite values', 'finite numbers')
    if not q.shape == v.shape == tau.shape:
        raise ParameterError('q, v, tau', (q.shape, v.shape, tau.shape), 'the same shape')
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise ParameterError('t', 'not increasing', 'strictly increasing finite times [s]')
    return t, q, v, tau


def _grid_stamps(t: np.ndarray, h: float) -> Tuple[np.ndarray, float, float, float]:
    """Fit ``t ~ t0 + k h`` with integer k; return (k, t0, h, max |error|).

    The ticks k are assigned in one pass that tracks the clock phase (each stamp is compared
    with the tracked time of the previous tick, not with the previous stamp, so two stamp
    errors of opposite sign do not add up; a first-order loop of gain 0.05 follows the small
    error of the initial period ``h``); t0 and h are then fitted by least squares and the
    ticks re-assigned once from the fit.
    """
    ticks = np.zeros(t.size)
    phase = float(t[0])
    tick = 0
    for i, stamp in enumerate(t.tolist()[1:], start=1):
        m = max(1, int(round((stamp - phase) / h)))
        tick += m
        phase += m * h
        phase += 0.05 * (stamp - phase)
        ticks[i] = tick
    A = np.column_stack([np.ones_like(ticks), ticks])
    (t0, h), *_ = np.linalg.lstsq(A, t, rcond=None)
    k = np.round((t - t0) / h)
    (t0, h), *_ = np.linalg.lstsq(np.column_stack([np.ones_like(k), k]), t, rcond=None)
    err = t - (t0 + k * h)
    return k.astype(np.int64), float(t0), float(h), float(np.max(np.abs(err)))


def prepare(t, q, v, tau, *, cutoff: float = 20.0, order: int = 4,
            max_gap: float = DEFAULT_MAX_GAP, stamps: str = 'auto',
            torque_lag: Optional[float] = None, edge: Optional[float] = None,
            stride: Optional[int] = None) -> Prepared:
    """Resample, zero-phase filter and differentiate a recording (package docstring, stages 1-2).

    Args:
        t: Sample stamps [s], (N,), strictly increasing.
        q: Joint positions [rad], (N, n).
        v: Measured joint velocities [rad/s], (N, n) (for the friction columns).
        tau: Joint torques [N·m], (N, n), each the zero-order-hold torque of the interval
            that ended at its sample.
        cutoff: Low-pass cut-off fc [Hz], below 0.4 of the Nyquist frequency.
        order: Butterworth order of one pass (the zero-phase filter has twice that).
        max_gap: Longest gap bridged by interpolation [s]; longer ones split segments.
        stamps: ``'grid'``, ``'exact'`` or ``'auto'`` (grid if every stamp is within h / 2
            of the fitted grid); package docstring, stage 1.
        torque_lag: How much earlier than the state the torque sample applies [s]; default
            h / 2 (zero-order hold).
        edge: Time dropped at each end of a segment [s]; default 5 / fc (the transient of
            a padded end decays by about e^-12 by then).
        stride: Keep every stride-th grid point as a row; default round(1 / (10 fc h)).

    Returns:
        The :class:`Prepared` rows (possibly none, if every segment is too short).

    Raises:
        ParameterError: On malformed arrays or out-of-range options.
    """
    from scipy.interpolate import CubicSpline
    from scipy.signal import butter, sosfiltfilt

    t, q, v, tau = check_arrays(t, q, v, tau)
    if stamps not in STAMP_MODES:
        raise ParameterError('stamps', stamps, f'one of {list(STAMP_MODES)}')
    steps = np.diff(t)
    h = float(np.median(steps))
    if not (math.isfinite(cutoff) and 0 < cutoff < 0.4 * 0.5 / h):
        raise ParameterError('cutoff', cutoff, f'a cut-off in (0, {0.2 / h:g}) Hz (0.4 of '
                             'the Nyquist frequency of the samples)')
    if isinstance(order, bool) or int(order) != order or not 1 <= order <= 8:
        raise ParameterError('order', order, 'an integer in [1, 8]')
    if not (math.isfinite(max_gap) and max_gap > 0):
        raise ParameterError('max_gap', max_gap, 'a duration > 0 [s]')
    mode, stamp_error = 'exact', 0.0
    times = t
    if stamps != 'exact':
        k, t0, h_fit, worst = _grid_stamps(t, h)
        on_grid = worst < 0.5 * h_fit and np.all(np.diff(k) > 0)
        if not on_grid and stamps == 'grid':
            raise ParameterError('stamps', stamps, f'stamps on a regular grid (a stamp is '
                                 f'{worst * 1e3:.3g} ms off the fitted {h_fit * 1e3:.4g} ms '
                                 "grid; use 'exact')")
        if on_grid:
            mode, h = 'grid', h_fit
            stamp_error = float(np.sqrt(np.mean((t - (t0 + k * h_fit)) ** 2)))
            times = t0 + k * h_fit
    lag = 0.5 * h if torque_lag is None else float(torque_lag)
    if not (math.isfinite(lag) and 0 <= lag < max_gap):
        raise ParameterError('torque_lag', torque_lag, 'a delay in [0, max_gap) [s]')
    edge_time = 5.0 / cutoff if edge is None else float(edge)
    if not (math.isfinite(edge_time) and edge_time >= 0):
        raise ParameterError('edge', edge, 'a duration >= 0 [s]')
    if stride is None:
        stride = max(1, int(round(1.0 / (10.0 * cutoff * h))))
    if isinstance(stride, bool) or int(stride) != stride or stride < 1:
        raise ParameterError('stride', stride, 'an integer >= 1')
    sos = butter(int(order), cutoff, fs=1.0 / h, output='sos')
    n_edge = max(1, int(math.ceil(edge_time / h)))
    step = np.diff(times)
    breaks = np.flatnonzero(step > max_gap) + 1
    bounds = np.concatenate([[0], breaks, [times.size]])
    out = {key: [] for key in ('t', 'q', 'v', 'a', 'tau')}
    segments: List[Segment] = []
    gaps = int(np.count_nonzero((step > 1.5 * h) & (step <= max_gap)))
    missing = discarded = 0
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        ts = times[lo:hi]
        length = int(math.floor((ts[-1] - ts[0]) / h + 1e-6)) + 1
        if length < 2 * n_edge + 3 or hi - lo < 4:
            discarded += hi - lo
            continue
        grid = ts[0] + h * np.arange(length)
        qg = CubicSpline(ts, q[lo:hi], axis=0)(grid)
        vg = np.column_stack([np.interp(grid, ts, v[lo:hi, j]) for j in range(q.shape[1])])
        tg = np.column_stack([np.interp(grid, ts - lag, tau[lo:hi, j])
                              for j in range(q.shape[1])])
        after = np.clip(np.searchsorted(ts, grid), 1, ts.size - 1)
        nearest = np.minimum(np.abs(ts[after] - grid), np.abs(grid - ts[after - 1]))
        real = nearest <= 0.5 * h          # False: a grid point inside a bridged gap
        missing += int(np.count_nonzero(~real))
        qf = sosfiltfilt(sos, qg, axis=0)
        tf = sosfiltfilt(sos, tg, axis=0)
        idx = np.arange(n_edge, length - n_edge)
        idx = idx[(idx % stride == 0) & real[idx]]
        if idx.size == 0:
            discarded += hi - lo
            continue
        out['t'].append(grid[idx])
        out['q'].append(qf[idx])
        out['v'].append((qf[idx + 1] - qf[idx - 1]) / (2.0 * h))
        out['a'].append((qf[idx + 1] - 2.0 * qf[idx] + qf[idx - 1]) / (h * h))
        out['tau'].append(tf[idx])
        segments.append(Segment(float(ts[0]), length, vg, idx))
    n = q.shape[1]
    arrays = {key: (np.concatenate(val) if val else np.zeros((0,) if key == 't' else (0, n)))
              for key, val in out.items()}
    return Prepared(period=h, cutoff=float(cutoff), order=int(order), segments=segments,
                    stamp_mode=mode, stamp_error=stamp_error, gaps=gaps, missing=missing,
                    splits=int(breaks.size), discarded=discarded, _sos=sos, **arrays)


# --- the identification ----------------------------------------------------------------------
