"""Signed power of eq. (16) and the implicit (backward-Euler) correction solve of the FTOs.

The finite-time observers, eq. (13)-(15), (18)-(19) and (24)-(25), correct their states with
terms ``K_i ⌊e⌋^{alpha_i}`` where, element-wise (eq. (16))::

    ⌊x⌋^a = |x|^a sgn(x)

Evaluated explicitly with a fixed step, ``⌊e⌋^{2 alpha - 1}`` (exponent near 0, a near-sign
function) chatters (MATH.md, "Discretization"). Integrating the corrections implicitly
instead means solving, for the new error ``x`` of each joint, the scalar equation::

    x + a_1 ⌊x⌋^{b_1} + a_2 ⌊x⌋^{b_2} + ... = c          (a_i >= 0, b_i > 0)

The left side ``f(x)`` is odd, continuous and strictly increasing, so the root is unique, has
the sign of ``c`` and its magnitude ``y`` lies in ``[0, |c|]``. :func:`solve_signed_power_sum`
finds ``y`` by a safeguarded Newton iteration in ``u = ln y``, on
``g(u) = e^u + sum a_i e^{b_i u} - |c|``, with a bracket that every evaluation shrinks and a
bisection step whenever Newton would leave it; all joints are iterated together as numpy
arrays (the only Python loop is over iterations). The logarithmic variable removes the
difficulty at 0: in ``y`` the derivative ``a b y^{b - 1}`` is infinite at ``y = 0`` for
``b < 1``, whereas ``g(u)`` is smooth, increasing and convex, so Newton started at the
bracket's upper end converges monotonically. ``c = 0`` gives ``x = 0``, and so does a root
too small for a double (e.g. ``0.005 |x|^0.001 = 1e-3`` needs ``|x| = 0.2^1000``).
"""

from typing import Sequence

import numpy as np

#: Default relative tolerance on the root's magnitude.
RTOL = 1e-14
#: Iteration bound. Bisection in u = ln y alone would need about 60 halvings across the whole
#: double range; Newton converges in fewer than 8 iterations, so this is not reached.
MAX_ITER = 200


def signed_power(x, a) -> np.ndarray:
    """Return ⌊x⌋^a = |x|^a sgn(x) of eq. (16), element-wise.

    Args:
        x: Values (any units); scalar or array.
        a: Exponent(s) > 0, broadcast against ``x``.

    Returns:
        An array of the broadcast shape, in the units of ``x`` raised to ``a``.
    """
    x = np.asarray(x, dtype=float)
    return np.sign(x) * np.abs(x) ** a


