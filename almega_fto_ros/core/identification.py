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
prepared rows, the normal equations, the variable projection); natural cuts, if wanted, are
the friction search (``_FrictionData`` ... ``_choose_friction``) and the log-Cholesky
parametrization (``pseudo_inertia`` ... ``physical_consistency``) into modules of their own.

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
from .model import RobotModel
from .regressor import (condition_number, joint_torque_regressor, model_parameters,
                        parameter_names, set_model_parameters)
from .urdf_io import body_inertias, urdf_with_inertials


#: Stamp interpretations of :func:`prepare`.
STAMP_MODES = ('auto', 'grid', 'exact')
#: Linear coefficients of each friction model, in basis-column order.
LINEAR_COEFFICIENTS = {
    'coulomb_viscous': ('coulomb', 'viscous', 'offset'),
    'stribeck': ('coulomb', 'static', 'viscous', 'offset'),
    'sigmoid': ('phi1', 'viscous', 'offset'),
}
#: Nonlinear parameters of each friction model.
NONLINEAR_PARAMETERS = {
    'coulomb_viscous': ('epsilon',),
    'stribeck': ('epsilon', 'stribeck_velocity'),
    'sigmoid': ('phi2', 'phi3'),
}
#: Weight of the pull of the log-Cholesky diagonal toward the URDF's, relative to the
#: null-space pull (see :func:`_physical_fit`) [-].
SHAPE_WEIGHT = 1.0
#: Evaluations per chunk, the most in all, and the whitened cost decrease per chunk below
#: which the physically consistent fit counts as converged (see :func:`_physical_fit`).
PHYSICAL_CHUNK = 100
PHYSICAL_MAX_NFEV = 1000
PHYSICAL_COST_TOL = 0.5
#: Search range of the smooth-sign velocity scale eps [rad/s].
EPSILON_RANGE = (1e-4, 1.0)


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


# --- physically consistent parametrization ---------------------------------------------------


def pseudo_inertia(theta) -> np.ndarray:
    """Return the 4x4 pseudo-inertias J of bodies with dynamic parameters ``theta``.

    Args:
        theta: (..., 10) in Pinocchio's order [m, mc_x, mc_y, mc_z, I_xx, I_xy, I_yy, I_xz,
            I_yz, I_zz] (inertia about the frame origin).

    Returns:
        J = [[1/2 tr(I) 1 - I, m c], [m c^T, m]], shape (..., 4, 4) [kg, kg·m, kg·m²].
    """
    theta = np.asarray(theta, dtype=float)
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = np.moveaxis(theta, -1, 0)
    half = 0.5 * (ixx + iyy + izz)
    J = np.zeros(theta.shape[:-1] + (4, 4))
    J[..., 0, 0] = half - ixx
    J[..., 1, 1] = half - iyy
    J[..., 2, 2] = half - izz
    J[..., 0, 1] = J[..., 1, 0] = -ixy
    J[..., 0, 2] = J[..., 2, 0] = -ixz
    J[..., 1, 2] = J[..., 2, 1] = -iyz
    J[..., 0, 3] = J[..., 3, 0] = hx
    J[..., 1, 3] = J[..., 3, 1] = hy
    J[..., 2, 3] = J[..., 3, 2] = hz
    J[..., 3, 3] = m
    return J


def parameters_of_pseudo_inertia(J) -> np.ndarray:
    """Return the dynamic parameters (..., 10) of pseudo-inertias J (..., 4, 4) (inverse map).

    Linear in J: m = J33, m c = J[:3, 3], I = tr(Sigma) 1 - Sigma with Sigma = J[:3, :3].
    """
    J = np.asarray(J, dtype=float)
    s00, s11, s22 = J[..., 0, 0], J[..., 1, 1], J[..., 2, 2]
    return np.stack([J[..., 3, 3], J[..., 0, 3], J[..., 1, 3], J[..., 2, 3],
                     s11 + s22, -J[..., 0, 1], s00 + s22, -J[..., 0, 2], -J[..., 1, 2],
                     s00 + s11], axis=-1)


