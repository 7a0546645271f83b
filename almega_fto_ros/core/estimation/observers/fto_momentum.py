"""Momentum-based finite-time disturbance observer, eq. (22)-(27): the paper's final design.

With the generalized momentum ``p = M q_dot`` (eq. (4)) the dynamics read
``p_dot = tau_p + tau_d`` with ``tau_p = tau + C^T q_dot - G - tau_f`` (eq. (22)-(23),
Property 1; docs/MATH.md has the paper's garbled inline formula), and the observer is::

    z1_dot = z2 + tau_p + K1 ⌊e⌋^{alpha1}                              (24)
    z2_dot = K2 ⌊e⌋^{alpha2}                                          (25)
    e = p - z1,   z1 = p_hat,   z2 = tau_hat_d,
    alpha1 = alpha,  alpha2 = 2 alpha - 1,  1/2 < alpha <= 1

(the paper prints ``z_m1 = q_hat, e_m = q - q_hat``; eq. (26) names the error ``e_p = p - p_hat``,
the consistent reading). No M^-1 and no q_ddot are needed. The error dynamics for constant
tau_d, eq. (26)-(27), are ``e_p_dot = e_d - K1 ⌊e_p⌋^{alpha1}``,
``e_d_dot = -K2 ⌊e_p⌋^{alpha2}``; with alpha = 1 they are linear with characteristic
polynomial ``s^2 + K1 s + K2`` (Table 1's K1 = 200, K2 = 10000: a double pole at -100 rad/s),
with alpha < 1 they converge in finite time (eq. (28)-(29)).

Discretization, over the interval ``(t_{k-1}, t_k]`` of length h (see ``base``). The
momentum equation is integrated exactly for the zero-order-hold torque (``h tau_k``); the
integral ``Phi_k`` of ``phi = C^T q_dot - G - tau_f`` over the interval is the trapezoid rule
for ``C^T q_dot - G`` plus the exact integral of the friction for a velocity linear between
the samples (``base.PhiIntegral``: ``- h tau_f_mean(q_dot_{k-1}, q_dot_k)``, which keeps a
velocity reversal within one interval exact); the correction terms are integrated
implicitly (backward Euler, evaluated at the new error), and the estimate z2 enters z1 with
the theta-method::

    z2_k = z2_{k-1} + h K2 ⌊e_k⌋^{alpha2}
    z1_k = z1_{k-1} + h tau_k + Phi_k
           + h ((1 - theta) z2_{k-1} + theta z2_k) + h K1 ⌊e_k⌋^{alpha1}
    e_k  = p_k - z1_k

Eliminating z1_k and z2_k gives, per joint, the scalar equation for ``x = e_k``::

    x + h K1 ⌊x⌋^{alpha1} + theta h^2 K2 ⌊x⌋^{alpha2} = c_k,
    c_k = p_k - z1_{k-1} - h tau_k - Phi_k - h z2_{k-1}

whose left side is strictly increasing: it is solved by ``implicit.SignedPowerSum`` (built
once per step length h; with alpha = 1 the equation is linear and its solution a quotient);
then ``z2_k`` follows and ``z1_k = p_k - e_k``.

Why this scheme (measured on a 1-DoF rotor, exact plant, h = 1 ms, K1 = 200, K2 = 10000;
``test/core/test_observers.py`` checks them; run it with ``pytest -s`` and grep ``FIGURE``):

- The momentum increment over an interval carries the AVERAGE of tau_d over it (tau_d half a
  sample late). Backward Euler for z2 in z1 (theta = 1) adds a second half sample of lag;
  the trapezoid (theta = 0.5) cancels both, so that alpha = 1 matches the continuous error
  transfer ``s (s + K1) / (s^2 + K1 s + K2)`` exactly.
- But the trapezoid is not L-stable: as the error converges, the effective gain of
  ``⌊e⌋^{alpha2}`` (alpha2 < 1) grows without bound and the scheme's parasitic root tends to
  ``-(1 - theta) / theta = -1``: with alpha < 1 and theta = 0.5 a sample-to-sample
  alternation persists after a 20 N·m step (up to 0.03 N·m at alpha = 0.6, 0.1-0.4 N·m at
  alpha = 0.55 depending on where the step falls in the interval, 3 N·m at alpha = 0.51).
- theta = 0.6 puts that root at -2/3 at worst (no chattering for any alpha in (1/2, 1]) at
  the price of 0.1 sample of lag: alpha = 1 is then within 0.5 % of the continuous RMS error
  on ``sin t`` (0.01421 vs 0.01414 N·m; theta = 1 gives +2.5 %), and alpha = 0.7 has an RMS
  error of 8e-5 N·m on ``sin t`` and settles to 2 % of a 20 N·m step in 12-13 ms. Raise theta
  towards 1 for noisy measurements: in the high-gain limit the alternation mode amplifies
  white noise by ``1 / sqrt(2 theta - 1)`` (derived: 2.2 at theta = 0.6, 1 at theta = 1).
"""

