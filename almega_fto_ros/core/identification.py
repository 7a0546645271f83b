"""Dynamic identification from contact-free joint recordings: inertias and friction.

The observers (GMO, FTO) see the model error of eq. (1) as a "phantom" disturbance torque; on
a real arm the URDF inertias are CAD guesses and the friction is unknown. :func:`identify`
fits, from a recording of (t, q, q_dot, tau) without contact, the inertial parameters of
every moving body and a friction model per joint, physically consistent, and returns the
identified :class:`~.model.RobotModel` and its URDF. :func:`observer_residual` measures the
phantom torque an observer produces on such a recording (before: nominal model; after:
identified model).

Pipeline (arrays in, no ROS; the observers themselves never use q_ddot, only this does):

1. **Samples** (:func:`prepare`). The stamps may jitter and samples may be missing. With
   ``stamps='grid'`` (the default when it fits, ``'auto'``) each stamp is taken as a regular
   clock tick ``t0 + k h`` plus a stamp error (a drive samples on its own clock; the logger's
   stamp jitters): the ticks k are assigned by tracking the clock phase, then t0 and h fitted
   by least squares over (k, t); ``'auto'`` falls back to ``'exact'`` (the stamps are the
   true sample times) if a stamp is h/2 or more off the fitted grid. A step longer than
   ``max_gap`` (50 ms, as :mod:`.estimation`) splits the recording into segments; shorter
   gaps are bridged: q by a cubic spline, q_dot and tau linearly, onto the uniform grid of
   step h. Grid points inside a gap (no sample within h/2) are filled for the filter but not
   used as data rows. The measured torque of sample k is the zero-order-hold torque of the
   interval ``(t_{k-1}, t_k]`` (:mod:`.observers.base`); it is placed at the middle of that
   interval, ``torque_lag = h/2`` earlier than the state.
2. **Filter** (parallel filtering, Gautier 1997). Per segment, a Butterworth low-pass of
   order 4 and cut-off ``cutoff`` (default 20 Hz) applied forward and backward
   (``scipy.signal.sosfiltfilt``): zero phase, so NO lag; magnitude ``1 / (1 + (f/fc)^8)``
   (order 8 overall), -6 dB at fc. q_dot and q_ddot are the central differences of the
   filtered q (zero phase too); the SAME filter is applied to the torque and to every
   friction regressor column (evaluated on the measured q_dot before filtering), so that the
   regression ``F(tau) = W(F q, D F q, D^2 F q) theta + F(Phi(q_dot)) c`` stays consistent
   (the rigid-body part to the degree the motion is slow against fc; the friction part
   exactly). The first and last ``5 / fc`` seconds of each segment (filter transients) are
   dropped, and the rows are decimated to about ``10 fc`` per second (the filtered data carry
   no more). The torque noise left after the filter is about ``sigma sqrt(2 fc h)`` (0.1 N·m
   for 0.5 N·m at 1 kHz and 20 Hz): the floor of the inverse-dynamics residual.
3. **Split.** The first ``1 - holdout`` of the recording's duration is the fit part, the rest
   the holdout part; each is prepared separately (no filter leaks across the split).
4. **Excitation.** The structural base parameters come from random states
   (:func:`.excitation.structural_base`, QR with pivoting); the recording is refused
   (:class:`IdentificationError`) if it is too short or if the column-scaled base regressor,
   with the Coulomb + viscous + offset columns of every joint, is rank deficient or worse
   conditioned than ``max_condition``; the message names the least excited parameters.
5. **Weighted least squares** of ``F(tau) = W_b theta_b + Phi c``: the rows of joint i are
   weighted by 1 / sigma_i (its residual RMS in an unconstrained fit), and the problem is
   solved through its normal equations (the per-joint Gram matrices of W_b are formed once;
   columns scaled to unit diagonal, condition number of the scaled regressor squared: about
   1e4-1e6, far from double precision's limit), i.e. compressed to a system of the size of
   the unknowns, ``||A x - b||^2 = ||R x - z||^2 + const`` with R the Cholesky factor.
6. **Friction** per joint, by variable projection: for each model of ``friction_models``
   (:mod:`.friction`) and each joint, the nonlinear parameters (eps; eps and v_s; phi2 and
   phi3) are searched (a log-spaced grid, then Nelder-Mead) for the least weighted RSS of
   the WHOLE linear least squares, every rigid-body base parameter and friction coefficient
   (F_c, F_s, F_v, phi1, offset) eliminated; joints are fitted one after the other, the
   earlier ones at their best fit, twice (``iterations``). Per joint the models compare by
   BIC = N_eff ln(RSS / N_eff) + k ln N_eff (N_eff: the rows' independent count, 2 fc per
   second). :class:`~.friction.Friction` holds one model for all joints: the robot's model
   is the one of least total BIC, where the sigmoid model also represents a joint's Coulomb
   + viscous fit exactly (``phi1 = 2 F_c``, ``phi2 = 2 / eps``, ``phi3 = 0``) and the tanh
   models share one eps (refitted).
7. **Physical consistency** (Rucker and Wensing, "Smooth parameterization of rigid-body
   inertia", IEEE RA-L 7(2), 2022). Per body, 10 log-Cholesky coordinates
   ``psi = (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3)``::

       U = e^alpha [[e^d1, s12, s13, t1], [0, e^d2, s23, t2], [0, 0, e^d3, t3], [0, 0, 0, 1]]
       J = U U^T = [[Sigma, h], [h^T, m]],   Sigma = 1/2 tr(I) 1 - I,  h = m c

   J (the pseudo-inertia, Wensing, Kim, Slotine, IEEE RA-L 3(1), 2018) is positive definite
   for every psi, which is exactly a physical body: m > 0, I positive definite and the
   triangle inequalities. With the friction coefficients eliminated (their block of R),
   ``scipy.optimize.least_squares`` (trust region, analytic Jacobian) solves from the URDF's
   psi_0::

       min  ||R22 T theta(psi) - z2||^2 + gamma ||N^T (theta(psi) - theta_0) / s||^2
            + 1e-4 gamma ||(theta(psi) - theta_0) / s||^2 + gamma ||d - d_0||^2

   T maps the full parameters to the base ones; N is an orthonormal basis of the null space
   of T (scaled by s: per body m, m L, m L^2 with m the larger of the URDF mass and the mean
   body mass, L >= 0.05 m): the parameter directions the torques do not see stay at the
   URDF values (exactly, when that is physically possible) while the excited ones are left
   to the data; the last two terms (faint Tikhonov, the log-Cholesky diagonal d pulled to
   the URDF's) keep the optimum strictly inside the physical set. ``regularization`` is
   gamma (1: one whitened measurement per unit). A friction coefficient bounded below by 0
   (F_c, F_s, F_v, phi1) that comes out negative is held at 0 (active set) and the fit
   repeated.

Why this file is long: it is one pipeline whose stages share private structures (the
prepared rows, the normal equations); the friction search (stage 6) is in
:mod:`.friction_fit` and the log-Cholesky parametrization with the physically consistent fit
(stage 7) in :mod:`.inertia_params`. What is left is the samples preparation (stages 1-3,
:func:`prepare`, about 250 lines), :func:`identify` itself (about 350) and the normal
equations: a further cut would separate :func:`prepare` into a module of its own.

What limits the accuracy: the torque noise (its filtered RMS is the floor of the fit
residual); the friction model's structure (a friction the three models cannot represent shows
as residual); the filter approximation of the rigid-body part near fc; and, for the observers,
the velocity noise: the GMO's residual carries K0 M(q) delta_q_dot whatever the model.
"""

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..errors import AlmegaFtoError, ParameterError
from .estimation import DEFAULT_MAX_GAP
from .friction import Friction, FRICTION_MODELS
from .friction_fit import (_choose_friction, _FrictionData, _lower_bounds,  # noqa: F401
                           _Projection, _robot_friction, EPSILON_RANGE, friction_columns,
                           FrictionFit, LINEAR_COEFFICIENTS, NONLINEAR_PARAMETERS)
