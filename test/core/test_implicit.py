"""The signed power of eq. (16) and the implicit solve of the FTO discretizations
(``core/estimation/observers/implicit.py``) against a scalar bisection to the last bit."""

import numpy as np

from almega_fto_ros.core.estimation.observers.implicit import signed_power, solve_signed_power_sum


def bisect_reference(c: float, a, b) -> float:
    """Scalar reference root of x + sum a_i |x|^b_i sgn(x) = c, by bisection to the last bit."""
    target = abs(c)

    def g(y):
        return y + sum(ai * y ** bi for ai, bi in zip(a, b)) - target

    lo, hi = 0.0, target
    while True:
        mid = np.sqrt(lo * hi) if lo > 0.0 and hi > 4.0 * lo else 0.5 * (lo + hi)
        if not lo < mid < hi:
            break
        if g(mid) > 0:
            hi = mid
        else:
            lo = mid
    return float(np.copysign(hi if abs(g(hi)) <= abs(g(lo)) else lo, c))


def test_signed_power_is_odd_and_zero_at_zero():
    """Check that ⌊x⌋^a (eq. 16) is odd, 0 at 0 and |x|^a for x > 0, also for tiny a."""
    x = np.array([-4.0, -1e-12, 0.0, 1e-12, 4.0])
    for a in (1e-3, 0.4, 0.7, 1.0):
        y = signed_power(x, a)
        np.testing.assert_array_equal(y, -signed_power(-x, a))
        assert y[2] == 0.0
        np.testing.assert_allclose(y[3:], x[3:] ** a, rtol=1e-15)


def test_implicit_solver_matches_scalar_bisection():
    """Check the vectorized solve against a scalar bisection on random inputs.

    Seeded: 300 draws of 6 joints with 1-3 terms, coefficients 1e-8..1e4, exponents
    0.001..1 (including exactly 1), right sides from 1e-300 to 1e3 of both signs and exact
    zeros. Relative error <= 5e-14 (the reference is exact to the last bit).
    """
    rng = np.random.default_rng(20240617)
    worst = 0.0
    for _ in range(300):
        c = rng.choice([-1.0, 1.0], 6) * 10.0 ** rng.uniform(-300, 3, 6)
        c[rng.integers(6)] = 0.0
        k = int(rng.integers(1, 4))
        a = [10.0 ** rng.uniform(-8, 4, 6) for _ in range(k)]
        b = [np.where(rng.random(6) < 0.15, 1.0, rng.uniform(1e-3, 1.0, 6)) for _ in range(k)]
        x = solve_signed_power_sum(c, a, b)
        for i in range(6):
            ref = bisect_reference(c[i], [ai[i] for ai in a], [bi[i] for bi in b])
            if abs(ref) < 1e-290:          # subnormal roots carry fewer digits
                assert abs(x[i] - ref) <= 1e-300
                continue
            worst = max(worst, abs(x[i] - ref) / abs(ref))
            assert np.sign(x[i]) == np.sign(c[i])
        assert np.all(x[c == 0] == 0.0)
    assert worst <= 5e-14, worst


def test_implicit_solver_edge_cases():
    """Check c = 0, tiny c, exponents near 0, underflowing roots and the linear case.

    Exponents near 0 (alpha2 = 2 alpha - 1 ~ 0) make the derivative of |x|^b infinite at 0:
    the roots still satisfy the equation to a relative residual of 1e-13. A root below the
    double range is returned as 0; alpha = 1 (all linear) gives the exact quotient.
    """
    cases = [((0.2, 0.005), (0.7, 0.4), [0.0, 1e-100, -1e-30, 1e-3, -50.0]),
             ((0.2, 1e-6), (0.7, 1e-3), [0.0, -1e-3, 2e-6, 1e-2, 7.0]),
             ((0.2, 0.005), (0.7, 0.02), [0.0, -1e-3, 1e-2, 7.0, 1e-5])]
    for a, b, c in cases:
        c = np.array(c)
        x = solve_signed_power_sum(c, a, b)
        assert x[0] == 0.0
        residual = x + a[0] * signed_power(x, b[0]) + a[1] * signed_power(x, b[1]) - c
        assert np.all(np.abs(residual[1:]) <= 1e-13 * np.abs(c[1:])), residual
        assert np.all(np.sign(x[1:]) == np.sign(c[1:]))
    # 0.005 |x|^0.001 = 1e-3 needs |x| = 0.2^1000 < 1e-300: the root underflows to 0.
    assert solve_signed_power_sum(np.array([1e-3]), (0.2, 0.005), (0.7, 1e-3))[0] == 0.0
    c = np.array([3.0, -2.0, 0.0, 1e-20])
    np.testing.assert_allclose(solve_signed_power_sum(c, (0.2, 0.005), (1.0, 1.0)),
                               c / (1.0 + 0.2 + 0.005), rtol=1e-15, atol=0.0)


def test_implicit_solver_is_vectorized():
    """Check that six joints solved in one call equal six one-joint calls.

    Relative 1e-14; a guess (the previous sample's root, of either sign) changes nothing but
    the iteration count.
    """
    rng = np.random.default_rng(7)
    c = rng.normal(size=6) * 10.0 ** rng.uniform(-9, 0, 6)
    a = (10.0 ** rng.uniform(-2, 1, 6), 10.0 ** rng.uniform(-4, -1, 6),
         10.0 ** rng.uniform(-7, -4, 6))
    b = (rng.uniform(0.7, 1.0, 6), rng.uniform(0.4, 1.0, 6), rng.uniform(0.1, 1.0, 6))
    x = solve_signed_power_sum(c, a, b)
    assert x.shape == (6,)
    single = [solve_signed_power_sum(c[i:i + 1], [ai[i:i + 1] for ai in a],
                                     [bi[i:i + 1] for bi in b])[0] for i in range(6)]
    np.testing.assert_allclose(x, single, rtol=1e-14)
    np.testing.assert_allclose(solve_signed_power_sum(c, a, b, guess=1.3 * x), x, rtol=1e-14)
    np.testing.assert_allclose(solve_signed_power_sum(c, a, b, guess=-x), x, rtol=1e-14)
