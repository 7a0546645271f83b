"""Payload estimation: the mass, centre of mass and inertia of a part held at ``tool_frame``.

A rigid payload fixed to the tool frame F has, in F (axes of F, about F's origin), the 10
dynamic parameters of Pinocchio's order (:data:`..dynamics.regressor.PARAMETER_SUFFIXES`)::

    pi = [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]

The torque it adds to eq. (1) is linear in them (the Newton-Euler equations of one body)::

    tau_p(q, q_dot, q_ddot) = J_F(q)^T Y_F(v_F, a_F - g_F) pi = Y(q, q_dot, q_ddot) pi

with J_F the 6 x n frame Jacobian in F's axes (Pinocchio's LOCAL), Y_F the 6 x 10 body
regressor of F's spatial velocity v_F and acceleration a_F (``pinocchio.bodyRegressor``),
gravity g_F in F subtracted: :func:`payload_regressor`. At rest only the weight acts,
``tau_p = J_F^T [m g_F; (m c) x g_F]`` up to sign (g_F: gravity in F), linear in the four
static parameters x = (m, m c) (:func:`static_regressor`).

An observer whose model holds the payload pi_0 (zero if none is declared) estimates, for a
true payload pi, the external torque ``tau_d_hat = -Y (pi - pi_0)``: what the model lacks.
Hence the evidence of one state is ``b = Y pi_0 - tau_d_hat = Y pi``, independent of what
was declared when it was measured; poses measured under different declarations combine.

**At rest** (:class:`.payload_rest.RestEstimator`, the online estimate of ``fto_observer``):
the arm is *still* when, over the window of ``payload.estimate_window`` [s], no joint moves
faster than ``payload.still_speed`` [rad/s], measured as the largest change of the mean
position between tenths of the window divided by a tenth of the window (robust to encoder
noise; velocities are not needed). The observer's estimate averaged over the window (its
standard error from the spread of the ten block means) gives one pose: n equations in the four
static parameters. Poses at further orientations accumulate (``RestEstimator.add``); the
estimate is the weighted least squares over the poses kept (:func:`fit_static`, rows weighted
by the inverse standard error). A pose determines the mass and the centre of mass across
gravity (the component along gravity, in F, moves no joint); a 3-axis arm whose axes are one
vertical and two horizontal and parallel never sees the component along the horizontal axes.
Which components are determined is read from the singular value decomposition of the
column-scaled regressor: directions whose singular value is below the largest over
``max_condition`` are *not determined*; the centre of mass keeps the declared (prior) value
along them, and the fit is refused (:class:`PayloadEstimateError`) when the mass is among them.

Uncertainty: the covariance ``s^2 (A^T A)^+`` of the weighted least squares over the
determined directions, with ``s^2`` the residual's chi-square per degree of freedom when it
exceeds 1 (model error that the noise does not explain), propagated to the mass, centre of
mass and inertia to first order (:func:`payload_values`).

Plain numpy + Pinocchio; no rclpy.
"""

from dataclasses import dataclass, field
from typing import List, NamedTuple, Optional, Sequence

import numpy as np
import pinocchio as pin

from ...errors import IdentificationError, ParameterError
from ..dynamics.model import RobotModel
from ..dynamics.payload import inertia_matrix, Payload

#: Blocks of a rest window: the standard error of the mean and the stillness measure.
BLOCKS = 10
#: Default condition bound: directions below s_max / MAX_CONDITION are not determined.
MAX_CONDITION = 1000.0
#: A parameter axis counts as determined when its component in the undetermined directions
#: (unit vectors, scaled coordinates) is below this.
DETERMINED_TOL = 0.05
#: Default stillness bound [rad/s] and window [s] of the rest estimate.
STILL_SPEED = 0.01
ESTIMATE_WINDOW = 1.0
#: Smallest standard error of an averaged torque used as a weight [N·m].
SIGMA_FLOOR = 1e-3
#: Names of the outputs, in the order of :func:`payload_values`.
VALUE_NAMES = ('mass', 'com_x', 'com_y', 'com_z', 'I_xx', 'I_yy', 'I_zz', 'I_xy', 'I_xz',
               'I_yz')