def log_cholesky_to_parameters(psi) -> Tuple[np.ndarray, np.ndarray]:
    """Return the dynamic parameters of log-Cholesky coordinates and their Jacobian.

    Args:
        psi: (nb, 10): (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3) per body (module
            docstring, 7).

    Returns:
        ``(theta (nb, 10), dtheta (nb, 10, 10))`` with ``dtheta[b, k, l] = d theta_l /
        d psi_k`` of body b.
    """
    psi = np.atleast_2d(np.asarray(psi, dtype=float))
    nb = psi.shape[0]
    a = np.exp(psi[:, 0])
    e = np.exp(psi[:, 1:4])
    U = np.zeros((nb, 4, 4))
    U[:, 0, 0], U[:, 1, 1], U[:, 2, 2], U[:, 3, 3] = e[:, 0], e[:, 1], e[:, 2], 1.0
    U[:, 0, 1], U[:, 1, 2], U[:, 0, 2] = psi[:, 4], psi[:, 5], psi[:, 6]
    U[:, 0, 3], U[:, 1, 3], U[:, 2, 3] = psi[:, 7], psi[:, 8], psi[:, 9]
    U *= a[:, None, None]
    J = U @ np.swapaxes(U, 1, 2)
    dU = np.zeros((nb, 10, 4, 4))
    dU[:, 0] = U
    for k, (r, c) in enumerate(((0, 0), (1, 1), (2, 2)), start=1):
        dU[:, k, r, c] = a * e[:, k - 1]
    for k, (r, c) in enumerate(((0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)), start=4):
        dU[:, k, r, c] = a
    dJ = dU @ np.swapaxes(U, 1, 2)[:, None] + U[:, None] @ np.swapaxes(dU, 2, 3)
    return parameters_of_pseudo_inertia(J), parameters_of_pseudo_inertia(dJ)


def parameters_to_log_cholesky(theta, floor: float = 1e-9) -> np.ndarray:
    """Return log-Cholesky coordinates (nb, 10) of bodies ``theta`` (nb, 10).

    A body whose pseudo-inertia is not positive definite (a point mass, a massless body, an
    unphysical URDF entry) is first moved to the nearest one with eigenvalues at least
    ``floor`` times the largest (and at least 1e-12).
    """
    J = pseudo_inertia(np.atleast_2d(theta))
    out = np.zeros((J.shape[0], 10))
    flip = np.eye(4)[::-1]
    for b, Jb in enumerate(J):
        w, V = np.linalg.eigh(0.5 * (Jb + Jb.T))
        low = max(floor * max(w.max(), 0.0), 1e-12)
        if w.min() < low:
            Jb = (V * np.maximum(w, low)) @ V.T
        L = np.linalg.cholesky(flip @ Jb @ flip)
        U = flip @ L @ flip
        scale = U[3, 3]
        Vn = U / scale
        out[b] = [math.log(scale), math.log(Vn[0, 0]), math.log(Vn[1, 1]), math.log(Vn[2, 2]),
                  Vn[0, 1], Vn[1, 2], Vn[0, 2], Vn[0, 3], Vn[1, 3], Vn[2, 3]]
    return out


def physical_consistency(theta) -> np.ndarray:
    """Return, per body, (mass, smallest principal moment about the COM, triangle margin).

    The triangle margin is ``min_i (sum of the other two principal moments - I_i)``; a body
    is physically consistent when all three figures are > 0 (>= 0 for a thin body).

    Args:
        theta: (10 n,) or (n, 10) dynamic parameters.

    Returns:
        (n, 3) [kg, kg·m², kg·m²].
    """
    theta = np.asarray(theta, dtype=float).reshape(-1, 10)
    out = np.zeros((theta.shape[0], 3))
    for b, p in enumerate(theta):
        m = p[0]
        c = p[1:4] / m if m != 0 else np.zeros(3)
        I0 = np.array([[p[4], p[5], p[7]], [p[5], p[6], p[8]], [p[7], p[8], p[9]]])
        Ic = I0 - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
        moments = np.linalg.eigvalsh(Ic)
        out[b] = [m, moments.min(), (moments.sum() - 2.0 * moments).min()]
    return out