from .inertia_params import (_physical_fit, _regularization,  # noqa: F401
                             log_cholesky_to_parameters, parameters_of_pseudo_inertia,
                             parameters_to_log_cholesky, physical_consistency,
                             PHYSICAL_CHUNK, PHYSICAL_COST_TOL, PHYSICAL_MAX_NFEV,
                             pseudo_inertia, SHAPE_WEIGHT)
from .model import RobotModel
from .regressor import (condition_number, joint_torque_regressor, model_parameters,
                        parameter_names, set_model_parameters)
from .urdf_io import body_inertias, urdf_with_inertials


#: Stamp interpretations of :func:`prepare`.
STAMP_MODES = ('auto', 'grid', 'exact')


class IdentificationError(AlmegaFtoError):
    """A recording cannot be identified from: too short, not exciting, or no feasible fit."""


# --- samples ---------------------------------------------------------------------------------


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


def _check_arrays(t, q, v, tau) -> Tuple[np.ndarray, ...]:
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
    """Resample, zero-phase filter and differentiate a recording (module docstring, 1-2).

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
            of the fitted grid); module docstring, 1.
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

    t, q, v, tau = _check_arrays(t, q, v, tau)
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


@dataclass
class Identification:
    """Result of :func:`identify`.

    Attributes:
        model: The identified model (own Pinocchio model; its friction identified; its
            ``urdf_xml`` the written URDF).
        urdf_xml: The URDF text with the identified inertials (:mod:`.urdf_io`).
        theta: Identified dynamic parameters (10 n,) (:mod:`.regressor` order).
        theta_nominal: The nominal model's parameters (10 n,).
        base_names: Names of the base parameters.
        base_theta: Identified base parameters.
        rank: Number of base parameters (structural, from random states).
        condition: Condition number of the column-scaled base regressor of the fit rows.
        condition_with_friction: The same with the friction columns.
        friction_model: The model the identified Friction uses (one for all joints).
        friction_per_joint: Per joint, the best model by BIC among the candidates.
        friction_fits: Per joint, every candidate's :class:`FrictionFit`.
        rms_fit: Inverse-dynamics residual RMS per joint on the fit rows [N·m].
        rms_holdout: The same on the holdout rows [N·m] (NaN without holdout).
        rms_fit_nominal: The nominal model's residual RMS on the fit rows [N·m].
        rms_holdout_nominal: The nominal model's on the holdout rows [N·m].
        rms_fit_unconstrained: Residual RMS of the unconstrained (not physically consistent)
            least squares on the fit rows [N·m].
        sigma: Per-joint weights used (1 / sigma) [N·m].
        t_split: Time where the holdout part starts [s].
        fit: The prepared fit rows.
        holdout: The prepared holdout rows (None without holdout).
        warnings: Notes on the fit (projection, regularization, friction choice, samples).
        seconds: Wall time per stage [s].
    """

    model: RobotModel
    urdf_xml: str
    theta: np.ndarray
    theta_nominal: np.ndarray
    base_names: List[str]
    base_theta: np.ndarray
    rank: int
    condition: float
    condition_with_friction: float
    friction_model: str
    friction_per_joint: List[str]
    friction_fits: List[Dict[str, FrictionFit]]
    rms_fit: np.ndarray
    rms_holdout: np.ndarray
    rms_fit_nominal: np.ndarray
    rms_holdout_nominal: np.ndarray
    rms_fit_unconstrained: np.ndarray
    sigma: np.ndarray
    t_split: float
    fit: Prepared = field(repr=False)
    holdout: Optional[Prepared] = field(repr=False, default=None)
    warnings: List[str] = field(default_factory=list)
    seconds: Dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        """Return a human-readable report (several lines)."""
        names = self.model.joint_names
        lines = [f'base parameters: {self.rank}, condition number {self.condition:.4g} '
                 f'(with friction {self.condition_with_friction:.4g})',
                 f'friction model: {self.friction_model} (per joint best: '
                 + ', '.join(f'{j} {m}' for j, m in zip(names, self.friction_per_joint)) + ')',
                 'inverse-dynamics residual RMS [N·m]   nominal fit / holdout   identified '
                 'fit / holdout']
        for i, j in enumerate(names):
            lines.append(f'  {j:24s} {self.rms_fit_nominal[i]:10.4g} '
                         f'{self.rms_holdout_nominal[i]:10.4g}   {self.rms_fit[i]:10.4g} '
                         f'{self.rms_holdout[i]:10.4g}')
        lines += [f'warning: {w}' for w in self.warnings]
        return '\n'.join(lines)


def _structural_base(model: RobotModel):
    """Return the structural base parameters of the model (random states)."""
    from .excitation import structural_base
    return structural_base(model, samples=max(30 * model.n + 60, 100), seed=12345)[0]


def _block_columns(blocks: List[np.ndarray], M: int, n: int) -> np.ndarray:
    """Return the stacked (M n, sum k_i) matrix of per-joint column blocks (M, k_i)."""
    widths = [b.shape[1] for b in blocks]
    A = np.zeros((M, n, sum(widths)))
    col = 0
    for i, (b, w) in enumerate(zip(blocks, widths)):
        A[:, i, col:col + w] = b
        col += w
    return A.reshape(M * n, sum(widths))


def _excitation_names(A: np.ndarray, names: List[str], limit: float) -> Tuple[float, List[str]]:
    """Return (condition number, names of the least excited parameters) of scaled columns."""
    norms = np.linalg.norm(A, axis=0)
    unseen = [names[k] for k in np.flatnonzero(norms <= 1e-12 * max(norms.max(), 1e-300))]
    if unseen:
        return math.inf, unseen
    _, s, Vt = np.linalg.svd(A / norms, full_matrices=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    weak = np.flatnonzero(s < s[0] / limit)
    if weak.size == 0:
        weak = np.array([s.size - 1])
    picked: List[str] = []
    for k in weak[::-1]:
        v = np.abs(Vt[k])
        for j in np.argsort(v)[::-1][:3]:
            if v[j] > 0.25 and names[j] not in picked:
                picked.append(names[j])
    return cond, picked


def identify(model: RobotModel, t, q, v, tau, *, holdout: float = 0.3,
             friction_models: Sequence[str] = FRICTION_MODELS, cutoff: float = 20.0,
             max_gap: float = DEFAULT_MAX_GAP, stamps: str = 'auto',
             torque_lag: Optional[float] = None, min_duration: float = 5.0,
             max_condition: float = 1e4, regularization: float = 1.0,
             iterations: int = 2, max_projection: float = 1.5,
             urdf_xml: Optional[str] = None) -> Identification:
    """Identify the inertial parameters and the friction of ``model`` from a recording.

    See the module docstring for the pipeline.

    Args:
        model: The nominal model (its URDF inertias are the start and the regularization's
            reference; its friction is the nominal one for the "before" figures).
        t: Sample stamps [s], (N,).
        q: Joint positions [rad], (N, n).
        v: Measured joint velocities [rad/s], (N, n).
        tau: Joint torques [N·m], (N, n) (zero-order hold over the interval before each).
        holdout: Fraction of the recording's duration kept out of the fit, at its end,
            in [0, 0.9].
        friction_models: Candidate friction models (:data:`.friction.FRICTION_MODELS`).
        cutoff: Filter cut-off fc [Hz].
        max_gap: Longest gap bridged [s].
        stamps: ``'auto'``, ``'grid'`` or ``'exact'`` (:func:`prepare`).
        torque_lag: Delay of the torque samples [s] (default half a period).
        min_duration: Shortest fit part accepted [s].
        max_condition: Largest accepted condition number of the column-scaled base regressor
            with the friction columns.
        regularization: gamma, the weight of the pull toward the URDF values (module
            docstring, 7), > 0.
        iterations: Alternations of the friction and the rigid-body fits, >= 1.
        max_projection: Largest accepted ratio of the physically consistent fit's weighted
            residual RMS to the unconstrained one (beyond: no feasible fit).
        urdf_xml: The nominal URDF text (default ``model.urdf_xml``).

    Returns:
        The :class:`Identification`.

    Raises:
        ParameterError: On malformed arrays or options.
        IdentificationError: If the recording is too short, does not excite the parameters,
            or admits no physically consistent fit (one-line reason).
    """
    clock = time.perf_counter()
    seconds: Dict[str, float] = {}
    t, q, v, tau = _check_arrays(t, q, v, tau)
    n = model.n
    if q.shape[1] != n:
        raise ParameterError('q', q.shape, f'{n} columns (the model\'s joints)')
    if not (math.isfinite(holdout) and 0 <= holdout <= 0.9):
        raise ParameterError('holdout', holdout, 'a fraction in [0, 0.9]')
    models = list(friction_models)
    if not models or any(m not in FRICTION_MODELS for m in models) or \
            len(set(models)) != len(models):
        raise ParameterError('friction_models', friction_models,
                             f'distinct names among {list(FRICTION_MODELS)}')
    for name, value, low in (('max_condition', max_condition, 1.0),
                             ('max_projection', max_projection, 1.0),
                             ('min_duration', min_duration, 0.0)):
        if not (math.isfinite(value) and value >= low):
            raise ParameterError(name, value, f'a number >= {low:g}')
    if not (math.isfinite(regularization) and regularization > 0):
        raise ParameterError('regularization', regularization, 'a weight > 0')
    if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
        raise ParameterError('iterations', iterations, 'an integer >= 1')
    urdf_xml = model.urdf_xml if urdf_xml is None else urdf_xml

    # 1-3: split and prepare.
    t_split = float(t[0] + (1.0 - holdout) * (t[-1] - t[0]))
    fit_mask = t < t_split if holdout > 0 else np.ones(t.size, dtype=bool)
    options = dict(cutoff=cutoff, max_gap=max_gap, stamps=stamps, torque_lag=torque_lag)
    if np.count_nonzero(fit_mask) < 4:
        raise IdentificationError(f'recording too short: {t.size} samples over '
                                  f'{t[-1] - t[0]:.3g} s')
    fit = prepare(t[fit_mask], q[fit_mask], v[fit_mask], tau[fit_mask], **options)
    hold = None
    if holdout > 0 and np.count_nonzero(~fit_mask) >= 4:
        hold = prepare(t[~fit_mask], q[~fit_mask], v[~fit_mask], tau[~fit_mask], **options)
    seconds['prepare'] = time.perf_counter() - clock

    # 4: excitation.
    clock = time.perf_counter()
    base = _structural_base(model)
    full_names = parameter_names(model)
    base_names = base.names(full_names)
    friction_names = [f'{j}.{c}' for j in model.joint_names
                      for c in LINEAR_COEFFICIENTS['coulomb_viscous']]
    p_friction = 3 * n
    needed = 5 * (base.rank + p_friction)
    if fit.rows * n < needed or fit.duration < min_duration:
        raise IdentificationError(
            f'recording too short: the fit part has {fit.duration:.3g} s of usable samples '
            f'({fit.rows} rows after filtering and decimation); need {min_duration:g} s and '
            f'{int(math.ceil(needed / n))} rows for {base.rank} base and {p_friction} '
            'friction parameters')
    W_fit = base.regressor(joint_torque_regressor(model, fit.q, fit.v, fit.a))
    datas = [_FrictionData(fit, i) for i in range(n)]
    blocks = [d.columns('coulomb_viscous', (0.01,)) for d in datas]
    A0 = np.hstack([W_fit, _block_columns(blocks, fit.rows, n)])
    cond_all, weak = _excitation_names(A0, base_names + friction_names, max_condition)
    del A0
    condition = condition_number(W_fit)
    if not cond_all <= max_condition:
        what = 'does not excite' if not math.isfinite(cond_all) else 'excites too weakly'
        shown = [w.split(' ')[0] + (' (regrouped)' if ' ' in w else '') for w in weak[:8]]
        raise IdentificationError(
            f'the recording {what} the parameters (condition number {cond_all:.3g} > '
            f'{max_condition:g}); least excited: {", ".join(shown)}'
            + (f' and {len(weak) - len(shown)} more' if len(weak) > len(shown) else ''))
    seconds['regressor'] = time.perf_counter() - clock

    # 5-6: alternate friction and weighted least squares (unconstrained).
    clock = time.perf_counter()
    normal = _NormalEquations(W_fit, fit.tau)
    n_eff = max(fit.rows * min(1.0, 2.0 * fit.cutoff * fit.period * _stride_of(fit)), 10.0)
    sigma = normal.joint_rms(blocks, normal.solve(blocks, np.ones(n)))
    fits_prev = None
    for _ in range(int(iterations)):
        projection = _Projection(normal, sigma, blocks)
        robot_model, choices, fits_prev = _choose_friction(projection, datas, models, n_eff,
                                                           fits_prev)
        blocks = list(projection.blocks)
        sigma = normal.joint_rms(blocks, normal.solve(blocks, sigma))
    seconds['friction'] = time.perf_counter() - clock

    # 7: physically consistent fit, with an active set on the friction bounds (the bounded
    # coefficients are >= 0: one that would go negative is held at 0, its column dropped).
    clock = time.perf_counter()
    T = np.zeros((base.rank, 10 * n))
    T[np.arange(base.rank), base.independent] = 1.0
    T[:, base.dependent] = base.K
    theta0 = model_parameters(model)
    psi0 = parameters_to_log_cholesky(theta0.reshape(n, 10)).ravel()
    G = _regularization(theta0, T, regularization)
    bounded = np.isfinite(np.concatenate([_lower_bounds(c.fit.model) for c in choices]))
    free = np.ones(bounded.size, dtype=bool)
    psi = psi0
    slow = False
    for _ in range(bounded.size + 1):
        R11, R12, R22, z1, z2, rest = normal.factor(blocks, sigma, free)
        psi, status, message = _physical_fit(R22 @ T, z2, psi, theta0, G, regularization, n)
        if status < 0:
            raise IdentificationError(f'no physically consistent fit: {message}')
        slow = status == 0
        theta = log_cholesky_to_parameters(psi.reshape(n, 10))[0].ravel()
        c = np.zeros(free.size)
        c[free] = solve_upper(R11, z1 - R12 @ (T @ theta))
        negative = bounded & free & (c < 0)
        if not negative.any():
            break
        free &= ~negative
    c[~free] = 0.0
    seconds['physical'] = time.perf_counter() - clock

    clock = time.perf_counter()
    x_phys = np.concatenate([c, base.base(theta)])
    x_ols = normal.solve(blocks, sigma, free)
    data_rss = normal.weighted_rss(blocks, sigma, x_phys)
    ols_rss = normal.weighted_rss(blocks, sigma, x_ols)
    ratio = math.sqrt(data_rss / max(ols_rss, 1e-300))
    warnings: List[str] = []
    if ratio > max_projection:
        raise IdentificationError(
            f'no physically consistent fit: its weighted residual is {ratio:.3g} x that of '
            'the unconstrained least squares (contact in the recording, or a wrong model '
            'structure?)')
    if ratio > 1.01:
        warnings.append(f'the physically consistent fit has a weighted residual RMS '
                        f'{100 * (ratio - 1):.3g} % above the unconstrained least squares: '
                        'the data pull some base parameters outside the physical set '
                        '(projected)')
    if slow:
        warnings.append(f'the physically consistent fit stopped at its evaluation limit '
                        f'({PHYSICAL_MAX_NFEV}) still improving: an optimum near the boundary of '
                        'the physical set (a nearly degenerate body), approached slowly. The '
                        'model written is physically consistent: use it if its holdout '
                        'residual above beats the nominal one; else record a longer or richer '
                        'excitation (excite --period, --harmonics) and identify again')
    if not free.all():
        names = [f'{j}.{k}' for j, ch in zip(model.joint_names, choices)
                 for k in LINEAR_COEFFICIENTS[ch.fit.model]]
        warnings.append('friction coefficients held at their bound 0: '
                        + ', '.join(nm for nm, f in zip(names, free) if not f))

    # The identified model and its URDF.
    col = 0
    for choice in choices:
        k = len(choice.fit.linear)
        choice.fit.linear = c[col:col + k].copy()
        col += k
    friction = _robot_friction(choices, robot_model)
    identified = set_model_parameters(model, theta)
    identified.friction = friction
    text = urdf_with_inertials(urdf_xml, identified, body_inertias(identified))
    identified.urdf_xml = text

    # Figures: inverse-dynamics residuals of the nominal and the identified model.
    def id_rms(prep: Optional[Prepared], W: Optional[np.ndarray], th: np.ndarray,
               fr: Friction) -> np.ndarray:
        if prep is None or prep.rows == 0:
            return np.full(n, np.nan)
        pred = (W @ base.base(th)).reshape(prep.rows, n) + prep.filtered(fr.torque)
        return np.sqrt(np.mean((prep.tau - pred) ** 2, axis=0))

    W_hold = (base.regressor(joint_torque_regressor(model, hold.q, hold.v, hold.a))
              if hold is not None and hold.rows else None)
    result = Identification(
        model=identified, urdf_xml=text, theta=theta, theta_nominal=theta0,
        base_names=base_names, base_theta=base.base(theta), rank=base.rank,
        condition=condition, condition_with_friction=cond_all, friction_model=robot_model,
        friction_per_joint=[min(f.values(), key=lambda ff: ff.bic).model for f in fits_prev],
        friction_fits=fits_prev, rms_fit=id_rms(fit, W_fit, theta, friction),
        rms_holdout=id_rms(hold, W_hold, theta, friction),
        rms_fit_nominal=id_rms(fit, W_fit, theta0, model.friction),
        rms_holdout_nominal=id_rms(hold, W_hold, theta0, model.friction),
        rms_fit_unconstrained=normal.joint_rms(blocks, x_ols), sigma=sigma, t_split=t_split,
        fit=fit, holdout=hold, warnings=warnings, seconds=seconds)
    unseen = 10 * n - base.rank
    warnings.append(f'{unseen} of the {10 * n} inertial parameter directions do not act on '
                    'the joint torques; they stay at the URDF values (regularization)')
    warnings += friction_notes(model.joint_names, result.friction_per_joint,
                               [choice.fit.model for choice in choices], robot_model)
    if fit.stamp_mode == 'exact' and stamps == 'auto':
        warnings.append('the stamps are not a regular clock\'s ticks (one is h/2 or more off '
                        'the fitted grid): read as the exact sample times')
    elif fit.stamp_mode == 'grid' and fit.stamp_error > 0.01 * fit.period:
        warnings.append(f'the stamps jitter by {fit.stamp_error * 1e3:.3g} ms RMS around a '
                        f'regular {fit.period * 1e3:.6g} ms clock: read as its ticks')
    for prep, label in ((fit, 'fit'), (hold, 'holdout')):
        if prep is not None and (prep.gaps or prep.splits or prep.discarded):
            warnings.append(f'{label} part: {prep.gaps} gaps bridged ({prep.missing} grid '
                            f'points filled), {prep.splits} longer gaps split it, '
                            f'{prep.discarded} samples in too short segments unused')
    seconds['report'] = time.perf_counter() - clock
    return result


def friction_notes(joints: Sequence[str], best: Sequence[str], fitted: Sequence[str],
                   robot_model: str) -> List[str]:
    """Return the notes on joints whose best friction model is not the one written.

    The params file has one friction model for every joint (``robot_model``). A joint's own fit
    (``fitted``) is written in that model's form: a Coulomb-viscous fit in a sigmoid model as
    phi1 = 2 F_c, phi2 = 2 / epsilon, phi3 = 0 (the same curve, Gaz et al. 2019's sigmoid
    reducing to F_c tanh(q_dot / epsilon) + F_v q_dot). ``best`` is each joint's best model by
    BIC on its own.
    """
    notes = []
    for joint, own, used in zip(joints, best, fitted):
        if own == robot_model:
            continue
        form = ('' if used == robot_model else
                f'; its {used} fit is written in {robot_model} form (the same curve)')
        notes.append(f'{joint}: {own} fits this joint best on its own, but the params file '
                     f'has one friction model for every joint: {robot_model}{form}')
    return notes


def _stride_of(prepared: Prepared) -> int:
    """Return the grid stride between consecutive rows of a segment."""
    for seg in prepared.segments:
        if len(seg.keep) > 1:
            return int(np.min(np.diff(seg.keep)))
    return 1


def solve_upper(R: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve R x = b for upper-triangular R (least squares if R is singular)."""
    from scipy.linalg import solve_triangular
    if R.size == 0:
        return np.zeros(0)
    try:
        x = solve_triangular(R, b)
        if np.all(np.isfinite(x)):
            return x
    except (ValueError, np.linalg.LinAlgError):
        pass
    return np.linalg.lstsq(R, b, rcond=None)[0]