class PayloadEstimateError(IdentificationError):
    """A payload estimate that cannot be made: the arm moves, too few states, or the poses
    do not determine the mass (ill-conditioned)."""


def tool_frame_id(model: RobotModel) -> int:
    """Return the Pinocchio frame id of the model's tool frame."""
    return model.pin_model.getFrameId(model.tool_frame)


def payload_regressor(model: RobotModel, q, v=None, a=None) -> np.ndarray:
    """Return Y with ``Y @ pi`` the payload's joint torque at each state (module docstring).

    Args:
        model: The arm (its ``pin_data`` is used as workspace).
        q: Joint positions [rad], (N, n) or (n,).
        v: Joint velocities [rad/s], like q; None: at rest.
        a: Joint accelerations [rad/s²], like q; None: zero.

    Returns:
        (N*n, 10): row ``k*n + i`` is state k, joint i [N·m per unit of parameter].
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    zeros = np.zeros_like(q)
    v = zeros if v is None else np.atleast_2d(np.asarray(v, dtype=float))
    a = zeros if a is None else np.atleast_2d(np.asarray(a, dtype=float))
    if not q.shape == v.shape == a.shape or q.shape[1] != model.n:
        raise ParameterError('q, v, a', (q.shape, v.shape, a.shape),
                             f'arrays of the same shape (N, {model.n})')
    pm, pd, fid = model.pin_model, model.pin_data, tool_frame_id(model)
    n = model.n
    Y = np.empty((q.shape[0] * n, 10))
    local = pin.ReferenceFrame.LOCAL
    g = pm.gravity.linear
    for k in range(q.shape[0]):
        J = pin.computeFrameJacobian(pm, pd, q[k], fid, local)
        pin.forwardKinematics(pm, pd, q[k], v[k], a[k])
        # frameBodyRegressor would read data.a_gf, which only RNEA fills: build a_F - g_F
        vF = pin.getFrameVelocity(pm, pd, fid, local)
        aF = pin.getFrameAcceleration(pm, pd, fid, local)
        R = pin.updateFramePlacement(pm, pd, fid).rotation
        Y[k * n:(k + 1) * n] = J.T @ pin.bodyRegressor(
            vF, pin.Motion(aF.linear - R.T @ g, aF.angular))
    return Y


def static_regressor(model: RobotModel, q) -> np.ndarray:
    """Return the rest regressor (N*n, 4) in x = (m, m c_x, m c_y, m c_z) (module docstring)."""
    return payload_regressor(model, q)[:, :4]


def payload_parameters(mass: float, com: Sequence[float],
                       inertia: Sequence[float] = (0.0,) * 6) -> np.ndarray:
    """Return pi (10,) of a payload: mass [kg], com (3,) [m] in the tool frame, inertia (6,)
    about the com [kg·m²] as (I_xx, I_yy, I_zz, I_xy, I_xz, I_yz)."""
    return pin.Inertia(float(mass), np.asarray(com, dtype=float),
                       inertia_matrix(np.asarray(inertia, dtype=float))).toDynamicParameters()


def declared_parameters(payload: Payload) -> np.ndarray:
    """Return pi (10,) of a :class:`~..dynamics.payload.Payload` (zero for none)."""
    return payload_parameters(payload.mass, payload.com, payload.inertia)


def bare(model: RobotModel) -> RobotModel:
    """Return a copy of ``model`` without payload (the arm the estimates subtract)."""
    arm = model.copy()
    if not arm.payload.is_zero:
        arm.set_payload(Payload.zero())
    return arm


def payload_values(pi) -> np.ndarray:
    """Return (mass, com (3), inertia about the com (6)) of pi as one (10,) vector.

    The order is :data:`VALUE_NAMES`; with a zero mass the com is returned as zero.
    """
    pi = np.asarray(pi, dtype=float)
    m = pi[0]
    c = pi[1:4] / m if m != 0 else np.zeros(3)
    I0 = np.array([[pi[4], pi[5], pi[7]], [pi[5], pi[6], pi[8]], [pi[7], pi[8], pi[9]]])
    Ic = I0 - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
    return np.concatenate([[m], c, [Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1], Ic[0, 2],
                                    Ic[1, 2]]])


def value_covariance(pi: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Return the covariance of :func:`payload_values` for parameters pi of covariance cov
    (first order; the Jacobian by central differences)."""
    pi = np.asarray(pi, dtype=float)
    J = np.zeros((10, pi.size))
    for i in range(pi.size):
        step = 1e-6 * max(1.0, abs(pi[i]))
        d = np.zeros(pi.size)
        d[i] = step
        J[:, i] = (payload_values(pi + d) - payload_values(pi - d)) / (2.0 * step)
    return J @ cov @ J.T