from typing import ClassVar, Dict

import numpy as np

from ...dynamics.model import DynamicsTerms
from .base import (alpha_spec, FTO_THETA_DEFAULT, GainSpec, PhiIntegral,
                   positive_gain, theta_spec)
from .implicit import signed_power
from .second_order import SecondOrderFTO


class MomentumFTO(SecondOrderFTO):
    """Momentum-based FTO, eq. (24)-(25): ``tau_hat_d = z2``.

    Gains: ``K1``, ``K2`` (per joint, > 0; with alpha = 1 in [1/s] and [1/s²]), ``alpha``
    (1/2 < alpha <= 1), ``theta`` (discretization weight, see the module docstring).
    """

    name: ClassVar[str] = 'fto_momentum'
    GAINS: ClassVar[Dict[str, GainSpec]] = {
        'K1': positive_gain(200.0, 'gain K1 of eq. (24), Table 1: 200 (with alpha = 1 [1/s])'),
        'K2': positive_gain(10000.0,
                            'gain K2 of eq. (25), Table 1: 10000 (with alpha = 1 [1/s²])'),
        'alpha': alpha_spec(0.5, '1/2 < alpha <= 1 (eq. (24)-(25))'),
        'theta': theta_spec(FTO_THETA_DEFAULT),
    }

    def _reset(self, q: np.ndarray, v: np.ndarray, tau_d0: np.ndarray,
               terms: DynamicsTerms) -> None:
        """Start with ``z1 = p`` (e = 0) and ``z2 = tau_d0``."""
        self._phi = PhiIntegral(self.model.friction)
        self._z1 = self._phi.start(v, terms)
        self._z2 = tau_d0.copy()
        self._tau_d_hat = self._z2.copy()

    def _step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float,
              terms: DynamicsTerms) -> None:
        """Advance eq. (24)-(25) over one interval (scheme in the module docstring)."""
        h_K2, solver = self._for_step(h)
        p, phi_integral = self._phi.step(v, terms, h)
        c = p - self._z1 - h * tau - phi_integral - h * self._z2
        e = solver.solve(c)
        self._z2 = self._z2 + h_K2 * (e if self._linear else signed_power(e, self._alpha2))
        self._z1 = p - e
        self._tau_d_hat = self._z2.copy()

    def _rebase(self, q: np.ndarray, v: np.ndarray, before: DynamicsTerms,
                after: DynamicsTerms) -> None:
        """A new model (payload): shift ``z1`` by the change of ``p`` at the last sample, so
        that the error ``e = p - z1`` and ``z2`` are unchanged, and restart the integral
        there."""
        p_new = self._phi.start(v, after)
        self._z1 = self._z1 + (p_new - before.M.dot(v))

    def state(self) -> Dict[str, np.ndarray]:
        """Return ``{'z1': p_hat [N·m·s], 'z2': tau_hat_d [N·m]}`` of eq. (24)-(25)."""
        return {'z1': self._z1.copy(), 'z2': self._z2.copy()}
