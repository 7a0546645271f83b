"""Full-order finite-time disturbance observer, eq. (13)-(17).

On ``q_ddot = M^-1(q) tau_a + M^-1(q) tau_d`` with the known torque
``tau_a = tau - C q_dot - G - tau_f`` (eq. (21))::

    z1_dot = z2 + K1 ⌊e⌋^{alpha1}                                     (13)
    z2_dot = z3 + M^-1(q) tau_a + K2 ⌊e⌋^{alpha2}                      (14)
    z3_dot = K3 ⌊e⌋^{alpha3}                                          (15)
    e = q - z1,   tau_hat_d = M(q) z3                                 (17)
    alpha1 = alpha,  alpha2 = 2 alpha - 1,  alpha3 = 3 alpha - 2,  2/3 < alpha <= 1

z1, z2, z3 estimate q, q_dot and ``M^-1 tau_d``. The paper prints "z_b1 = q_dot, z_b2 = q_ddot"
and "alpha3 = 3 alpha - 1"; both contradict its own ``e_b = q - q_hat`` and its bound
2/3 < alpha. The homogeneous family ``alpha_i = i alpha - (i - 1)`` (Perruquetti et al. 2008,
the paper's ref. [20]) gives 3 alpha - 2 (docs/MATH.md). With alpha = 1 the error dynamics are
linear with characteristic polynomial ``s^3 + K1 s^2 + K2 s + K3`` per joint. The paper gives
no gains for this form; the defaults K1 = 300, K2 = 3e4, K3 = 1e6 place a triple pole at
-100 rad/s, the analogue of Table 1's double pole. The measured q_dot is used only inside
tau_a (C q_dot and tau_f), as in the paper; the observer's own velocity estimate is z2.

Discretization, over the interval ``(t_{k-1}, t_k]`` of length h (see ``base``). The known
acceleration ``u = M^-1 (tau - b)``, ``b = C q_dot + G + tau_f``, is evaluated at both samples
with the zero-order-hold torque ``tau_k`` (``M^-1`` and ``b`` of ``t_{k-1}`` kept from the
previous sample), ``u_s = M_{k-1}^-1 (tau_k - b_{k-1})``, ``u_e = M_k^-1 (tau_k - b_k)``, and
integrated once and twice exactly for a linear variation in time::

    dv_k = h (u_s + u_e) / 2,        dq_k = h^2 (u_s / 3 + u_e / 6)

The corrections are integrated implicitly (backward Euler at the new error). The observer's
copy of the plant, its states held at their values of ``t_{k-1}``, is integrated exactly
(``h z2_{k-1} + h^2/2 z3_{k-1}`` in z1, ``h z3_{k-1}`` in z2), and the increments of the
states over the interval enter the integrator above them with the theta-method (weight theta
on the new value; see ``fto_momentum`` for why, and for the measurements that chose theta)::

    z3_k = z3_{k-1} + h K3 ⌊e_k⌋^{alpha3}
    D2_k = h z3_{k-1} + theta h (z3_k - z3_{k-1}) + h K2 ⌊e_k⌋^{alpha2}
    z2_k = z2_{k-1} + dv_k + D2_k
    z1_k = z1_{k-1} + h z2_{k-1} + dq_k + h^2/2 z3_{k-1}
           + theta h (D2_k - h z3_{k-1}) + h K1 ⌊e_k⌋^{alpha1}
    e_k  = q_k - z1_k

so that a constant disturbance with a correct estimate is a fixed point (e stays 0).
Eliminating the states gives, per joint, for ``x = e_k``::

    x + h K1 ⌊x⌋^{alpha1} + theta h^2 K2 ⌊x⌋^{alpha2} + theta^2 h^3 K3 ⌊x⌋^{alpha3} = c_k,
    c_k = q_k - z1_{k-1} - h z2_{k-1} - dq_k - h^2/2 z3_{k-1}

a strictly increasing three-term left side (``implicit.SignedPowerSum``, built once per step
length h; linear for alpha = 1); then z3_k, z2_k follow and ``z1_k = q_k - e_k``;
``tau_hat_d = M(q_k) z3_k``. M^-1 comes with the model terms (``RobotModel.sample_terms``, a
Cholesky factorization of M).

The parasitic root matters even more here than in ``fto_momentum``: with theta = 0.5 this form
chatters for alpha <= 0.75 (6.6 N·m after a 20 N·m step on the rotor test plant at
alpha = 0.7), with the default theta = 0.6 it does not (residual < 1e-9 N·m). Measured with
the default gains at h = 1 ms: alpha = 1 is within 0.34 % of the continuous RMS error on
``sin t`` (0.02128 vs 0.02121 N·m; theta = 0.5 matches exactly, theta = 1 gives +1.7 %).
With alpha near 2/3, alpha3 = 3 alpha - 2 is near 0 and K3 = 1e6 drives z3 almost like a
sign function: at 1 kHz a 20 N·m step then overshoots by several N·m (at alpha = 0.7, about
7-18 N·m on the rotor; less than 1 N·m at 20 kHz): reduce K3 for such alpha.
"""

from typing import ClassVar, Dict, NamedTuple

import numpy as np

from ...dynamics.model import DynamicsTerms
from .base import (acceleration_terms, alpha_spec, FTO_THETA_DEFAULT, GainSpec, Observer,
                   positive_gain, theta_spec)