@dataclass
class LinearFit:
    """A weighted least squares with the directions the data do not determine held at a prior.

    Attributes:
        x: The estimate (p,), prior values along the undetermined directions.
        cov: Its covariance (p, p) over the determined directions (zero along the others).
        null: Undetermined directions in the original coordinates, unit rows (k, p).
        condition: s_max / s_min over the determined directions (column-scaled).
        rank: Number of determined directions.
        chi2: Weighted residual sum of squares.
        dof: Rows minus rank.
        scale: The factor s^2 applied to the covariance (>= 1).
        rowspace: The determined directions as rows of the row space of A, (rank, p).
    """

    x: np.ndarray
    cov: np.ndarray
    null: np.ndarray
    condition: float
    rank: int
    chi2: float
    dof: int
    scale: float
    rowspace: np.ndarray

    def determined(self, axis: int) -> bool:
        """Whether parameter ``axis`` lies (to :data:`DETERMINED_TOL`) in the determined span."""
        return self.null.size == 0 or float(np.linalg.norm(self.null[:, axis])) < \
            DETERMINED_TOL


def linear_fit(A: np.ndarray, b: np.ndarray, prior: np.ndarray,
               max_condition: float = MAX_CONDITION) -> LinearFit:
    """Solve min |A x - b|^2 (rows already weighted) over the determined directions.

    Columns are scaled to unit norm; the singular directions below ``s_max / max_condition``
    are not determined and take the prior's value (module docstring).

    Raises:
        PayloadEstimateError: If A has no row or no column with a non-zero norm.
    """
    norms = np.linalg.norm(A, axis=0)
    if A.shape[0] == 0 or not np.any(norms > 0):
        raise PayloadEstimateError('no equation acts on the payload (no rows, or every '
                                   'regressor column is zero)')
    s_col = np.where(norms > 1e-12 * norms.max(), norms, 1.0)
    p = A.shape[1]
    As = A / s_col
    bs = np.asarray(b, dtype=float)
    if As.shape[0] < p:          # zero rows: the thin SVD then gives all p directions
        As = np.vstack([As, np.zeros((p - As.shape[0], p))])
        bs = np.concatenate([bs, np.zeros(p - bs.size)])
    U, s, Vt = np.linalg.svd(As, full_matrices=False)
    keep = s > s[0] / max_condition
    r = int(np.count_nonzero(keep))
    Vd, Vn = Vt[:r].T, Vt[r:].T
    ys = Vd @ ((U[:, :r].T @ bs) / s[:r])
    prior_s = np.asarray(prior, dtype=float) * s_col
    ys = ys + Vn @ (Vn.T @ prior_s)
    x = ys / s_col
    resid = A @ x - b
    chi2 = float(resid @ resid)
    dof = A.shape[0] - r
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
    cov_s = (Vd / s[:r] ** 2) @ Vd.T * scale
    cov = cov_s / np.outer(s_col, s_col)
    null = (Vn / s_col[:, None]).T
    if null.size:
        null = null / np.linalg.norm(null, axis=1, keepdims=True)
    return LinearFit(x, cov, null, float(s[0] / s[r - 1]), r, chi2, dof, scale,
                     Vd.T * s_col[None, :])


