"""Excitation trajectories for dynamic-parameter identification: finite Fourier series.

After Swevers, Ganseman, Tükel, De Schutter and Van Brussel, "Optimal robot excitation and
identification", IEEE Trans. Robotics and Automation 13(5), 1997: the finite Fourier series of
:mod:`..control.trajectories` (its docstring has the equations).

The trajectory is periodic (period 2 pi / omega_f), so measurements can be averaged over
periods, and its mean position is q_i0. :func:`optimize_excitation` chooses the coefficients
a, b [rad/s] of a :class:`..control.trajectories.FourierTrajectory` that minimize the condition
number of the base regressor (:mod:`..dynamics.regressor`) sampled over one period, inside
position, velocity and acceleration limits. scipy is imported only inside
:func:`optimize_excitation`.
"""

import math
import time
from dataclasses import dataclass
from typing import NamedTuple, Optional, Tuple

import numpy as np
import pinocchio as pin

from ...errors import ParameterError
from ..dynamics.model import RobotModel, as_vector
from ..dynamics.regressor import (BaseParameters, base_parameters, condition_number,
                                  joint_torque_regressor)
from ..control.trajectories import FourierTrajectory, TrajectoryPeaks
from ..validation import integer_at_least


@dataclass
class ExcitationLimits:
    """The box an excitation trajectory must stay in, per joint.

    Attributes:
        q_low: Lowest allowed position [rad] (URDF limit plus the margin).
        q_high: Highest allowed position [rad].
        q0: The offset (mean position) [rad].
        amplitude: Largest allowed |q - q0| [rad].
        velocity: Largest allowed |q_dot| [rad/s].
        acceleration: Largest allowed |q_ddot| [rad/s²].
    """

    q_low: np.ndarray
    q_high: np.ndarray
    q0: np.ndarray
    amplitude: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def violation(self, peaks: TrajectoryPeaks) -> float:
        """Return the largest ratio peak / limit over joints and q, q_dot, q_ddot (<= 1: ok)."""
        ratios = (peaks.amplitude / self.amplitude, peaks.qd / self.velocity,
                  peaks.qdd / self.acceleration)
        return float(max(np.max(r) for r in ratios))


def excitation_limits(model: RobotModel, q0=None, position_margin: float = 0.1,
                      max_amplitude=1.0, velocity_fraction: float = 0.5,
                      acceleration_limit=5.0) -> ExcitationLimits:
    """Return the per-joint limits of :func:`optimize_excitation`.

    The allowed range is the URDF range shrunk by ``position_margin`` of its width at each
    end; q0 defaults to its middle; the amplitude is the distance from q0 to the nearer end,
    capped at ``max_amplitude``. A joint without finite position limits gets
    ``max_amplitude`` around q0 (default 0), one without a velocity limit (0 or infinite in
    the URDF) only the other limits.

    Args:
        model: The robot.
        q0: Offset per joint [rad]; default the middle of the allowed range.
        position_margin: Fraction of each joint's range kept free at each end, in [0, 0.5).
        max_amplitude: Cap on |q - q0| per joint [rad], > 0.
        velocity_fraction: Fraction of the URDF velocity limit allowed, in (0, 1].
        acceleration_limit: Largest |q_ddot| per joint [rad/s²], > 0.

    Raises:
        ParameterError: On an out-of-range argument or a q0 outside the allowed range.
    """
    n = model.n
    if not (math.isfinite(position_margin) and 0 <= position_margin < 0.5):
        raise ParameterError('position_margin', position_margin, 'a fraction in [0, 0.5)')
    if not (math.isfinite(velocity_fraction) and 0 < velocity_fraction <= 1):
        raise ParameterError('velocity_fraction', velocity_fraction, 'a fraction in (0, 1]')
    cap = as_vector('max_amplitude', max_amplitude, n, positive=True)
    acc = as_vector('acceleration_limit', acceleration_limit, n, positive=True)
    lo, hi = model.position_lower.astype(float), model.position_upper.astype(float)
    bounded = np.isfinite(lo) & np.isfinite(hi) & (hi > lo) & (hi - lo < 1e10)
    width = np.where(bounded, hi - lo, 0.0)
    low = np.where(bounded, lo + position_margin * width, -np.inf)
    high = np.where(bounded, hi - position_margin * width, np.inf)
    if q0 is None:
        centre = np.where(bounded, 0.5 * (low + high), 0.0)
    else:
        centre = as_vector('q0', q0, n)
        if np.any(centre <= low) or np.any(centre >= high):
            raise ParameterError('q0', q0, f'positions inside the allowed range {low.tolist()}'
                                 f' .. {high.tolist()} [rad]')
    amplitude = np.minimum(cap, np.minimum(centre - low, high - centre))
    vmax = model.velocity_limit.astype(float)
    vel = np.where(np.isfinite(vmax) & (vmax > 0), velocity_fraction * vmax, np.inf)
    return ExcitationLimits(low, high, centre, amplitude, vel, acc)