def solve_signed_power_sum(c, coefficients: Sequence, exponents: Sequence, *,
                           guess=None, rtol: float = RTOL,
                           max_iter: int = MAX_ITER) -> np.ndarray:
    """Solve ``x + sum_i a_i ⌊x⌋^{b_i} = c`` for ``x``, element-wise (vectorized).

    This is the backward-Euler step of the FTO corrections (see the module docstring and the
    observer modules for how ``a_i`` and ``c`` are formed from the gains, the step and the
    measurements). Terms with ``b_i = 1`` are linear and merged into ``x``'s coefficient; if no
    other term is left (alpha = 1) the solution is ``c`` divided by it, without iterating.

    Args:
        c: Right-hand sides, shape ``(n,)`` (or a scalar).
        coefficients: Sequence of the ``a_i`` >= 0, each a scalar or shape ``(n,)``.
        exponents: Sequence of the ``b_i`` > 0 (same length as ``coefficients``), each a
            scalar or shape ``(n,)``.
        guess: Optional starting point (e.g. the previous sample's solution), used where it
            has the sign of ``c`` and lies in the bracket; it changes only the iteration count.
        rtol: Relative tolerance on ``|x|``.
        max_iter: Bound on the number of iterations.

    Returns:
        ``x`` with the broadcast shape of ``c`` and the coefficients, as a new float array.

    Raises:
        ValueError: If the coefficient and exponent sequences differ in length, a coefficient
            is negative or an exponent is not positive (a programming error: the observers
            validate their gains before they get here).
    """
    if len(coefficients) != len(exponents):
        raise ValueError('coefficients and exponents must have the same length')
    c, *terms = np.broadcast_arrays(np.asarray(c, dtype=float), *coefficients, *exponents)
    A = np.array(terms[:len(coefficients)], dtype=float).reshape((-1,) + c.shape)
    B = np.array(terms[len(coefficients):], dtype=float).reshape((-1,) + c.shape)
    if A.size and (np.min(A) < 0 or np.min(B) <= 0):
        raise ValueError('coefficients must be >= 0 and exponents > 0')
    # Merge the linear terms into x's coefficient and divide it out.
    linear = B == 1.0
    scale = 1.0 + np.sum(np.where(linear, A, 0.0), axis=0)
    A = np.where(linear, 0.0, A) / scale
    active = A > 0
    if not np.any(active):
        return c / scale
    target = np.abs(c) / scale
    m = A.shape[0] + 1
    with np.errstate(divide='ignore', over='ignore', under='ignore', invalid='ignore'):
        # Bracket of the magnitude y: each term alone reaching |c| bounds the root above, every
        # term at most |c| / m bounds it below, so g(lo) <= 0 <= g(hi).
        inv_b = 1.0 / B
        safe_a = np.where(active, A, 1.0)
        zero = target == 0
        t = np.where(zero, 1.0, target)
        hi = np.minimum(t, np.min(np.where(active, (t / safe_a) ** inv_b, np.inf), axis=0))
        lo = np.minimum(t / m, np.min(np.where(active, (t / (m * safe_a)) ** inv_b, np.inf),
                                      axis=0))
        # c == 0 (x = 0) and roots that underflow (hi == 0) are answered with 0; meanwhile they
        # carry a dummy problem whose root is exactly y = 1 (u = 0), where Newton stands still.
        zero = zero | (hi <= 0)
        t = np.where(zero, 1.0 + A.sum(axis=0), t)
        hi = np.where(zero, 1.0, hi)
        lo = np.where(zero, 1.0, lo)
        u_hi = np.log(hi)
        u_lo = np.maximum(np.log(lo), _LOG_TINY)
        # Relative tolerance on y is absolute on u, but not below u's own rounding.
        tol = rtol + _EPS4 * np.maximum(np.abs(u_lo), np.abs(u_hi))
        u = u_hi
        if guess is not None:
            guess = np.broadcast_to(np.asarray(guess, dtype=float), c.shape)
            u_g = np.log(np.abs(guess))
            u = np.where((np.sign(guess) == np.sign(c)) & (u_g > u_lo) & (u_g < u_hi), u_g, u)
        # Newton in u = ln y, where g(u) = e^u + sum a_i e^{b_i u} - |c| is increasing and
        # convex: started at the upper bound it decreases monotonically onto the root (from
        # below the root its first step lands above it). The bracket guards against rounding;
        # a step leaving it is replaced by bisection.
        AB = A * B
        for _ in range(max_iter):
            y = np.exp(u)
            yb = np.exp(B * u)
            g = y + (A * yb).sum(axis=0) - t
            u_hi = np.where(g > 0, u, u_hi)
            u_lo = np.where(g < 0, u, u_lo)
            u_new = u - g / (y + (AB * yb).sum(axis=0))
            u_new = np.where((u_new >= u_lo) & (u_new <= u_hi), u_new, 0.5 * (u_lo + u_hi))
            done = (np.abs(u_new - u) <= tol).all()
            u = u_new
            if done:
                break
        y = np.exp(u)
        if np.any(np.abs(u) > _POLISH_ABOVE):
            # One Newton step on g(y) itself recovers the digits exp(u) loses for large |u|.
            yb = y ** B
            y_pol = y - (y + (A * yb).sum(axis=0) - t) / (1.0 + (AB * yb).sum(axis=0) / y)
            y = np.where(np.isfinite(y_pol) & (y_pol > 0), y_pol, y)
    return np.where(zero, 0.0, np.sign(c) * y)


#: Four units of roundoff, the floor of the convergence test in u = ln y.
_EPS4 = 4.0 * float(np.finfo(float).eps)
#: Log of the smallest positive double, the floor of the bracket in u = ln y.
_LOG_TINY = float(np.log(np.nextafter(0.0, 1.0)))
#: Beyond this |ln y| exp(u) loses more than ~3e-15 relative and a final polish step is taken.
_POLISH_ABOVE = 30.0