class RestPose(NamedTuple):
    """One pose of the rest estimate.

    Attributes:
        q: Mean joint positions over the window [rad], (n,).
        torque: The payload's torque evidence ``Y pi_0 - mean tau_d_hat`` [N·m], (n,).
        sigma: Standard error of the mean estimate per joint [N·m], (n,).
        samples: States averaged.
        duration: Time the window covers [s].
        speed: The stillness measure, largest joint speed (module docstring) [rad/s].
    """

    q: np.ndarray
    torque: np.ndarray
    sigma: np.ndarray
    samples: int
    duration: float
    speed: float


def rest_pose(model: RobotModel, t, q, tau_hat, declared: np.ndarray,
              still_speed: float = STILL_SPEED) -> RestPose:
    """Return the pose of a window of states at rest (module docstring).

    Args:
        model: The observer's arm (without payload).
        t: State times [s], (N,), increasing.
        q: Joint positions [rad], (N, n).
        tau_hat: The observer's estimate [N·m], (N, n).
        declared: The payload parameters pi_0 (10,) the observer's model held.
        still_speed: The stillness bound [rad/s].

    Raises:
        PayloadEstimateError: With fewer than 2 BLOCKS states, or if the arm moves.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    tau_hat = np.asarray(tau_hat, dtype=float)
    if t.size < 2 * BLOCKS:
        raise PayloadEstimateError(f'{t.size} states in the window: at least {2 * BLOCKS} '
                                   'needed')
    blocks = np.array_split(np.arange(t.size), BLOCKS)
    q_means = np.array([q[i].mean(axis=0) for i in blocks])
    t_means = np.array([t[i].mean() for i in blocks])
    speeds = np.abs(np.diff(q_means, axis=0)) / np.diff(t_means)[:, None]
    speed = float(speeds.max())
    if speed > still_speed:
        joint = int(np.unravel_index(np.argmax(speeds), speeds.shape)[1])
        raise PayloadEstimateError(
            f'the arm moves: {model.joint_names[joint]} at {speed:.3g} rad/s over the last '
            f'{t[-1] - t[0]:.3g} s (still means below payload.still_speed = '
            f'{still_speed:g} rad/s on every joint)')
    tau_means = np.array([tau_hat[i].mean(axis=0) for i in blocks])
    sigma = np.maximum(tau_means.std(axis=0, ddof=1) / np.sqrt(BLOCKS), SIGMA_FLOOR)
    qm = q.mean(axis=0)
    Y = payload_regressor(model, qm)
    evidence = Y @ np.asarray(declared, dtype=float) - tau_hat.mean(axis=0)
    return RestPose(qm, evidence, sigma, int(t.size), float(t[-1] - t[0]), speed)


@dataclass
class PayloadEstimate:
    """A payload estimate and its uncertainty (rest or motion).

    Attributes:
        mass: [kg].
        com: Centre of mass in the tool frame [m], (3,).
        inertia: About the com (I_xx, I_yy, I_zz, I_xy, I_xz, I_yz) [kg·m²], (6,).
        std: Standard deviation of each of the 10 values (:data:`VALUE_NAMES`), inf where the
            data do not determine it (held at the prior).
        determined: Per value, whether the data determine it.
        undetermined: Text of the undetermined directions (empty if none).
        parameters: pi (10,), the dynamic parameters in the tool frame.
        condition: Condition number of the determined directions (column-scaled).
        rms: Residual RMS per joint [N·m], (n,).
        poses: Poses (rest) or data rows (motion) used.
        consistency: (mass, smallest principal moment, triangle margin) [kg, kg·m², kg·m²]
            of a motion fit (:func:`..dynamics.inertia.physical_consistency`); None at rest.
        com_null: Orthonormal rows spanning the com directions the data do not determine
            (tool frame), (k, 3); the com error that counts is the one across them.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    std: np.ndarray
    determined: np.ndarray
    undetermined: List[str]
    parameters: np.ndarray
    condition: float
    rms: np.ndarray
    poses: int
    consistency: Optional[np.ndarray] = None
    com_null: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def com_error(self, true_com) -> np.ndarray:
        """Return the com error across the undetermined directions [m], (3,)."""
        error = self.com - np.asarray(true_com, dtype=float)
        return error - self.com_null.T @ (self.com_null @ error)

    def payload(self) -> Payload:
        """Return the estimate as a validated :class:`~..dynamics.payload.Payload`.

        Raises:
            ParameterError: If the inertia is not physically consistent (a rest estimate
                keeps the prior's, a motion estimate is consistent by construction).
        """
        # rounded to 1e-12 kg·m²: the roundoff of the conversions (1e-19) of a zero inertia
        # would otherwise read as a negative principal moment
        return Payload.from_values(max(self.mass, 0.0), self.com, np.round(self.inertia, 12))

    def summary(self) -> str:
        """Return the estimate as one line of text: values, std, what is undetermined."""
        def val(i: int, unit_scale: float = 1.0, fmt: str = '.4g') -> str:
            v = payload_values(self.parameters)[i] * unit_scale
            s = self.std[i] * unit_scale
            return f'{v:{fmt}} ± {s:.2g}' if np.isfinite(s) else f'{v:{fmt}} (not determined)'
        com = ', '.join(val(i, 1e3, '.1f') for i in (1, 2, 3))
        text = f'mass {val(0)} kg; com [{com}] mm in the tool frame'
        if self.undetermined:
            text += '; ' + '; '.join(self.undetermined)
        return text


