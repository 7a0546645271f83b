"""Physically consistent inertial parameters: the log-Cholesky parametrization.

After Rucker and Wensing, "Smooth parameterization of rigid-body inertia", IEEE RA-L 7(2),
2022. Per body, 10 log-Cholesky coordinates
``psi = (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3)``::

    U = e^alpha [[e^d1, s12, s13, t1], [0, e^d2, s23, t2], [0, 0, e^d3, t3], [0, 0, 0, 1]]
    J = U U^T = [[Sigma, h], [h^T, m]],   Sigma = 1/2 tr(I) 1 - I,  h = m c

J (the pseudo-inertia, :func:`pseudo_inertia`; Wensing, Kim, Slotine, IEEE RA-L 3(1), 2018)
is positive definite for every psi, which is exactly a physical body: m > 0, I positive
definite and the triangle inequalities (:func:`physical_consistency` measures them).
The identification's physically consistent fit (stage 7, :mod:`..identification.physical_fit`)
works in these coordinates. Dynamic parameters are in Pinocchio's order [m, mc_x, mc_y, mc_z,
I_xx, I_xy, I_yy, I_xz, I_yz, I_zz] (inertia about the frame origin) [kg, kg·m, kg·m²].
"""

import math
from typing import Tuple

import numpy as np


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


# --- the physically consistent fit -----------------------------------------------------------