# --- friction columns ------------------------------------------------------------------------


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """Return 1 / (1 + exp(-x)) without overflow warnings."""
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def friction_columns(model_name: str, v: np.ndarray, params: Sequence[float]) -> np.ndarray:
    """Return the friction regressor of one joint: tau_f = columns @ linear coefficients.

    Args:
        model_name: One of :data:`.friction.FRICTION_MODELS`.
        v: Joint velocity [rad/s], (L,).
        params: The nonlinear parameters (:data:`NONLINEAR_PARAMETERS` order).

    Returns:
        (L, k) columns in the order of :data:`LINEAR_COEFFICIENTS`.
    """
    one = np.ones_like(v)
    if model_name == 'coulomb_viscous':
        return np.stack([np.tanh(v / params[0]), v, one], axis=-1)
    if model_name == 'stribeck':
        sign = np.tanh(v / params[0])
        e = np.exp(-(v / params[1]) ** 2)
        return np.stack([sign * (1.0 - e), sign * e, v, one], axis=-1)
    phi2, phi3 = params
    return np.stack([_sigmoid(phi2 * (v + phi3)) - _sigmoid(phi2 * phi3), v, one], axis=-1)


def _lower_bounds(model_name: str) -> np.ndarray:
    """Return the lower bounds of a model's linear coefficients (the offset is free)."""
    return np.array([-np.inf if c == 'offset' else 0.0
                     for c in LINEAR_COEFFICIENTS[model_name]])


@dataclass
class FrictionFit:
    """One friction model fitted to one joint.

    Attributes:
        model: The friction model name.
        linear: Linear coefficients (:data:`LINEAR_COEFFICIENTS` order).
        nonlinear: Nonlinear parameters (:data:`NONLINEAR_PARAMETERS` order).
        rss: The joint's residual sum of squares over the fit rows [N²·m²].
        bic: Bayesian information criterion (module docstring, 6).
    """

    model: str
    linear: np.ndarray
    nonlinear: np.ndarray
    rss: float
    bic: float


def _parameter_count(model_name: str) -> int:
    """Return the number of friction parameters of a model (linear and nonlinear)."""
    return len(LINEAR_COEFFICIENTS[model_name]) + len(NONLINEAR_PARAMETERS[model_name])


def _bic(rss: float, n_eff: float, k: int) -> float:
    """Return n_eff ln(rss / n_eff) + k ln(n_eff)."""
    return n_eff * math.log(max(rss, 1e-300) / n_eff) + k * math.log(n_eff)


class _FrictionData:
    """One joint's friction data: its velocity per segment, filtered fixed columns."""

    def __init__(self, prepared: Prepared, joint: int) -> None:
        self.prepared = prepared
        self.joint = joint
        # The v column does not depend on the nonlinear parameters (the constant column is
        # its own zero-phase filtered version: unit DC gain, odd padding).
        self.v = prepared.filtered(lambda v: v[:, joint])
        self.ones = np.ones(prepared.rows)

    def columns(self, model_name: str, params: Sequence[float]) -> np.ndarray:
        """Return the filtered friction columns at the rows, (M, k)."""
        j = self.joint
        if model_name == 'stribeck':
            varying = self.prepared.filtered(
                lambda v: friction_columns(model_name, v[:, j], params)[:, :2])
            return np.column_stack([varying, self.v, self.ones])
        first = self.prepared.filtered(
            lambda v: friction_columns(model_name, v[:, j], params)[:, 0])
        return np.column_stack([first, self.v, self.ones])