def _direction_text(u: np.ndarray, what: str) -> str:
    """Return ``what along [x, y, z]`` for a direction u (3,)."""
    u = u / np.linalg.norm(u)
    if u[np.argmax(np.abs(u))] < 0:
        u = -u
    return f'{what} along [{u[0]:.2f}, {u[1]:.2f}, {u[2]:.2f}] (tool frame)'


def estimate_from_fit(fit: LinearFit, columns: Sequence[int], prior: np.ndarray,
                      rms: np.ndarray, poses: int,
                      parameters: Optional[np.ndarray] = None) -> PayloadEstimate:
    """Return the :class:`PayloadEstimate` of a linear fit over pi[columns].

    Rest (``columns`` 0-3, ``parameters`` None): the inertia about the com is the prior's,
    and the com keeps the prior's value along the undetermined directions of m c; a mass of
    no significance (below twice its std) leaves the whole com at the prior. Motion
    (``parameters``: the physically consistent pi of the fit): its values as they are.
    """
    columns = list(columns)
    prior = np.asarray(prior, dtype=float)
    pi = prior.copy()
    pi[columns] = fit.x
    cov = np.zeros((10, 10))
    cov[np.ix_(columns, columns)] = fit.cov
    prior_values = payload_values(prior)
    undetermined = []
    h_null = fit.null[:, 1:4] if fit.null.size else np.zeros((0, 3))
    Q = np.zeros((3, 0))
    if h_null.size:       # c = D h / m + (I - D) c_0, D: off the undetermined h-directions
        Q, sv, _ = np.linalg.svd(h_null.T, full_matrices=False)
        Q = Q[:, sv > DETERMINED_TOL]
        if Q.shape[1] == 1:
            undetermined.append(_direction_text(Q[:, 0], 'com') + ' not determined')
        elif Q.shape[1] == 2:
            undetermined.append(_direction_text(np.cross(Q[:, 0], Q[:, 1]), 'com determined '
                                                'only') + ', not across it')
        else:
            undetermined.append('com not determined')
    D = np.eye(3) - Q @ Q.T
    std = np.sqrt(np.maximum(np.diag(value_covariance(pi, cov)), 0.0))
    mass = float(pi[0])
    significant = mass > 2.0 * std[0]
    determined = np.zeros(10, dtype=bool)
    determined[0] = fit.determined(0)
    for i in range(3):
        determined[1 + i] = significant and float(np.linalg.norm(Q[i])) < DETERMINED_TOL
    if parameters is None:
        com = D @ (pi[1:4] / mass) + (np.eye(3) - D) @ prior_values[1:4] if significant \
            else prior_values[1:4]
        # the prior's inertia, rounded to 1e-12 kg·m² (conversion roundoff of a zero one)
        full = payload_parameters(max(mass, 0.0), com, np.round(prior_values[4:], 12))
    else:
        full = np.asarray(parameters, dtype=float)
        for i in range(4, 10):
            determined[i] = _value_determined(pi, fit, columns, i)
    if not significant:
        undetermined.append(f'com (the mass {mass:.3g} kg is below twice its std '
                            f'{std[0]:.2g} kg: no payload to locate)')
    values = payload_values(full)
    std[~determined] = np.inf
    return PayloadEstimate(mass=float(values[0]), com=values[1:4], inertia=values[4:],
                           std=std, determined=determined, undetermined=undetermined,
                           parameters=full, condition=fit.condition, rms=rms, poses=poses,
                           com_null=Q.T.copy())


