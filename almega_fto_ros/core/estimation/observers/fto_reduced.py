"""Reduced-order finite-time disturbance observer, eq. (18)-(20).

On ``q_ddot = M^-1(q) tau_a + M^-1(q) tau_d`` with the known torque
``tau_a = tau - C q_dot - G - tau_f`` (eq. (21)), using the measured joint velocity::

    z1_dot = z2 + M^-1(q) tau_a + K1 ⌊e⌋^{alpha1}                      (18)
    z2_dot = K2 ⌊e⌋^{alpha2}                                          (19)
    e = q_dot - z1,   tau_hat_d = M(q) z2                             (20)
    alpha1 = alpha,  alpha2 = 2 alpha - 1,  1/2 < alpha <= 1

z1 estimates q_dot and z2 estimates ``M^-1 tau_d`` (the paper's "z_b1 = q_dot, z_b2 = ..." for
this form mixes the names of the full-order form; see docs/MATH.md). With alpha = 1 the error
dynamics are linear with characteristic polynomial ``s^2 + K1 s + K2`` per joint, as for the
momentum form; for a constant tau_d on a moving arm, though, ``M^-1 tau_d`` varies with q, so
z2 tracks a moving target (the momentum form, eq. (24)-(25), does not have that lag).

Discretization, over the interval ``(t_{k-1}, t_k]`` of length h (see ``base``). The measured
velocity plays the role the momentum plays in ``fto_momentum``: its increment
``v_k - v_{k-1} = int M^-1 (tau - b) dt + int M^-1 tau_d dt`` with ``b = C q_dot + G + tau_f``.
The known part is integrated with the trapezoid rule, with the zero-order-hold torque
``tau_k`` at both ends and ``M^-1``, ``b`` at the two samples (those of ``t_{k-1}`` kept from
the previous sample)::

    dv_k = h/2 (M_{k-1}^-1 (tau_k - b_{k-1}) + M_k^-1 (tau_k - b_k))

The corrections are integrated implicitly (backward Euler) and z2 enters z1 with the
theta-method (see ``fto_momentum`` for why, and for the measurements that chose theta)::

    z2_k = z2_{k-1} + h K2 ⌊e_k⌋^{alpha2}
    z1_k = z1_{k-1} + dv_k + h ((1 - theta) z2_{k-1} + theta z2_k) + h K1 ⌊e_k⌋^{alpha1}
    e_k  = v_k - z1_k

so that, per joint, ``x = e_k`` solves::

    x + h K1 ⌊x⌋^{alpha1} + theta h^2 K2 ⌊x⌋^{alpha2} = v_k - z1_{k-1} - dv_k - h z2_{k-1}

(``implicit.SignedPowerSum``, built once per step length h; linear for alpha = 1), then
``z1_k = v_k - e_k`` and ``tau_hat_d = M(q_k) z2_k``. M^-1 comes with the model terms
(``RobotModel.sample_terms``, a Cholesky factorization of M).

Measured at h = 1 ms, K1 = 200, K2 = 10000 (``test/core/test_observers.py``): on the rotor test
plant (constant M) alpha = 1 gives the momentum form's figures (RMS error 0.01421 N·m on
``sin t``, +0.5 % against the continuous theory); on the moving two-link arm a constant
tau_d leaves a residual of about 0.18 N·m at alpha = 1, which is the continuous-time lag on
``M^-1 tau_d`` to within 1e-3 N·m, and 0.0075 N·m at alpha = 0.7.
"""

from typing import ClassVar, Dict

import numpy as np

from ...dynamics.model import DynamicsTerms
from .base import (acceleration_terms, alpha_spec, FTO_THETA_DEFAULT, GainSpec,
                   positive_gain, theta_spec)
from .implicit import signed_power
from .second_order import SecondOrderFTO


class ReducedFTO(SecondOrderFTO):
    """Reduced-order FTO, eq. (18)-(20): ``tau_hat_d = M(q) z2``.

    Gains: ``K1``, ``K2`` (per joint, > 0; with alpha = 1 in [1/s] and [1/s²]), ``alpha``
    (1/2 < alpha <= 1), ``theta`` (discretization weight, see ``fto_momentum``).
    """

    name: ClassVar[str] = 'fto_reduced'
    USES_INVERSE: ClassVar[bool] = True
    GAINS: ClassVar[Dict[str, GainSpec]] = {
        'K1': positive_gain(200.0, 'gain K1 of eq. (18) (with alpha = 1 [1/s])'),
        'K2': positive_gain(10000.0, 'gain K2 of eq. (19) (with alpha = 1 [1/s²])'),
        'alpha': alpha_spec(0.5, '1/2 < alpha <= 1 (eq. (18)-(19))'),
        'theta': theta_spec(FTO_THETA_DEFAULT),
    }

    def _reset(self, q: np.ndarray, v: np.ndarray, tau_d0: np.ndarray,
               terms: DynamicsTerms) -> None:
        """Start with ``z1 = q_dot`` (e = 0) and ``z2 = M^-1 tau_d0``."""
        Minv, b = acceleration_terms(v, terms)
        self._z1 = v.copy()
        self._z2 = Minv @ tau_d0
        self._Minv, self._b = Minv, b
        self._tau_d_hat = tau_d0.copy()

    def _step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float,
              terms: DynamicsTerms) -> None:
        """Advance eq. (18)-(19) over one interval (scheme in the module docstring)."""
        h_K2, solver = self._for_step(h)
        Minv, b = acceleration_terms(v, terms)
        dv = 0.5 * h * (self._Minv.dot(tau - self._b) + Minv.dot(tau - b))
        c = v - self._z1 - dv - h * self._z2
        e = solver.solve(c)
        self._z2 = self._z2 + h_K2 * (e if self._linear else signed_power(e, self._alpha2))
        self._z1 = v - e
        self._Minv, self._b = Minv, b
        self._tau_d_hat = terms.M.dot(self._z2)

    def _rebase(self, q: np.ndarray, v: np.ndarray, before: DynamicsTerms,
                after: DynamicsTerms) -> None:
        """A new model (payload): keep ``z1`` and the estimate ``tau_hat_d = M z2``, so
        ``z2 = M_new^-1 tau_hat_d``; the interval's start terms from the new model."""
        self._Minv, self._b = acceleration_terms(v, after)
        self._z2 = self._Minv.dot(before.M.dot(self._z2))

    def state(self) -> Dict[str, np.ndarray]:
        """Return ``{'z1': q_dot_hat [rad/s], 'z2': M^-1 tau_hat_d [rad/s²]}`` of eq. (18)-(19)."""
        return {'z1': self._z1.copy(), 'z2': self._z2.copy()}
