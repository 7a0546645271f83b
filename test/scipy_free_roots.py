"""Closed-form settling times of the linear error dynamics, for the target tests."""

import math


def settling_double_pole(a: float, band: float = 0.02) -> float:
    """2 % settling [s] of e(t) = (1 + a t) exp(-a t), the step error of s^2 + 2a s + a^2.

    With K1 = 2a, K2 = a^2 (the paper's 200, 10000: a = 100 rad/s) a step d gives
    E(s) = d (s + 2a) / (s + a)^2, i.e. e(t) = d (1 + a t) exp(-a t). Solved by bisection.
    """
    lo, hi = 0.0, 50.0 / a
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if (1 + a * mid) * math.exp(-a * mid) > band:
            lo = mid
        else:
            hi = mid
    return hi


def settling_first_order(k0: float, band: float = 0.02) -> float:
    """2 % settling [s] of the GMO's first-order lag, e(t) = exp(-K0 t): ln(1/band)/K0."""
    return math.log(1.0 / band) / k0