def _value_determined(pi: np.ndarray, fit: LinearFit, columns: List[int], i: int) -> bool:
    """Whether value i of :func:`payload_values` is insensitive to the undetermined
    directions of ``fit`` (relative sensitivity below :data:`DETERMINED_TOL`)."""
    if not fit.null.size:
        return True
    grad = np.zeros(len(columns))
    for k, c in enumerate(columns):
        step = 1e-6 * max(1.0, abs(pi[c]))
        d = np.zeros(10)
        d[c] = step
        grad[k] = (payload_values(pi + d)[i] - payload_values(pi - d)[i]) / (2.0 * step)
    norm = np.linalg.norm(grad)
    return norm == 0 or float(np.linalg.norm(fit.null @ grad)) < DETERMINED_TOL * norm


def fit_static(model: RobotModel, poses: Sequence[RestPose], prior,
               max_condition: float = MAX_CONDITION) -> PayloadEstimate:
    """Estimate mass and com from rest poses (module docstring).

    Args:
        model: The arm without payload.
        poses: The poses kept.
        prior: pi_0 (10,): the declared payload; its com fills the undetermined directions,
            its inertia is kept (rest does not see it).
        max_condition: The conditioning bound of the determined directions.

    Raises:
        PayloadEstimateError: Without poses, or if the poses do not determine the mass.
    """
    if not poses:
        raise PayloadEstimateError('no pose at rest yet')
    prior = np.asarray(prior, dtype=float)
    A = np.vstack([static_regressor(model, p.q) / p.sigma[:, None] for p in poses])
    b = np.concatenate([p.torque / p.sigma for p in poses])
    fit = linear_fit(A, b, prior[:4], max_condition)
    if not fit.determined(0):
        raise PayloadEstimateError(
            f'ill-conditioned: the mass is not determined by {len(poses)} pose(s) (condition '
            f'bound {max_condition:g}); pose kept: rest at another orientation, where '
            'gravity moves the joints behind the tool differently')
    n = model.n
    Ys = np.vstack([static_regressor(model, p.q) for p in poses])
    raw = Ys @ fit.x - np.concatenate([p.torque for p in poses])
    rms = np.sqrt(np.mean(raw.reshape(len(poses), n) ** 2, axis=0))
    return estimate_from_fit(fit, range(4), prior, rms, len(poses))