class ExcitationReport(NamedTuple):
    """Quality of an excitation trajectory.

    Attributes:
        condition: 2-norm condition number of the base regressor over one period, columns
            scaled by the reference data set's column RMS (the objective of
            :func:`optimize_excitation`).
        condition_unit_scaled: The same with each column scaled to unit norm by its own
            norm (:func:`..dynamics.regressor.condition_number` default); blind to how strongly a
            column is excited, so it can be low for a joint that hardly moves.
        rank: Number of base parameters.
        peaks: The trajectory's :class:`TrajectoryPeaks`.
    """

    condition: float
    condition_unit_scaled: float
    rank: int
    peaks: TrajectoryPeaks


def structural_base(model: RobotModel, limits: Optional[ExcitationLimits] = None,
                    samples: int = 0, seed: int = 0) -> Tuple[BaseParameters, np.ndarray]:
    """Return the base parameters of a random, rich data set and its column RMS values.

    Positions uniform in the allowed range (or ±pi), velocities and accelerations uniform
    within ±(the limits, or 2 rad/s and 5 rad/s²); ``samples`` defaults to 20 n + 50.

    Returns:
        The :class:`..dynamics.regressor.BaseParameters` and, per base column, its root mean square
        over the data set (the reference column scale of :func:`optimize_excitation`).
    """
    n = model.n
    rng = np.random.default_rng(seed)
    N = samples or 20 * n + 50
    if limits is None:
        limits = excitation_limits(model)
    lo = np.where(np.isfinite(limits.q_low), limits.q_low, -math.pi)
    hi = np.where(np.isfinite(limits.q_high), limits.q_high, math.pi)
    vel = np.where(np.isfinite(limits.velocity), limits.velocity, 2.0)
    q = rng.uniform(lo, hi, (N, n))
    v = rng.uniform(-vel, vel, (N, n))
    a = rng.uniform(-limits.acceleration, limits.acceleration, (N, n))
    W = joint_torque_regressor(model, q, v, a)
    base = base_parameters(W)
    return base, np.sqrt(np.mean(base.regressor(W) ** 2, axis=0))


def evaluate_excitation(model: RobotModel, trajectory: FourierTrajectory, samples: int = 0,
                        reference: Optional[Tuple[BaseParameters, np.ndarray]] = None,
                        peak_samples: int = 2000) -> ExcitationReport:
    """Return the condition numbers and peaks of ``trajectory`` on ``model``.

    Args:
        model: The robot.
        trajectory: The excitation.
        samples: Regressor samples per period; default the optimizer's (``info['samples']``)
            or 100.
        reference: (base parameters, column scale) of :func:`structural_base`; default the
            one the optimizer used (``info['reference']``), else that of the default limits.
        peak_samples: Samples per period for the peaks.
    """
    if reference is None:
        reference = trajectory.info.get('reference') or structural_base(model)
    base, scale = reference
    samples = samples or trajectory.info.get('samples', 100)
    q, qd, qdd = trajectory.sample(trajectory.times(samples))
    W = base.regressor(joint_torque_regressor(model, q, qd, qdd))
    return ExcitationReport(condition_number(W, scale), condition_number(W), base.rank,
                            trajectory.peaks(peak_samples))