class _Projection:
    """Variable projection: the weighted RSS of the whole linear least squares.

    For given friction blocks (one per joint), the rigid-body base parameters and every
    friction coefficient are eliminated by the weighted least squares (unconstrained), so a
    joint's nonlinear friction parameters are searched against the full model, not against a
    residual that earlier iterations biased.
    """

    def __init__(self, normal: '_NormalEquations', sigma: np.ndarray,
                 blocks: List[np.ndarray]) -> None:
        self.normal = normal
        self.w2 = 1.0 / sigma ** 2
        self.NWW = np.einsum('i,ipq->pq', self.w2, normal.WW)
        self.gW = self.w2 @ normal.Wy
        self.bb = float(self.w2 @ normal.yy)
        self.blocks = list(blocks)
        self.parts = [self._part(i, B) for i, B in enumerate(blocks)]

    def _part(self, i: int, B: np.ndarray):
        """Return joint i's weighted products (B^T B, B^T W_i, B^T y_i)."""
        w = self.w2[i]
        return (w * (B.T @ B), w * (B.T @ self.normal.W[:, i]),
                w * (B.T @ self.normal.tau[:, i]))

    def set(self, i: int, B: np.ndarray) -> None:
        """Make B joint i's friction block."""
        self.blocks[i] = B
        self.parts[i] = self._part(i, B)

    def solve(self, parts=None) -> Tuple[float, np.ndarray]:
        """Return (weighted RSS, x = [c; theta_b]) for the blocks' products ``parts``."""
        parts = self.parts if parts is None else parts
        widths = [p[0].shape[0] for p in parts]
        m_c, p = sum(widths), self.NWW.shape[0]
        N = np.zeros((m_c + p, m_c + p))
        g = np.zeros(m_c + p)
        col = 0
        for (BB, BW, By), k in zip(parts, widths):
            sl = slice(col, col + k)
            N[sl, sl] = BB
            N[sl, m_c:] = BW
            N[m_c:, sl] = BW.T
            g[sl] = By
            col += k
        N[m_c:, m_c:] = self.NWW
        g[m_c:] = self.gW
        d = 1.0 / np.sqrt(np.maximum(np.diag(N), 1e-300))
        Ns = N * d[:, None] * d[None, :]
        try:
            from scipy.linalg import cho_factor, cho_solve
            x = d * cho_solve(cho_factor(Ns), d * g)
        except np.linalg.LinAlgError:
            x = d * np.linalg.lstsq(Ns, d * g, rcond=1e-13)[0]
        return max(self.bb - float(g @ x), 0.0), x

    def trial(self, i: int, B: np.ndarray) -> Tuple[float, np.ndarray]:
        """Return :meth:`solve` with joint i's block replaced by B (not kept)."""
        parts = list(self.parts)
        parts[i] = self._part(i, B)
        return self.solve(parts)

    def joint_fit(self, i: int, B: np.ndarray, x: np.ndarray) -> Tuple[np.ndarray, float]:
        """Return joint i's coefficients and unweighted RSS in solution x (block B at i)."""
        widths = [b.shape[1] for b in self.blocks]
        widths[i] = B.shape[1]
        start = sum(widths[:i])
        c = x[start:start + B.shape[1]]
        theta = x[sum(widths):]
        r = self.normal.tau[:, i] - self.normal.W[:, i] @ theta - B @ c
        return c.copy(), float(r @ r)


def _search(cost: Callable[[Tuple[float, ...]], float], model_name: str,
            start: Optional[Tuple[float, ...]]) -> Tuple[float, ...]:
    """Return the nonlinear parameters of least cost: grid then Nelder-Mead, or local.

    Without ``start``: a log-spaced grid (eps or phi2 over the range of
    :data:`EPSILON_RANGE`, v_s from 0.01 to 2 rad/s, phi3 in {-0.05, 0, 0.05} rad/s), then a
    bounded scalar search (eps) or Nelder-Mead (two parameters, in log coordinates and phi3 /
    0.1 rad/s). With ``start`` (a previous iteration's): the local search only.
    """
    from scipy.optimize import minimize, minimize_scalar
    lo_eps, hi_eps = (math.log(e) for e in EPSILON_RANGE)
    if model_name == 'coulomb_viscous':
        if start is None:
            grid = [(e,) for e in np.exp(np.linspace(lo_eps, hi_eps, 9))]
            start, width = min(grid, key=cost), 0.6
        else:
            width = 0.3
        le = math.log(start[0])
        res = minimize_scalar(lambda x: cost((math.exp(x),)), method='bounded',
                              bounds=(max(lo_eps, le - width), min(hi_eps, le + width)),
                              options={'xatol': 0.02})
        return min([start, (math.exp(res.x),)], key=cost)
    if model_name == 'stribeck':
        def to_params(x):
            return (math.exp(min(max(x[0], lo_eps), hi_eps)), math.exp(x[1]))

        def to_x(params):
            return [math.log(params[0]), math.log(params[1])]
        grid = [(e, s) for e in np.exp(np.linspace(lo_eps, hi_eps, 5))
                for s in np.exp(np.linspace(math.log(0.01), math.log(2.0), 6))]
        steps = (0.5, 0.5)
    else:
        def to_params(x):
            return (math.exp(x[0]), x[1] * 0.1)

        def to_x(params):
            return [math.log(params[0]), params[1] / 0.1]
        phi2_grid = np.exp(np.linspace(0.0, math.log(2.0 / EPSILON_RANGE[0]), 8))
        grid = [(p2, p3) for p2 in phi2_grid for p3 in (-0.05, 0.0, 0.05)]
        steps = (0.5, 0.2)
    if start is None:
        start, maxfev = min(grid, key=cost), 80
    else:
        start, maxfev, steps = tuple(start), 30, (0.2, 0.1)
    x0 = to_x(start)
    simplex = [x0, [x0[0] + steps[0], x0[1]], [x0[0], x0[1] + steps[1]]]
    res = minimize(lambda x: cost(to_params(x)), x0, method='Nelder-Mead',
                   options={'maxfev': maxfev, 'xatol': 0.01, 'fatol': 1e-9,
                            'initial_simplex': simplex})
    return min([start, to_params(res.x)], key=cost)