from .implicit import signed_power, SignedPowerSum


class _StepCoefficients(NamedTuple):
    """What the step derives from the gains and h alone (see ``Observer._for_step``)."""

    h_K2: np.ndarray            # h K2 [1/s] (with alpha = 1)
    h_K3: np.ndarray            # h K3 [1/s²] (with alpha = 1)
    theta_h: np.ndarray         # theta h [s]
    solver: SignedPowerSum      # x + h K1 ⌊x⌋^a1 + theta h^2 K2 ⌊x⌋^a2 + theta^2 h^3 K3 ⌊x⌋^a3 = c


class FullFTO(Observer):
    """Full-order FTO, eq. (13)-(17): ``tau_hat_d = M(q) z3``.

    Gains: ``K1``, ``K2``, ``K3`` (per joint, > 0; with alpha = 1 in [1/s], [1/s²], [1/s³]),
    ``alpha`` (2/3 < alpha <= 1), ``theta`` (discretization weight, see ``fto_momentum``).
    """

    name: ClassVar[str] = 'fto_full'
    USES_INVERSE: ClassVar[bool] = True
    GAINS: ClassVar[Dict[str, GainSpec]] = {
        'K1': positive_gain(300.0, 'gain K1 of eq. (13) (with alpha = 1 [1/s])'),
        'K2': positive_gain(3.0e4, 'gain K2 of eq. (14) (with alpha = 1 [1/s²])'),
        'K3': positive_gain(1.0e6, 'gain K3 of eq. (15) (with alpha = 1 [1/s³])'),
        'alpha': alpha_spec(2.0 / 3.0, '2/3 < alpha <= 1 (eq. (13)-(15))'),
        'theta': theta_spec(FTO_THETA_DEFAULT),
    }

    def _gains_changed(self) -> None:
        """Derive the exponents alpha1 = alpha, alpha2 = 2 alpha - 1, alpha3 = 3 alpha - 2."""
        alpha = self._gains['alpha']
        self._alpha1 = alpha
        self._alpha2 = 2.0 * alpha - 1.0
        self._alpha3 = 3.0 * alpha - 2.0
        self._linear = bool(np.all(alpha == 1.0))   # then ⌊e⌋^{alpha2} = ⌊e⌋^{alpha3} = e

    def _step_coefficients(self, h: float) -> _StepCoefficients:
        """Return the gains times h and the implicit equation of step ``h`` (module docstring)."""
        g = self._gains
        K1, K2, K3, theta = g['K1'], g['K2'], g['K3'], g['theta']
        solver = SignedPowerSum((h * K1, theta * h * h * K2, theta * theta * h ** 3 * K3),
                                (self._alpha1, self._alpha2, self._alpha3), (self.n,))
        return _StepCoefficients(h * K2, h * K3, theta * h, solver)

    def _reset(self, q: np.ndarray, v: np.ndarray, tau_d0: np.ndarray,
               terms: DynamicsTerms) -> None:
        """Start with ``z1 = q`` (e = 0), ``z2 = q_dot`` and ``z3 = M^-1 tau_d0``."""
        Minv, b = acceleration_terms(v, terms)
        self._z1 = q.copy()
        self._z2 = v.copy()
        self._z3 = Minv @ tau_d0
        self._Minv, self._b = Minv, b
        self._tau_d_hat = tau_d0.copy()

    def _step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float,
              terms: DynamicsTerms) -> None:
        """Advance eq. (13)-(15) over one interval (scheme in the module docstring)."""
        h_K2, h_K3, theta_h, solver = self._for_step(h)
        Minv, b = acceleration_terms(v, terms)
        u_s = self._Minv.dot(tau - self._b)
        u_e = Minv.dot(tau - b)
        dv = 0.5 * h * (u_s + u_e)
        dq = h * h * (u_s / 3.0 + u_e / 6.0)
        c = q - self._z1 - h * self._z2 - dq - 0.5 * h * h * self._z3
        e = solver.solve(c)
        if self._linear:
            s2 = s3 = e
        else:
            s2 = signed_power(e, self._alpha2)
            s3 = signed_power(e, self._alpha3)
        z3 = self._z3 + h_K3 * s3
        d2 = h * self._z3 + theta_h * (z3 - self._z3) + h_K2 * s2
        self._z2 = self._z2 + dv + d2
        self._z3 = z3
        self._z1 = q - e
        self._Minv, self._b = Minv, b
        self._tau_d_hat = terms.M.dot(z3)

    def _rebase(self, q: np.ndarray, v: np.ndarray, before: DynamicsTerms,
                after: DynamicsTerms) -> None:
        """A new model (payload): keep ``z1``, ``z2`` and the estimate ``tau_hat_d = M z3``,
        so ``z3 = M_new^-1 tau_hat_d``; the interval's start terms from the new model."""
        self._Minv, self._b = acceleration_terms(v, after)
        self._z3 = self._Minv.dot(before.M.dot(self._z3))

    def state(self) -> Dict[str, np.ndarray]:
        """Return the states of eq. (13)-(15) by name.

        Returns:
            ``{'z1': q_hat [rad], 'z2': q_dot_hat [rad/s], 'z3': M^-1 tau_hat_d [rad/s²]}``.
        """
        return {'z1': self._z1.copy(), 'z2': self._z2.copy(), 'z3': self._z3.copy()}