class _NormalEquations:
    """Weighted least squares of ``F(tau) = W_b theta_b + Phi c`` through normal equations.

    The per-joint Gram matrices of the rigid-body columns are formed once; the friction
    blocks (one per joint, a few columns) change with the friction iterations. Unknowns are
    ordered [c (joint by joint); theta_b]. The normal matrix is solved and factored with its
    columns scaled to unit diagonal (condition number of the scaled regressor squared: about
    1e4-1e6 here, far from double precision's limit).
    """

    def __init__(self, W: np.ndarray, tau: np.ndarray) -> None:
        M, n = tau.shape
        self.M, self.n = M, n
        self.p = W.shape[1]
        self.W = W.reshape(M, n, self.p)
        self.tau = tau
        self.WW = np.stack([self.W[:, i].T @ self.W[:, i] for i in range(n)])
        self.Wy = np.stack([self.W[:, i].T @ tau[:, i] for i in range(n)])
        self.yy = np.einsum('mi,mi->i', tau, tau)

    def rigid(self, x: np.ndarray) -> np.ndarray:
        """Return the rigid-body torque (M, n) of the solution x = [c; theta_b]."""
        return np.einsum('mip,p->mi', self.W, x[x.size - self.p:])

    def _system(self, blocks: List[np.ndarray], sigma: np.ndarray):
        """Return (N, g, b^T b) of the weighted problem, unknowns [c; theta_b]."""
        widths = [b.shape[1] for b in blocks]
        m_c = sum(widths)
        N = np.zeros((m_c + self.p, m_c + self.p))
        g = np.zeros(m_c + self.p)
        w2 = 1.0 / sigma ** 2
        col = 0
        for i, (B, k) in enumerate(zip(blocks, widths)):
            Wi = self.W[:, i]
            sl = slice(col, col + k)
            N[sl, sl] = w2[i] * (B.T @ B)
            cross = w2[i] * (B.T @ Wi)
            N[sl, m_c:] = cross
            N[m_c:, sl] = cross.T
            g[sl] = w2[i] * (B.T @ self.tau[:, i])
            col += k
        N[m_c:, m_c:] = np.einsum('i,ipq->pq', w2, self.WW)
        g[m_c:] = w2 @ self.Wy
        return N, g, float(w2 @ self.yy), m_c

    def solve(self, blocks: List[np.ndarray], sigma: np.ndarray,
              free: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the weighted least-squares solution [c; theta_b] (held c at 0)."""
        N, g, _, m_c = self._system(blocks, sigma)
        keep = np.ones(N.shape[0], dtype=bool)
        if free is not None:
            keep[:m_c] = free
        d = 1.0 / np.sqrt(np.maximum(np.diag(N)[keep], 1e-300))
        Ns = N[np.ix_(keep, keep)] * d[:, None] * d[None, :]
        x = np.zeros(N.shape[0])
        x[keep] = d * np.linalg.lstsq(Ns, d * g[keep], rcond=1e-13)[0]
        return x

    def factor(self, blocks: List[np.ndarray], sigma: np.ndarray, free: np.ndarray):
        """Return R11, R12, R22, z1, z2 and the rest with ||A x - b||^2 = ||R x - z||^2 + rest.

        R is the Cholesky factor (upper) of the normal matrix of the free columns, ordered
        [c_free; theta_b]; R11 is the c block, R22 the theta_b block.
        """
        N, g, bb, m_c = self._system(blocks, sigma)
        keep = np.concatenate([free, np.ones(self.p, dtype=bool)])
        N, g = N[np.ix_(keep, keep)], g[keep]
        k = int(np.count_nonzero(free))
        d = 1.0 / np.sqrt(np.maximum(np.diag(N), 1e-300))
        Ns = N * d[:, None] * d[None, :]
        try:
            L = np.linalg.cholesky(Ns)
        except np.linalg.LinAlgError:
            L = np.linalg.cholesky(Ns + 1e-12 * np.eye(Ns.shape[0]))
        R = (L / d[:, None]).T                 # N = R^T R, R upper triangular
        from scipy.linalg import solve_triangular
        z = solve_triangular(R.T, g, lower=True)
        return R[:k, :k], R[:k, k:], R[k:, k:], z[:k], z[k:], bb - float(z @ z)

    def weighted_rss(self, blocks: List[np.ndarray], sigma: np.ndarray,
                     x: np.ndarray) -> float:
        """Return the weighted residual sum of squares of x = [c; theta_b]."""
        return float(np.sum(self.joint_rms(blocks, x) ** 2 * self.M / sigma ** 2))

    def joint_rms(self, blocks: List[np.ndarray], x: np.ndarray) -> np.ndarray:
        """Return the residual RMS per joint of x = [c; theta_b] [N·m]."""
        theta = x[x.size - self.p:]
        out = np.zeros(self.n)
        col = 0
        for i, B in enumerate(blocks):
            k = B.shape[1]
            r = self.tau[:, i] - self.W[:, i] @ theta - B @ x[col:col + k]
            out[i] = math.sqrt(float(r @ r) / self.M)
            col += k
        return np.maximum(out, 1e-9)


# --- observers on a recording ----------------------------------------------------------------


@dataclass
class ObserverResidual:
    """The disturbance an observer estimates on a contact-free recording ("phantom torque").

    Attributes:
        observer: The observer's registry name.
        rms: RMS of tau_hat_d per joint over the selected samples [N·m].
        max: Largest |tau_hat_d| per joint over them [N·m].
        samples: Number of selected samples.
        resets: Re-initialisations of the observer (the first sample and gaps > max_gap).
        tau_hat: The estimate at every sample [N·m], (N, n).
    """

    observer: str
    rms: np.ndarray
    max: np.ndarray
    samples: int
    resets: int
    tau_hat: np.ndarray = field(repr=False)


def observer_residual(model: RobotModel, t, q, v, tau, observer: str = 'gmo', *,
                      t_from: Optional[float] = None, max_gap: float = DEFAULT_MAX_GAP,
                      rate_hz: Optional[float] = None, **gains) -> ObserverResidual:
    """Run an observer over a recording and return the RMS and max of its estimate.

    On contact-free data the true disturbance is zero, so the estimate is the model error the
    observer sees. The observer runs over every sample (the rules of
    :class:`.estimation.EstimationStream`: the step is the stamp difference, an integer
    number of nominal periods when the stamps lie on the grid; a gap longer than
    ``max_gap`` re-initialises it, a shorter one is bridged with the sample's torque held);
    the figures cover the samples with ``t >= t_from``.

    Args:
        model: The model the observer uses (copied).
        t: Sample stamps [s], (N,).
        q: Joint positions [rad], (N, n).
        v: Joint velocities [rad/s], (N, n).
        tau: Joint torques [N·m], (N, n).
        observer: Registry name (:data:`.observers.OBSERVERS`).
        t_from: First time counted [s]; default the first sample.
        max_gap: Longest gap bridged [s].
        rate_hz: Nominal sample rate [Hz] (the stream's ``rate_hz``); default the inverse
            of the median stamp step.
        **gains: The observer's gains (e.g. ``K0=100``).

    Returns:
        The :class:`ObserverResidual`.

    Raises:
        ParameterError: On malformed arrays, an unknown observer or invalid gains.
    """
    from .observers import make_observer
    t, q, v, tau = _check_arrays(t, q, v, tau)
    if q.shape[1] != model.n:
        raise ParameterError('q', q.shape, f'{model.n} columns (the model\'s joints)')
    obs = make_observer(observer, model.copy(), **gains)
    if rate_hz is None:
        period = float(np.median(np.diff(t)))
    elif math.isfinite(rate_hz) and rate_hz > 0:
        period = 1.0 / float(rate_hz)
    else:
        raise ParameterError('rate_hz', rate_hz, 'a rate > 0 [Hz]')
    period_ns = int(round(period * 1e9))
    ns = np.round(t * 1e9).astype(np.int64)
    out = np.zeros_like(q)
    resets = 0
    last = None
    for k in range(t.size):
        if last is not None and ns[k] - last > int(round(max_gap * 1e9)):
            last = None
        if last is None:
            obs.reset(q[k], v[k])
            resets += 1
        else:
            periods = (ns[k] - last) / period_ns
            h = (round(periods) * period if abs(periods - round(periods)) < 1e-6
                 else (ns[k] - last) / 1e9)
            obs.update(q[k], v[k], tau[k], h)
        last = ns[k]
        out[k] = obs.tau_d_hat
    sel = t >= (t[0] if t_from is None else t_from)
    if not np.any(sel):
        raise ParameterError('t_from', t_from, f'a time <= the last sample {t[-1]:g} s')
    est = out[sel]
    return ObserverResidual(observer, np.sqrt(np.mean(est ** 2, axis=0)),
                            np.max(np.abs(est), axis=0), int(np.count_nonzero(sel)), resets,
                            out)
