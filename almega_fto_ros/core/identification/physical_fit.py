"""Stage 7 of the identification: the physically consistent fit over log-Cholesky coordinates.

The package docstring has the method (Rucker and Wensing, IEEE RA-L 7(2), 2022): the
regularized least squares over psi of :func:`physical_fit`, the pull toward the URDF's values
(:func:`regularization_matrix`) in the scales of :func:`parameter_scales`. The parametrization
itself is :mod:`..dynamics.inertia`.
"""

import math
from typing import Tuple

import numpy as np

from ..dynamics.inertia import (log_cholesky_to_parameters, parameters_to_log_cholesky,
                                physical_consistency)

#: Weight of the pull of the log-Cholesky diagonal toward the URDF's, relative to the
#: null-space pull (see :func:`physical_fit`) [-].
SHAPE_WEIGHT = 1.0
#: Evaluations per chunk, the most in all, and the whitened cost decrease per chunk below
#: which the physically consistent fit counts as converged (see :func:`physical_fit`).
PHYSICAL_CHUNK = 100
PHYSICAL_MAX_NFEV = 1000
PHYSICAL_COST_TOL = 0.5


def parameter_scales(theta0: np.ndarray) -> np.ndarray:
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


def regularization_matrix(theta0: np.ndarray, T: np.ndarray, weight: float) -> np.ndarray:
    """Return G with the regularization residual ``G (theta - theta_0)`` (module docstring).

    Rows: an orthonormal basis of the null space of the base map T in scaled coordinates
    (``(theta - theta_0) / scale``, :func:`parameter_scales`): the directions that do not act
    on the torques, pulled to the URDF values with weight ``sqrt(weight)``; plus every scaled
    parameter with weight ``sqrt(1e-4 weight)``, a faint pull that only matters for directions
    the recording barely excites.
    """
    scale = parameter_scales(theta0)
    D = np.diag(1.0 / scale)
    Ts = T * scale[None, :]
    _, sv, Vt = np.linalg.svd(Ts)
    rank = int(np.count_nonzero(sv > 1e-10 * sv[0])) if sv.size else 0
    null = Vt[rank:]
    return np.vstack([math.sqrt(weight) * null @ D, math.sqrt(1e-4 * weight) * D])


def physical_fit(RT: np.ndarray, z: np.ndarray, start: np.ndarray, theta0: np.ndarray,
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