def _fit_joint(projection: _Projection, data: _FrictionData, model_name: str, n_eff: float,
               start: Optional[Sequence[float]] = None) -> FrictionFit:
    """Fit one friction model at one joint against the whole linear model (variable proj.)."""
    i = data.joint
    cache: Dict[Tuple[float, ...], float] = {}

    def cost(params: Tuple[float, ...]) -> float:
        key = tuple(float(p) for p in params)
        if key not in cache:
            cache[key] = projection.trial(i, data.columns(model_name, key))[0]
        return cache[key]

    best = _search(cost, model_name, None if start is None else tuple(start))
    B = data.columns(model_name, best)
    _, x = projection.trial(i, B)
    c, rss = projection.joint_fit(i, B, x)
    return FrictionFit(model_name, c, np.array(best, dtype=float), rss,
                       _bic(rss, n_eff, _parameter_count(model_name)))


@dataclass
class _JointFriction:
    """The friction used at one joint: its fit and the robot-wide model it is written in."""

    fit: FrictionFit
    used_as: str


def _robot_friction(choices: List[_JointFriction], model_name: str) -> Friction:
    """Build the robot's :class:`Friction` (one model) from the per-joint fits."""
    n = len(choices)
    values = {k: np.zeros(n) for k in ('coulomb', 'viscous', 'static', 'phi1', 'phi3',
                                       'offset')}
    values['stribeck_velocity'] = np.full(n, 0.1)
    values['phi2'] = np.ones(n)
    epsilon = None
    for i, choice in enumerate(choices):
        fit = choice.fit
        lin = dict(zip(LINEAR_COEFFICIENTS[fit.model], fit.linear))
        non = dict(zip(NONLINEAR_PARAMETERS[fit.model], fit.nonlinear))
        values['viscous'][i] = lin['viscous']
        values['offset'][i] = lin['offset']
        if model_name == 'sigmoid':
            if fit.model == 'sigmoid':
                values['phi1'][i], values['phi2'][i] = lin['phi1'], non['phi2']
                values['phi3'][i] = non['phi3']
            else:                           # F_c tanh(v / eps), exactly
                values['phi1'][i] = 2.0 * lin['coulomb']
                values['phi2'][i] = 2.0 / non['epsilon']
        else:
            epsilon = non['epsilon']
            values['coulomb'][i] = lin['coulomb']
            if model_name == 'stribeck':
                values['static'][i] = lin['static']
                values['stribeck_velocity'][i] = non['stribeck_velocity']
    return Friction(values['coulomb'], values['viscous'],
                    float(epsilon) if epsilon is not None else 0.01, model_name,
                    static=values['static'], stribeck_velocity=values['stribeck_velocity'],
                    phi1=values['phi1'], phi2=values['phi2'], phi3=values['phi3'],
                    offset=values['offset'])


def _configuration(projection: _Projection, datas: List[_FrictionData],
                   fits: List[FrictionFit], n_eff: float) -> List[FrictionFit]:
    """Set every joint's block to ``fits`` and return them refitted together."""
    blocks = [d.columns(f.model, f.nonlinear) for d, f in zip(datas, fits)]
    for i, B in enumerate(blocks):
        projection.set(i, B)
    _, x = projection.solve()
    out = []
    for i, (B, f) in enumerate(zip(blocks, fits)):
        c, rss = projection.joint_fit(i, B, x)
        out.append(FrictionFit(f.model, c, f.nonlinear.copy(), rss,
                               _bic(rss, n_eff, _parameter_count(f.model))))
    return out


