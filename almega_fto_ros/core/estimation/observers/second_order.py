"""What the two second-order FTOs share: exponents and the implicit equation of one step.

The reduced-order FTO, eq. (18)-(19), and the momentum FTO, eq. (24)-(25), have the same
structure, z1_dot = z2 + (known input) + K1 ⌊e⌋^alpha1, z2_dot = K2 ⌊e⌋^alpha2, with
alpha1 = alpha and alpha2 = 2 alpha - 1; they differ in what e measures (q_dot - z1 or
p - z1) and in the known input. Their step therefore solves the same implicit equation
x + h K1 ⌊x⌋^alpha1 + theta h^2 K2 ⌊x⌋^alpha2 = c for the new error x (module docstrings of
``fto_reduced`` and ``fto_momentum``).
"""

from typing import NamedTuple

import numpy as np

from .base import Observer
from .implicit import SignedPowerSum


class StepCoefficients(NamedTuple):
    """What the step derives from the gains and h alone (see ``Observer._for_step``)."""

    h_K2: np.ndarray            # h K2, the gain of ⌊e_k⌋^{alpha2} in z2 [1/s]
    solver: SignedPowerSum      # x + h K1 ⌊x⌋^{alpha1} + theta h^2 K2 ⌊x⌋^{alpha2} = c


class SecondOrderFTO(Observer):
    """Base of the reduced-order and momentum FTOs (gains K1, K2, alpha, theta)."""

    def _gains_changed(self) -> None:
        """Derive the exponents alpha1 = alpha, alpha2 = 2 alpha - 1."""
        alpha = self._gains['alpha']
        self._alpha1 = alpha
        self._alpha2 = 2.0 * alpha - 1.0
        self._linear = bool(np.all(alpha == 1.0))   # then ⌊e⌋^{alpha2} = e

    def _step_coefficients(self, h: float) -> StepCoefficients:
        """Return ``h K2`` and the implicit equation of step ``h``."""
        K1, K2, theta = self._gains['K1'], self._gains['K2'], self._gains['theta']
        return StepCoefficients(h * K2, SignedPowerSum((h * K1, theta * h * h * K2),
                                                       (self._alpha1, self._alpha2),
                                                       (self.n,)))
