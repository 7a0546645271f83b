"""Linear-in-the-parameters form of the rigid-body dynamics: regressor and base parameters.

The inverse dynamics of eq. (1) without friction is linear in the inertial parameters::

    M(q) q_ddot + C(q, q_dot) q_dot + G(q) = W(q, q_dot, q_ddot) theta

with, for each moving body j (the body of the j-th actuated joint in the reduced Pinocchio
model, which already lumps the fixed and locked links into it), the 10 parameters in
Pinocchio's dynamic-parameter order (:meth:`pinocchio.Inertia.toDynamicParameters`)::

    theta_j = [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]

where m is the mass [kg], c the centre of mass [m] and I the inertia about the joint frame
origin [kg·m²], all expressed in the joint frame. ``theta`` stacks the bodies in joint order.

Not every parameter affects the torques (e.g. the first link's mass) and some only in linear
combinations: :func:`base_parameters` finds, by QR decomposition with column pivoting, a set
of independent columns and the matrix K that regroups the others into them.
"""

from dataclasses import dataclass
from typing import List, Optional

import numpy as np
import pinocchio as pin

from ...errors import ModelError, ParameterError
from .model import RobotModel

#: Names of the 10 dynamic parameters of one body, in Pinocchio's order.
PARAMETER_SUFFIXES = ('m', 'mc_x', 'mc_y', 'mc_z', 'I_xx', 'I_xy', 'I_yy', 'I_xz', 'I_yz',
                      'I_zz')


def _check_model(model: RobotModel) -> None:
    """Raise ModelError unless every joint of the reduced model is one actuated joint."""
    if model.pin_model.njoints - 1 != model.n:
        raise ModelError(f'the reduced model has {model.pin_model.njoints - 1} joints for '
                         f'{model.n} actuated ones; the regressor needs one body per joint')


def _as_samples(name: str, value, n: int) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (N, n); a vector (n,) is N = 1."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, f'an array of shape (N, {n})') from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != n or arr.shape[0] == 0:
        raise ParameterError(name, value, f'an array of shape (N, {n}), N >= 1')
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, 'finite numbers')
    return arr


def joint_torque_regressor(model: RobotModel, q, v, a) -> np.ndarray:
    """Return the stacked joint-torque regressor W with W @ theta = rnea(q, v, a), stacked.

    Args:
        model: The robot (its ``pin_data`` is used as workspace).
        q: Joint positions [rad], shape (N, n) (or (n,) for one sample).
        v: Joint velocities [rad/s], shape (N, n).
        a: Joint accelerations [rad/s²], shape (N, n).

    Returns:
        W, shape (N*n, 10*n): row ``k*n + i`` is sample k, joint i; columns body by body,
        10 per body in the order of :data:`PARAMETER_SUFFIXES` (units of the torque per unit
        of parameter: [N·m/kg], [N/kg], [1/s²]).

    Raises:
        ParameterError: If the arrays do not have the same shape (N, n) or are not finite.
        ModelError: If the model has a moving joint that is not actuated.
    """
    _check_model(model)
    n = model.n
    q = _as_samples('q', q, n)
    v = _as_samples('v', v, n)
    a = _as_samples('a', a, n)
    if not q.shape == v.shape == a.shape:
        raise ParameterError('q, v, a', (q.shape, v.shape, a.shape),
                             'three arrays of the same shape (N, n)')
    N = q.shape[0]
    W = np.empty((N * n, 10 * n))
    pm, pd = model.pin_model, model.pin_data
    for k in range(N):
        W[k * n:(k + 1) * n] = pin.computeJointTorqueRegressor(pm, pd, q[k], v[k], a[k])
    return W


def model_parameters(model: RobotModel) -> np.ndarray:
    """Return theta, the (10*n,) dynamic parameters of the model's bodies (module docstring)."""
    _check_model(model)
    return np.concatenate([model.pin_model.inertias[j].toDynamicParameters()
                           for j in range(1, model.n + 1)])