def _common_epsilon(projection: _Projection, datas: List[_FrictionData], model_name: str,
                    fits: List[FrictionFit], n_eff: float) -> List[FrictionFit]:
    """Return the joints' fits of a tanh model with ONE eps for all (Friction holds one).

    The joints' v_s (Stribeck) are kept; eps minimizes the total weighted RSS.
    """
    from scipy.optimize import minimize_scalar

    def at(eps: float) -> List[FrictionFit]:
        return [FrictionFit(model_name, f.linear, np.array((eps,) + tuple(f.nonlinear[1:])),
                            f.rss, f.bic) for f in fits]

    cache: Dict[float, float] = {}

    def total(log_eps: float) -> float:
        if log_eps not in cache:
            blocks = [d.columns(f.model, f.nonlinear)
                      for d, f in zip(datas, at(math.exp(log_eps)))]
            parts = [projection._part(i, B) for i, B in enumerate(blocks)]
            cache[log_eps] = projection.solve(parts)[0]
        return cache[log_eps]

    logs = [math.log(f.nonlinear[0]) for f in fits]
    best = min(sorted(set(logs)), key=total)
    lo, hi = (math.log(e) for e in EPSILON_RANGE)
    res = minimize_scalar(total, method='bounded', bounds=(max(lo, min(logs) - 0.3),
                                                           min(hi, max(logs) + 0.3)),
                          options={'xatol': 0.02})
    if total(res.x) < total(best):
        best = res.x
    return _configuration(projection, datas, at(math.exp(best)), n_eff)


def _choose_friction(projection: _Projection, datas: List[_FrictionData],
                     models: Sequence[str], n_eff: float,
                     previous: Optional[List[Dict[str, FrictionFit]]] = None
                     ) -> Tuple[str, List[_JointFriction], List[Dict[str, FrictionFit]]]:
    """Fit every model at every joint and choose the robot's model (module docstring, 6).

    Joints are fitted one after the other, each against the whole linear model with the
    joints before it at their best fit so far; then each robot-wide model is evaluated with
    every joint at its best representation in it, and the least total BIC wins.

    Args:
        projection: The weighted least squares (its blocks are left at the chosen ones).
        datas: Per joint, its friction data.
        models: The candidate models.
        n_eff: Effective number of independent rows.
        previous: The previous iteration's fits (local searches from them).

    Returns:
        (robot-wide model, per-joint representation, per joint every model's fit).
    """
    fits: List[Dict[str, FrictionFit]] = []
    for i, data in enumerate(datas):
        per = {}
        for m in models:
            start = previous[i][m].nonlinear if previous is not None else None
            per[m] = _fit_joint(projection, data, m, n_eff, start)
        fits.append(per)
        best = min(per.values(), key=lambda f: f.bic)
        projection.set(i, data.columns(best.model, best.nonlinear))
    candidates = {}
    for m in models:
        if m == 'sigmoid':
            chosen = [min([f for f in per.values() if f.model in ('sigmoid', 'coulomb_viscous')],
                          key=lambda f: f.bic) for per in fits]
            chosen = _configuration(projection, datas, chosen, n_eff)
        else:
            chosen = _common_epsilon(projection, datas, m, [per[m] for per in fits], n_eff)
        candidates[m] = chosen
    robot = min(models, key=lambda m: sum(f.bic for f in candidates[m]))
    chosen = _configuration(projection, datas, candidates[robot], n_eff)
    return robot, [_JointFriction(f, robot) for f in chosen], fits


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
                        'the physical set (a nearly degenerate body), approached slowly')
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
    for i, (j, best) in enumerate(zip(model.joint_names, result.friction_per_joint)):
        used = choices[i].fit.model
        if best != used:
            warnings.append(f'{j}: friction model {best} fits best, but the robot\'s model is '
                            f'{robot_model} (one for all joints): {used} used')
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


def _parameter_scales(theta0: np.ndarray) -> np.ndarray:
    """Return the scale of each dynamic parameter: per body m, m L, m L^2 [kg, kg·m, kg·m²].

    m is the larger of the URDF body's mass and the mean body mass (a light URDF body, e.g. a
    flange, may carry a payload of the arm's class), L the larger of 0.05 m, the body's
    centre-of-mass distance and its radius of gyration about the centre of mass.
    """
    theta0 = np.asarray(theta0, dtype=float).reshape(-1, 10)
    mean_mass = max(float(np.mean(theta0[:, 0])), 0.1)
    out = []
    for p in theta0:
        m = max(p[0], mean_mass)
        c = p[1:4] / p[0] if p[0] > 0 else np.zeros(3)
        consistency = physical_consistency(p)[0]
        gyration = math.sqrt(max(consistency[1], 0.0) / m) if p[0] > 0 else 0.0
        length = max(0.05, float(np.linalg.norm(c)), gyration)
        out.append([m] + [m * length] * 3 + [m * length ** 2] * 6)
    return np.concatenate(out)


