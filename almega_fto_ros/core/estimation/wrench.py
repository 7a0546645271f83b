"""External wrench at the tool point from the estimated joint torque (docs/MATH.md).

With J(q) the 6 x n geometric Jacobian of the tool point, rows [linear; angular], axes
parallel to the base frame (:meth:`RobotModel.tool_jacobian`), a wrench F_ext = [f; m] that the
environment exerts on the robot at the tool point appears at the joints as::

    tau_d = J(q)^T F_ext

so F_ext is recovered from tau_d_hat by solving that linear system. Which rows are solved for:

- ``n >= 6`` (``force_only=False``): the full wrench, F_hat = J^-T tau_d_hat (least squares
  if n > 6).
- ``n < 6``: a 6-D wrench is not observable from fewer than 6 torques. Assuming a **pure force
  at the tool point** (no contact moment, m = 0), only the linear part J_v (3 x n) is used:
  f_hat = J_v^-T tau_d_hat, exactly for n = 3, as the minimum-norm solution for n < 3 (a planar
  2-link arm cannot feel a force normal to its plane: that component is reported as 0). The
  reported torque is zero. The same assumption can be forced on a 6-axis arm with
  ``force_only=True`` (then it is a least-squares fit of 3 unknowns to n torques).

Every case is one damped least-squares solve through the SVD of the mapped rows J_m::

    F_hat = argmin |J_m^T F - tau_d_hat|^2 + lambda^2 |F|^2 = (J_m J_m^T + lambda^2 I)^-1 J_m tau

with the variable damping of Maciejewski & Klein / Chiaverini: with sigma_min the smallest of
the min(rows, n) singular values of J_m and eps = ``singular_threshold``::

    lambda^2 = 0                                  if sigma_min >= eps
    lambda^2 = (1 - (sigma_min / eps)^2) lambda_max^2   otherwise,  lambda_max = ``damping``

Singular values of J_m have the units of J: m/rad for linear rows, 1 for angular rows (so the
threshold mixes both for a 6-D wrench). With ``damping = singular_threshold`` the gain from
torque to force is continuous in q and bounded by 1/eps [1/m]: no NaN or Inf at a singularity,
at the price of a biased (smaller) estimate in the singular direction. Directions with an
exactly zero singular value always map to zero.

Pure numpy + Pinocchio (through :class:`RobotModel`); no rclpy.
"""

from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from ...errors import MessageError, ParameterError
from ..dynamics.model import RobotModel

#: Default lambda_max [m/rad]: equal to the threshold, so the gain is bounded by 1/eps.
DEFAULT_DAMPING = 0.05
#: Default singular-value threshold eps below which the solve is damped [m/rad].
DEFAULT_SINGULAR_THRESHOLD = 0.05
#: Relative size below which a singular value is treated as exactly zero.
RCOND = 1e-12


class WrenchEstimate(NamedTuple):
    """One wrench solve.

    Attributes:
        wrench: [f_x, f_y, f_z, m_x, m_y, m_z], base-aligned axes, the wrench the environment
            exerts on the robot at the tool point [N, N·m]; m = 0 when force only.
        damped: True when sigma_min < singular_threshold and damping > 0 (lambda > 0).
        sigma_min: Smallest of the min(rows, n) singular values of the mapped Jacobian [m/rad].
        damping: The lambda used [m/rad] (0 if undamped).
    """

    wrench: np.ndarray
    damped: bool
    sigma_min: float
    damping: float


@dataclass
class WrenchEstimator:
    """Map tau_d_hat to the external wrench at the tool point of ``model``.

    Attributes:
        model: The robot model (its Jacobian is evaluated; give the estimator its own copy
            if another user shares the model's data concurrently).
        damping: lambda_max of the variable damping [m/rad], >= 0 (0: plain pseudo-inverse).
        singular_threshold: eps, the sigma_min below which damping starts [m/rad], >= 0.
        force_only: Estimate only the tool force (pure force assumption); None chooses
            ``model.n < 6``.
    """

    model: RobotModel
    damping: float = DEFAULT_DAMPING
    singular_threshold: float = DEFAULT_SINGULAR_THRESHOLD
    force_only: Optional[bool] = None

    def __post_init__(self) -> None:
        """Validate the parameters.

        Raises:
            ParameterError: If damping or singular_threshold is negative or non-finite, or
                ``force_only=False`` on a model with fewer than 6 joints.
        """
        for name in ('damping', 'singular_threshold'):
            value = getattr(self, name)
            try:
                ok = np.isfinite(float(value)) and float(value) >= 0.0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ParameterError(f'wrench.{name}', value, 'a finite number >= 0 [m/rad]')
            setattr(self, name, float(value))
        n = self.model.n
        if self.force_only is None:
            self.force_only = n < 6
        elif not self.force_only and n < 6:
            raise ParameterError('wrench.force_only', self.force_only,
                                 f'True for a model with {n} < 6 joints (a 6-D wrench is not '
                                 f'observable from {n} joint torques)')
        self.force_only = bool(self.force_only)

    @property
    def rows(self) -> slice:
        """The rows of J mapped: the linear part 0:3 (force only) or all six."""
        return slice(0, 3) if self.force_only else slice(0, 6)

    def estimate(self, q, tau_hat) -> WrenchEstimate:
        """Solve tau_d_hat = J(q)^T F for F, damped near singularities.

        Args:
            q: Joint positions, shape (n,) [rad].
            tau_hat: Estimated external joint torque tau_d_hat, shape (n,) [N·m].

        Returns:
            A :class:`WrenchEstimate` with the wrench [N, N·m] and the damping diagnostics.

        Raises:
            MessageError: If ``q`` or ``tau_hat`` has the wrong length or a non-finite value.
        """
        n = self.model.n
        q = _input('q', q, n)
        tau = _input('tau_hat', tau_hat, n)
        Jm = self.model.tool_jacobian(q)[self.rows]
        U, s, Vt = np.linalg.svd(Jm, full_matrices=False)
        sigma_min = float(s[min(Jm.shape) - 1])
        eps = self.singular_threshold
        lam2 = 0.0
        if sigma_min < eps and self.damping > 0.0:
            lam2 = (1.0 - (sigma_min / eps) ** 2) * self.damping ** 2
        nonzero = s > RCOND * max(float(s[0]), 1.0)
        gain = np.zeros_like(s)
        gain[nonzero] = s[nonzero] / (s[nonzero] ** 2 + lam2)
        force = U @ (gain * (Vt @ tau))
        wrench = np.zeros(6)
        wrench[self.rows] = force
        return WrenchEstimate(wrench, lam2 > 0.0, sigma_min, float(np.sqrt(lam2)))

    def wrench(self, q, tau_hat) -> np.ndarray:
        """Return the external wrench [f; m] at the tool point, shape (6,) [N, N·m].

        See :meth:`estimate` (which also says whether the solve was damped).

        Raises:
            MessageError: If ``q`` or ``tau_hat`` has the wrong length or a non-finite value.
        """
        return self.estimate(q, tau_hat).wrench


def _input(name: str, value, n: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``n`` or raise MessageError."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MessageError(f'wrench: {name} {value!r} is not numeric') from None
    if arr.shape != (n,):
        raise MessageError(f'wrench: {name} has shape {arr.shape}, expected ({n},)')
    if not np.all(np.isfinite(arr)):
        raise MessageError(f'wrench: non-finite {name} {arr.tolist()}')
    return arr
