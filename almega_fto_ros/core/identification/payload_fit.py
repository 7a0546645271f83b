"""The payload from a recording with motion: mass, centre of mass and inertia at ``tool_frame``.

:func:`fit_payload` fits the 10 dynamic parameters pi of a part held at the tool frame
(:mod:`.payload` has the regressor ``Y(q, q_dot, q_ddot) pi`` and the conventions) to a
segment of a recording, the arm's own model (an identified one: its inertias and friction)
subtracted:

1. The samples are resampled, zero-phase filtered and differentiated as for the
   identification (:func:`.samples.prepare`: Butterworth ``cutoff``, central differences).
2. The residual torque ``r = F(tau) - rnea(q, q_dot, q_ddot) - F(tau_f(q_dot_measured))``
   (F the same filter; the friction evaluated on the measured velocity, then filtered, as
   the identification does) is what the arm's model does not explain: the payload's torque
   ``Y pi`` (and the model's error).
3. Weighted least squares ``r = Y pi``, the rows of joint i weighted by 1 / sigma_i (its
   residual RMS in an unweighted first pass), over the directions the motion determines
   (:func:`.payload.linear_fit`: column-scaled SVD, ``max_condition``); the others are held
   at the prior: the declared payload, or, when none is declared, a solid sphere of
   ``prior_radius`` about the centre of mass found (a part's inertia that the motion does
   not excite cannot be measured: a 3-axis arm with one vertical and two parallel horizontal
   axes never turns the tool about two of its axes).
4. Physical consistency (Rucker and Wensing, IEEE RA-L 7(2), 2022; as stage 7 of the
   identification, :func:`.physical_fit.physical_fit` with one body): the parameters are
   the log-Cholesky image of psi, so m > 0 and the inertia is positive definite within the
   triangle inequalities; the undetermined directions are pulled to the prior.

The uncertainty is the linear least squares' (:func:`.payload.linear_fit`) propagated to
the values (:func:`.payload.value_covariance`); inf where the motion does not determine a
value.
"""

import numpy as np
import pinocchio as pin

from ..dynamics.inertia import (log_cholesky_to_parameters, parameters_to_log_cholesky,
                                physical_consistency)
from ..dynamics.model import RobotModel
from .payload import (estimate_from_fit, linear_fit, MAX_CONDITION, payload_parameters,
                      payload_regressor, payload_values, PayloadEstimate,
                      PayloadEstimateError, SIGMA_FLOOR)
from .physical_fit import physical_fit, regularization_matrix
from .samples import prepare

#: Default radius of the solid-sphere prior of an undeclared part's inertia [m].
PRIOR_RADIUS = 0.05
#: Fewest data rows (after filtering and decimation) a fit is attempted on.
MIN_ROWS = 50


def residual_torque(model: RobotModel, prep) -> np.ndarray:
    """Return r (M, n), what the arm's model leaves of the filtered torque (module docstring,
    2) [N·m]."""
    pm, pd = model.pin_model, model.pin_data
    rigid = np.array([pin.rnea(pm, pd, q, v, a) for q, v, a in zip(prep.q, prep.v, prep.a)])
    friction = prep.filtered(lambda v: model.friction.torque(v))
    return prep.tau - rigid - friction


def fit_payload(model: RobotModel, t, q, v, tau, *, prior=None, cutoff: float = 20.0,
                max_condition: float = MAX_CONDITION, prior_radius: float = PRIOR_RADIUS,
                regularization: float = 1.0) -> PayloadEstimate:
    """Fit the payload held during a recording (module docstring).

    Args:
        model: The arm without the payload (identified: inertias and friction).
        t: Stamps [s], (N,).
        q: Joint positions [rad], (N, n).
        v: Measured joint velocities [rad/s], (N, n).
        tau: Joint torques [N·m], (N, n).
        prior: The declared payload pi_0 (10,); None or zero mass: the sphere prior.
        cutoff: The filter's cut-off [Hz].
        max_condition: Conditioning bound of the determined directions.
        prior_radius: Radius of the sphere prior [m].
        regularization: Weight of the pull of the undetermined directions to the prior.

    Returns:
        The estimate (``poses``: the data rows used).

    Raises:
        PayloadEstimateError: Too few rows, or a motion that does not determine the mass.
        ParameterError: Malformed arrays or options.
    """
    prep = prepare(t, q, v, tau, cutoff=cutoff)
    if prep.rows < MIN_ROWS:
        raise PayloadEstimateError(f'{prep.rows} data rows after filtering: at least '
                                   f'{MIN_ROWS} needed (a longer segment)')
    n = model.n
    r = residual_torque(model, prep).ravel()
    Y = payload_regressor(model, prep.q, prep.v, prep.a)
    given = np.zeros(10) if prior is None else np.asarray(prior, dtype=float)
    first = linear_fit(Y, r, given, max_condition)
    sigma = np.maximum(np.sqrt(np.mean((Y @ first.x - r).reshape(-1, n) ** 2, axis=0)),
                       SIGMA_FLOOR)
    w = np.tile(1.0 / sigma, prep.rows)
    A, b = Y * w[:, None], r * w
    fit = linear_fit(A, b, given, max_condition)
    if not fit.determined(0):
        raise PayloadEstimateError('ill-conditioned: the motion does not determine the mass')
    if given[0] > 0:
        theta0 = given
    else:
        m = max(float(fit.x[0]), 1e-3)
        com = fit.x[1:4] / m
        theta0 = payload_parameters(m, com, [0.4 * m * prior_radius ** 2] * 3 + [0.0] * 3)
        fit = linear_fit(A, b, theta0, max_condition)
    Q, R = np.linalg.qr(A)
    z = Q.T @ b
    G = regularization_matrix(theta0, fit.rowspace, regularization)
    start = parameters_to_log_cholesky(fit.x[None, :]).ravel()
    psi, status, message = physical_fit(R, z, start, theta0, G, regularization, 1)
    if status < 0:
        raise PayloadEstimateError(f'the physically consistent fit failed: {message}')
    theta = log_cholesky_to_parameters(psi.reshape(1, 10))[0].ravel()
    rms = np.sqrt(np.mean((Y @ theta - r).reshape(-1, n) ** 2, axis=0))
    est = estimate_from_fit(fit, range(10), theta0, rms, prep.rows, parameters=theta)
    est.consistency = physical_consistency(theta)[0]
    return est


def describe(est: PayloadEstimate) -> str:
    """Return the estimate as text: the summary and the inertia with what determines it."""
    values = payload_values(est.parameters)
    parts = []
    for name, i in zip(('I_xx', 'I_yy', 'I_zz', 'I_xy', 'I_xz', 'I_yz'), range(4, 10)):
        s = est.std[i]
        spread = f' ± {s:.2g}' if np.isfinite(s) else ' (prior)'
        parts.append(f'{name} {values[i]:.4g}{spread}')
    return f'{est.summary()}\ninertia about the com [kg·m²]: ' + ', '.join(parts)