def _regularization(theta0: np.ndarray, T: np.ndarray, weight: float) -> np.ndarray:
    """Return G with the regularization residual ``G (theta - theta_0)`` (module docstring).

    Rows: an orthonormal basis of the null space of the base map T in scaled coordinates
    (``(theta - theta_0) / scale``, :func:`_parameter_scales`): the directions that do not act
    on the torques, pulled to the URDF values with weight ``sqrt(weight)``; plus every scaled
    parameter with weight ``sqrt(1e-4 weight)``, a faint pull that only matters for directions
    the recording barely excites.
    """
    scale = _parameter_scales(theta0)
    D = np.diag(1.0 / scale)
    Ts = T * scale[None, :]
    _, sv, Vt = np.linalg.svd(Ts)
    rank = int(np.count_nonzero(sv > 1e-10 * sv[0])) if sv.size else 0
    null = Vt[rank:]
    return np.vstack([math.sqrt(weight) * null @ D, math.sqrt(1e-4 * weight) * D])


def _physical_fit(RT: np.ndarray, z: np.ndarray, start: np.ndarray, theta0: np.ndarray,
                  G: np.ndarray, weight: float, n: int) -> Tuple[np.ndarray, int, str]:
    """Solve min ||RT theta(psi) - z||^2 + ||G (theta(psi) - theta_0)||^2 + shape term.

    The shape term is ``SHAPE_WEIGHT weight ||d - d_0||^2`` over the log-Cholesky diagonals
    d of every body.

    Returns:
        (psi (10 n,), least_squares status, message).
    """
    from scipy.optimize import least_squares
    A = np.vstack([RT, G])
    b = np.concatenate([z, G @ theta0])
    n_psi = 10 * n
    psi0 = parameters_to_log_cholesky(theta0.reshape(n, 10)).ravel()
    # The log-Cholesky diagonal d (3 per body) pulled faintly to the URDF's: the optimum
    # stays strictly inside the physical set (module docstring, 7).
    rows = np.array([10 * j + k for j in range(n) for k in (1, 2, 3)])
    shape_weight = math.sqrt(SHAPE_WEIGHT * weight)
    E = np.zeros((rows.size, n_psi))
    E[np.arange(rows.size), rows] = shape_weight

    def residuals(x: np.ndarray) -> np.ndarray:
        theta, _ = log_cholesky_to_parameters(x.reshape(n, 10))
        return np.concatenate([A @ theta.ravel() - b, E @ (x - psi0)])

    def jacobian(x: np.ndarray) -> np.ndarray:
        _, dtheta = log_cholesky_to_parameters(x.reshape(n, 10))
        D = np.zeros((10 * n, n_psi))
        for j in range(n):
            D[10 * j:10 * j + 10, 10 * j:10 * j + 10] = dtheta[j].T
        return np.vstack([A @ D, E])

    # x_scale 1: the coordinates are logs and lengths [m], alike already; the Jacobian's
    # column norms (x_scale='jac') span many decades and slow the trust region down. Near a
    # degenerate body (a URDF inertia close to violating the triangle inequality) the
    # coordinates are stiff and the trust region creeps: the cost is whitened (half a
    # chi-square), so a decrease below PHYSICAL_COST_TOL = 0.5 (a chi-square change of 1, one
    # standard deviation of a single parameter's) over PHYSICAL_CHUNK evaluations is
    # statistically nothing and counts as converged.
    x, cost = np.asarray(start, dtype=float), math.inf
    for _ in range(PHYSICAL_MAX_NFEV // PHYSICAL_CHUNK):
        solution = least_squares(residuals, x, jac=jacobian, method='trf', x_scale=1.0,
                                 ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=PHYSICAL_CHUNK)
        if not np.all(np.isfinite(solution.x)):
            return np.asarray(start, dtype=float), -1, 'the solver diverged'
        x, previous, cost = solution.x, cost, float(solution.cost)
        if solution.status != 0 or previous - cost < PHYSICAL_COST_TOL:
            return x, max(int(solution.status), 1), str(solution.message)
    return x, 0, str(solution.message)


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