def _peak_rows(wl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Return the (3, Nc, 2H) maps from one joint's [a, b] to its q - q0, q_dot, q_ddot."""
    x = np.outer(t, wl)
    s, c = np.sin(x), np.cos(x)
    return np.stack([np.hstack((s / wl, -c / wl)), np.hstack((c, s)),
                     np.hstack((-s * wl, c * wl))])


def optimize_excitation(model: RobotModel, harmonics: int = 5,
                        omega_f: float = 2.0 * math.pi / 10.0, *, q0=None,
                        position_margin: float = 0.1, max_amplitude=1.0,
                        velocity_fraction: float = 0.5, acceleration_limit=5.0,
                        seed: int = 0, samples: Optional[int] = None, restarts: int = 2,
                        max_iter: int = 60, constraint_samples: Optional[int] = None,
                        time_budget: Optional[float] = None) -> FourierTrajectory:
    """Find Fourier coefficients that minimize the base regressor's condition number.

    The objective is log cond(W_base D^-1) over the ``samples`` points of one period, where
    W_base holds the base columns and D the column RMS of the random reference data set of
    :func:`structural_base` (drawn inside the same limits). Scaling by a fixed reference
    keeps the figure free of the parameters' units, yet, unlike scaling each column by its
    own norm, it still rewards exciting every column strongly: with self-scaling the optimum
    for the Almega 3-axis arm left joint 1 almost still (0.09 rad, cond 2.4 self-scaled but
    198 against the reference). The limits
    (:func:`excitation_limits`) are linear in the coefficients at each time, so they are
    imposed at ``constraint_samples`` points per period as linear inequality constraints of
    SLSQP. Each of ``restarts`` runs starts from random coefficients (amplitudes falling as
    1/l) scaled to 90 % of the tightest limit; the best result is kept, checked on a 4x finer
    grid (plus a bound on the overshoot between its points) and scaled down if it exceeds a
    limit there: the result is inside every limit at every instant. SLSQP's gradient is
    by finite differences (2nH + 1 objective evaluations per iteration).

    Args:
        model: The robot (its ``pin_data`` is used as workspace).
        harmonics: H >= 1.
        omega_f: Fundamental pulsation [rad/s]; default 2 pi / 10 s.
        q0: Offset per joint [rad]; default the middle of the allowed range.
        position_margin: Fraction of each URDF range kept free at each end.
        max_amplitude: Cap on |q - q0| per joint [rad] (many URDF ranges are ±2 pi).
        velocity_fraction: Fraction of the URDF velocity limits allowed.
        acceleration_limit: Largest |q_ddot| per joint [rad/s²].
        seed: Seed of the random starts.
        samples: Regressor samples per period; default max(20 H, 50).
        restarts: Number of random starts, >= 1.
        max_iter: SLSQP iterations per start.
        constraint_samples: Constraint points per period; default max(40 H, 100).
        time_budget: Stop starting new restarts after this wall time [s] (the first always
            runs); default no limit.

    Returns:
        The best :class:`FourierTrajectory`; its ``info`` holds ``condition`` (the final
        objective's condition number), ``condition_unit_scaled`` (each column scaled by its
        own norm), ``initial_condition`` (the best random start), ``conditions`` and
        ``initial_conditions`` per start, ``rank``, ``peaks`` (:class:`TrajectoryPeaks`),
        ``limits`` (:class:`ExcitationLimits`), ``reference`` (base parameters and column
        scale), ``samples``, ``scale`` (the final safety factor, <= 1) and ``seconds``.

    Raises:
        ParameterError: On invalid arguments.
    """
    from scipy.optimize import minimize

    t_start = time.perf_counter()
    H = integer_at_least('harmonics', harmonics, 1, 'an integer H >= 1')
    if not (math.isfinite(omega_f) and omega_f > 0):
        raise ParameterError('omega_f', omega_f, 'a pulsation > 0 [rad/s]')
    restarts = integer_at_least('restarts', restarts, 1, 'an integer >= 1')
    max_iter = integer_at_least('max_iter', max_iter, 1, 'an integer >= 1')
    n = model.n
    limits = excitation_limits(model, q0, position_margin, max_amplitude, velocity_fraction,
                               acceleration_limit)
    if samples is None:
        samples = max(20 * H, 50)
    if constraint_samples is None:
        constraint_samples = max(40 * H, 100)
    least = f'an integer >= 2 H + 1 = {2 * H + 1}'
    samples = integer_at_least('samples', samples, 2 * H + 1, least)
    constraint_samples = integer_at_least('constraint_samples', constraint_samples, 2 * H + 1,
                                          least)
    base, ref_scale = structural_base(model, limits, seed=seed)
    indep = base.independent
    T = 2.0 * math.pi / omega_f
    wl = omega_f * np.arange(1, H + 1)
    t_obj = np.arange(samples) * (T / samples)
    t_con = np.arange(constraint_samples) * (T / constraint_samples)
    obj_rows = _peak_rows(wl, t_obj)            # (3, N, 2H)
    con_rows = _peak_rows(wl, t_con)            # (3, Nc, 2H)
    bounds3 = np.stack([limits.amplitude, limits.velocity, limits.acceleration])  # (3, n)
    pm, pd = model.pin_model, model.pin_data
    rows = np.empty((samples * n, 10 * n))

    def unpack(x: np.ndarray) -> np.ndarray:
        """Return the coefficients as (n, 2H): [a_i, b_i] per joint."""
        return x.reshape(n, 2 * H)

    def objective(x: np.ndarray) -> float:
        """Return log cond(W_base D^-1) of coefficients x."""
        ab = unpack(x)
        qq = obj_rows @ ab.T                   # (3, N, n)
        q = qq[0] + limits.q0
        for k in range(samples):
            rows[k * n:(k + 1) * n] = pin.computeJointTorqueRegressor(pm, pd, q[k], qq[1, k],
                                                                      qq[2, k])
        c = condition_number(rows[:, indep], ref_scale)
        return math.log(c) if math.isfinite(c) else 80.0

    # Linear constraints: for each quantity m, time k, joint i: |row_mk . ab_i| <= bound_mi.
    finite = np.isfinite(bounds3)
    blocks, rhs = [], []
    for m in range(3):
        for i in range(n):
            if not finite[m, i]:
                continue
            A = np.zeros((constraint_samples, n * 2 * H))
            A[:, i * 2 * H:(i + 1) * 2 * H] = con_rows[m]
            blocks += [A, -A]
            rhs += [np.full(constraint_samples, bounds3[m, i])] * 2
    A_ub = np.vstack(blocks) if blocks else np.zeros((0, n * 2 * H))
    b_ub = np.concatenate(rhs) if rhs else np.zeros(0)
    constraints = [{'type': 'ineq', 'fun': lambda x: b_ub - A_ub @ x, 'jac': lambda x: -A_ub}]

    fine_t = np.arange(4 * constraint_samples) * (T / (4 * constraint_samples))
    fine_rows = _peak_rows(wl, fine_t)

    # Between grid points (spacing dt) a peak can exceed the grid's by at most
    # dt^2/8 max|f''|, and max|f''| <= sum_l r_l (omega_f l)^(m+1), r_l = |(a_il, b_il)|.
    dt_fine = fine_t[1] - fine_t[0]
    curvature = np.stack([wl ** (m + 1) for m in range(3)])   # (3, H)

    def peak_ratio(x: np.ndarray) -> float:
        """Return the largest certified peak / limit of x over joints and q, q_dot, q_ddot."""
        ab = unpack(x)
        peak = np.abs(fine_rows @ ab.T).max(axis=1)           # (3, n)
        r = np.hypot(ab[:, :H], ab[:, H:])                     # (n, H)
        peak = peak + dt_fine ** 2 / 8.0 * (curvature @ r.T)
        return float(np.max(peak[finite] / bounds3[finite]))

    def feasible_scale(x: np.ndarray) -> float:
        """Return the factor <= 1 that brings x's fine-grid peaks inside every limit."""
        worst = peak_ratio(x)
        return 1.0 if worst <= 1.0 else (1.0 - 1e-12) / worst

    rng = np.random.default_rng(seed)
    results = []
    for r in range(restarts):
        if r > 0 and time_budget is not None and time.perf_counter() - t_start > time_budget:
            break
        x0 = (rng.standard_normal((n, 2 * H)) / np.tile(np.arange(1, H + 1), 2)).ravel()
        x0 *= 0.9 / max(peak_ratio(x0), 1e-12)
        f0 = objective(x0)
        res = minimize(objective, x0, method='SLSQP', constraints=constraints,
                       options={'maxiter': max_iter, 'ftol': 1e-6})
        x = np.asarray(res.x, dtype=float)
        x = x * feasible_scale(x)
        f = objective(x)
        if not f <= f0:
            x, f = x0, f0
        results.append((f, f0, x))
    best = min(results, key=lambda item: item[0])
    ab = unpack(best[2])
    traj = FourierTrajectory(omega_f, ab[:, :H], ab[:, H:], limits.q0)
    report = evaluate_excitation(model, traj, samples, (base, ref_scale))
    traj.info.update(condition=math.exp(best[0]),
                     condition_unit_scaled=report.condition_unit_scaled,
                     reference=(base, ref_scale), peaks=report.peaks,
                     initial_condition=math.exp(min(f0 for _, f0, _ in results)),
                     conditions=[math.exp(f) for f, _, _ in results],
                     initial_conditions=[math.exp(f0) for _, f0, _ in results],
                     rank=base.rank, seconds=time.perf_counter() - t_start, limits=limits,
                     samples=samples, scale=feasible_scale(best[2]))
    return traj