def set_model_parameters(model: RobotModel, theta) -> RobotModel:
    """Return a copy of ``model`` whose bodies have the dynamic parameters ``theta``.

    The copy has its own Pinocchio model and data; ``model`` is not altered.

    Args:
        model: The robot.
        theta: (10*n,) parameters in the order of :func:`model_parameters`; each body's mass
            must be > 0 [kg] (the centre of mass is m c / m).

    Raises:
        ParameterError: On a wrong length, a non-finite value or a mass <= 0.
    """
    _check_model(model)
    n = model.n
    try:
        theta = np.array(theta, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError('theta', theta, f'{10 * n} numbers') from None
    if theta.shape != (10 * n,) or not np.all(np.isfinite(theta)):
        raise ParameterError('theta', theta, f'{10 * n} finite numbers (10 per body)')
    for j in range(n):
        if not theta[10 * j] > 0:
            raise ParameterError(f'theta[{10 * j}]', theta[10 * j],
                                 f'the mass of body {j} > 0 [kg]')
    other = model.copy()
    other.pin_model = pin.Model(model.pin_model)
    for j in range(n):
        other.pin_model.inertias[j + 1] = pin.Inertia.FromDynamicParameters(
            theta[10 * j:10 * (j + 1)])
    other.pin_data = other.pin_model.createData()
    return other


def body_names(model: RobotModel) -> List[str]:
    """Return the name of each moving body: the child link of each actuated joint.

    The link is the URDF body frame attached directly to the joint frame; if there is none
    (a model not built from a URDF) the joint name is used.
    """
    _check_model(model)
    pm = model.pin_model
    names = []
    for j in range(1, model.n + 1):
        jname = pm.names[j]
        joint_frame = pm.getFrameId(jname, pin.FrameType.JOINT) if pm.existFrame(
            jname, pin.FrameType.JOINT) else -1
        name = jname
        for f in pm.frames:
            if (f.type == pin.FrameType.BODY and f.parentJoint == j
                    and f.parentFrame == joint_frame):
                name = f.name
                break
        names.append(name)
    return names


def parameter_names(model: RobotModel) -> List[str]:
    """Return the 10*n parameter names, ``<child link>.<suffix>``, e.g. ``link_2.mc_x``."""
    return [f'{body}.{s}' for body in body_names(model) for s in PARAMETER_SUFFIXES]


@dataclass
class BaseParameters:
    """A base (minimal, identifiable) parameter set found from a regressor.

    ``theta_base = theta[independent] + K @ theta[dependent]`` and
    ``W[:, independent] @ theta_base == W @ theta`` for every regressor W of the same robot
    (to roundoff, if the data set that found it was exciting enough).

    Attributes:
        independent: Column indices of the base parameters, in pivot order, shape (r,).
        dependent: The other column indices, ascending, shape (10*n - r,).
        K: Regrouping matrix, shape (r, 10*n - r).
        rank: r, the number of base parameters.
        tol: The relative tolerance the rank was decided with.
        diagonal: |R_kk| of the column-scaled pivoted QR, relative to |R_00|, shape (min,).
    """

    independent: np.ndarray
    dependent: np.ndarray
    K: np.ndarray
    rank: int
    tol: float
    diagonal: np.ndarray

    def base(self, theta) -> np.ndarray:
        """Map a full parameter vector (10*n,) to the base parameters (r,)."""
        theta = np.asarray(theta, dtype=float)
        return theta[self.independent] + self.K @ theta[self.dependent]

    def regressor(self, W: np.ndarray) -> np.ndarray:
        """Return the base regressor W[:, independent] (a new array)."""
        return W[:, self.independent]

    def names(self, full_names: List[str]) -> List[str]:
        """Return readable base-parameter names: each independent name plus its regroupings.

        E.g. ``link_2.I_yy + 0.25*link_3.m`` (coefficients below 1e-10 are dropped).
        """
        out = []
        for r, i in enumerate(self.independent):
            terms = [full_names[i]]
            for c, d in enumerate(self.dependent):
                k = self.K[r, c]
                if abs(k) > 1e-10:
                    terms.append(f'{k:+.6g}*{full_names[d]}')
            out.append(' '.join(terms))
        return out


def base_parameters(W: np.ndarray, tol: Optional[float] = None) -> BaseParameters:
    """Find the base parameters of regressor W by QR decomposition with column pivoting.

    The columns are first scaled to unit 2-norm (so the rank decision does not depend on the
    parameters' units). A column whose norm is below ``tol`` times the largest column norm is
    structurally zero (roundoff of a parameter that does not act, e.g. ~1e-15) and dependent
    with a zero column in K; of the others, a column is dependent when its pivoted |R_kk| is
    below ``tol * |R_00|``.

    Args:
        W: Stacked regressor, shape (rows, p), from a well-exciting data set (rows >= p).
        tol: Relative rank tolerance; default ``1e-8`` (structural zeros of a double-precision
            regressor sit near 1e-14, genuinely identifiable combinations of an arm far above).

    Returns:
        The :class:`BaseParameters`.

    Raises:
        ParameterError: If W is not a finite 2-D array or tol is not in (0, 1).
    """
    import scipy.linalg  # here, so that the controller's import chain does not need scipy
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or not np.all(np.isfinite(W)):
        raise ParameterError('W', W.shape, 'a finite 2-D regressor')
    if tol is None:
        tol = 1e-8
    if not (np.isfinite(tol) and 0 < tol < 1):
        raise ParameterError('tol', tol, 'a relative tolerance in (0, 1)')
    p = W.shape[1]
    norms = np.linalg.norm(W, axis=0)
    nonzero = np.flatnonzero(norms > tol * norms.max()) if norms.max() > 0 else []
    if len(nonzero) == 0:
        return BaseParameters(np.zeros(0, dtype=int), np.arange(p), np.zeros((0, p)), 0,
                              float(tol), np.zeros(0))
    Ws = W[:, nonzero] / norms[nonzero]
    _, R, piv = scipy.linalg.qr(Ws, mode='economic', pivoting=True)
    diag = np.abs(np.diag(R))
    rel = diag / diag[0]
    rank = int(np.count_nonzero(rel > tol))
    indep = nonzero[piv[:rank]]
    dep = np.setdiff1d(np.arange(p), indep)
    # Scaled K_s = R11^-1 R12 for the nonzero dependent columns; rescale to W's units.
    Ks = scipy.linalg.solve_triangular(R[:rank, :rank], R[:rank, rank:])
    K = np.zeros((rank, dep.size))
    cols = np.searchsorted(dep, nonzero[piv[rank:]])
    K[:, cols] = Ks * norms[nonzero[piv[rank:]]] / norms[indep][:, None]
    return BaseParameters(indep, dep, K, rank, float(tol), rel)


def condition_number(W_base: np.ndarray, scale=True) -> float:
    """Return the 2-norm condition number sigma_max / sigma_min of a base regressor.

    Args:
        W_base: Base regressor, shape (rows, r).
        scale: True (the default): scale the columns to unit 2-norm first, so the figure does
            not depend on the parameters' units (kg against kg·m²); False: the raw cond(W);
            an array of r positive numbers: divide column j by ``scale[j]`` (e.g. the column
            norms of a reference data set, which keeps the figure unit-free but sensitive to
            how strongly each column is excited).

    Returns:
        The condition number (>= 1); inf if W_base is rank-deficient.
    """
    W_base = np.asarray(W_base, dtype=float)
    if not isinstance(scale, (bool, np.bool_)):
        W_base = W_base / np.asarray(scale, dtype=float)
    elif scale:
        norms = np.linalg.norm(W_base, axis=0)
        if np.any(norms == 0):
            return float('inf')
        W_base = W_base / norms
    s = np.linalg.svd(W_base, compute_uv=False)
    if s.size == 0 or s[-1] <= 0:
        return float('inf')
    return float(s[0] / s[-1])
