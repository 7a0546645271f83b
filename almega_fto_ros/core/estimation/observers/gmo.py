"""Generalized-momentum observer (GMO), the paper's baseline, eq. (5)-(9).

Continuous time (De Luca & Mattone 2003; the paper prints eq. (5) and (8) without their dots)::

    p_hat_dot = tau + C^T q_dot - G - tau_f + r                       (5)
    r         = K0 (p - p_hat),     tau_hat_d = r                     (6)

equivalently ``r = K0 (p - p(0) - int_0^t (tau + C^T q_dot - G - tau_f + r) ds)`` (7), and,
since ``p_dot = tau + C^T q_dot - G - tau_f + tau_d`` (eq. (23)), ``r_dot = K0 (tau_d - r)``
(8): a first-order lag ``tau_hat_d = K0 / (s + K0) tau_d`` per joint (9).

Discretization, over the interval ``(t_{k-1}, t_k]`` of length h (see ``base``)::

    p_hat_k = p_hat_{k-1} + h tau_k + Phi_k
              + h ((1 - theta) r_{k-1} + theta r_k)
    r_k     = K0 (p_k - p_hat_k)

with ``p = M q_dot`` at the samples and ``Phi_k`` the integral of
``phi = C^T q_dot - G - tau_f`` over the interval. The zero-order-hold torque integrates
exactly (``h tau_k``); ``Phi_k`` is the trapezoid rule for ``C^T q_dot - G`` plus the exact
friction integral for a velocity linear between the samples (``base.PhiIntegral``, as in the
momentum FTO), and the observer's own estimate enters with the theta-method; the two lines
are linear in ``r_k`` and solved in closed form,
``r_k = K0 (p_k - p_hat_{k-1} - h tau_k - Phi_k - h (1 - theta) r_{k-1}) / (1 + theta K0 h)``.

Why theta = 0.5 (trapezoid) by default: the momentum increment the observer sees over an
interval carries the AVERAGE of tau_d over it, i.e. tau_d half a sample late; the trapezoid
on ``r`` shifts ``r`` half a sample ahead, and the two cancel, so that the discrete observer
follows eq. (9). Measured on a 1-DoF rotor (exact plant), K0 = 100 /s, h = 1 ms: on
``tau_d = sin t`` the RMS error is 0.0070710 N·m against ``|s / (s + K0)| / sqrt(2)`` =
0.0070707 N·m, while backward Euler (theta = 1) gives 0.00742 (+5 %); on a ramp the
trapezoid lags by 1/K0 as in continuous time, backward Euler by 1/K0 + h/2 and an explicit
rule by 1/K0 - h/2. The recursion's pole ``(1 - (1 - theta) K0 h) / (1 + theta K0 h)`` is
negative (a decaying sample-to-sample alternation) when ``(1 - theta) K0 h > 1``: with the
trapezoid that means K0 > 2 / h; raise theta towards 1 for such stiff gains.
"""

from typing import ClassVar, Dict, NamedTuple

import numpy as np

from ...dynamics.model import DynamicsTerms
from .base import GainSpec, Observer, PhiIntegral, positive_gain, theta_spec


class _StepCoefficients(NamedTuple):
    """What the GMO's step derives from the gains and h alone (see ``Observer._for_step``)."""

    h_lag: np.ndarray       # h (1 - theta), weight of r_{k-1} [s]
    h_theta: np.ndarray     # h theta, weight of r_k [s]
    denominator: np.ndarray  # 1 + theta K0 h [-]


class GMO(Observer):
    """Generalized-momentum observer, eq. (5)-(9): ``tau_hat_d = r``, a first-order lag.

    Gains: ``K0`` [1/s] (bandwidth per joint), ``theta`` [-] (discretization weight, see the
    module docstring).
    """

    name: ClassVar[str] = 'gmo'
    GAINS: ClassVar[Dict[str, GainSpec]] = {
        'K0': positive_gain(100.0, 'observer bandwidth K0 of eq. (6) [1/s]'),
        'theta': theta_spec(0.5),
    }

    def _gains_changed(self) -> None:
        """Keep the estimate continuous when K0 changes at run time.

        Eq. (6) scales the momentum error by K0, so a new K0 would rescale ``r`` at once;
        ``p_hat`` is shifted instead so that ``K0_new (p - p_hat) = r`` still holds at the last
        sample (bumpless change).
        """
        K0 = self._gains['K0']
        if getattr(self, '_initialized', False):
            self._p_hat = self._p_hat + self._r / self._K0_used - self._r / K0
        self._K0_used = K0.copy()

    def _step_coefficients(self, h: float) -> _StepCoefficients:
        """Return the weights of the scheme (module docstring) for step ``h``."""
        K0, theta = self._gains['K0'], self._gains['theta']
        return _StepCoefficients(h * (1.0 - theta), h * theta, 1.0 + theta * K0 * h)

    def _reset(self, q: np.ndarray, v: np.ndarray, tau_d0: np.ndarray,
               terms: DynamicsTerms) -> None:
        """Start with ``r = tau_d0`` and ``p_hat = p - tau_d0 / K0`` (eq. (6) holds)."""
        self._phi = PhiIntegral(self.model.friction)
        p = self._phi.start(v, terms)
        self._r = tau_d0.copy()
        self._p_hat = p - tau_d0 / self._gains['K0']
        self._tau_d_hat = self._r.copy()

    def _step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float,
              terms: DynamicsTerms) -> None:
        """Advance eq. (5)-(6) over one interval (scheme in the module docstring)."""
        K0 = self._gains['K0']
        h_lag, h_theta, denominator = self._for_step(h)
        p, phi_integral = self._phi.step(v, terms, h)
        predicted = self._p_hat + h * tau + phi_integral + h_lag * self._r
        r = K0 * (p - predicted) / denominator
        self._p_hat = predicted + h_theta * r
        self._r = r
        self._tau_d_hat = r.copy()

    def _rebase(self, q: np.ndarray, v: np.ndarray, before: DynamicsTerms,
                after: DynamicsTerms) -> None:
        """A new model (payload): shift ``p_hat`` by the change of ``p`` at the last sample,
        so that ``r = K0 (p - p_hat)`` is unchanged, and restart the integral there."""
        p_new = self._phi.start(v, after)
        self._p_hat = self._p_hat + (p_new - before.M.dot(v))

    def state(self) -> Dict[str, np.ndarray]:
        """Return ``{'p_hat': p_hat [N·m·s], 'r': r = tau_hat_d [N·m]}`` of eq. (5)-(6)."""
        return {'p_hat': self._p_hat.copy(), 'r': self._r.copy()}
