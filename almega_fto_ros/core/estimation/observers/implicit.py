"""Signed power of eq. (16) and the implicit (backward-Euler) correction solve of the FTOs.

The finite-time observers, eq. (13)-(15), (18)-(19) and (24)-(25), correct their states with
terms ``K_i ⌊e⌋^{alpha_i}`` where, element-wise (eq. (16))::

    ⌊x⌋^a = |x|^a sgn(x)

Evaluated explicitly with a fixed step, ``⌊e⌋^{2 alpha - 1}`` (exponent near 0, a near-sign
function) chatters (docs/MATH.md, "Discretization"). Integrating the corrections implicitly
instead means solving, for the new error ``x`` of each joint, the scalar equation::

    x + a_1 ⌊x⌋^{b_1} + a_2 ⌊x⌋^{b_2} + ... = c          (a_i >= 0, b_i > 0)

The left side ``f(x)`` is odd, continuous and strictly increasing, so the root is unique, has
the sign of ``c`` and its magnitude ``y`` lies in ``[0, |c|]``. Terms with ``b_i = 1`` are
linear: they are merged into the coefficient of ``x`` and divided out, so that with
alpha = 1 the solution is a quotient. Otherwise :class:`SignedPowerSum` finds ``y`` in the
variable ``u = ln y``, on::

    g(u) = e^u + sum_i a_i e^{b_i u} - |c|

The logarithm removes the difficulty at 0: in ``y`` the derivative ``a b y^{b - 1}`` is
infinite at ``y = 0`` for ``b < 1``, whereas ``g(u)`` is smooth, increasing and convex. The
iteration, per joint:

- Start at the root of the dominant term. Each term alone reaching ``|c|`` bounds the root
  above, every term at most ``|c| / m`` (``m`` terms) bounds it below, so
  ``u_hi = min(ln|c|, min_i (ln|c| - ln a_i) / b_i)`` and ``u_lo`` likewise bracket it; the
  start is ``u_hi``, the root of the term that dominates. Measured along closed-loop
  trajectories of the Almega arms (``bench``), this start converges in 2-3 iterations, the
  previous sample's root (an optional ``guess``) in as many or more.
- Halley steps ``u -= 2 g g' / (2 g'^2 - g g'')``, cubically convergent; ``g'`` and ``g''``
  come from the same exponentials as ``g``. A step that would leave the bracket (which every
  evaluation shrinks) is replaced by a Newton step, and, if that leaves it too, by
  bisection.
- Stop after a Halley step of ``|du| <= (rtol / B^2)^(1/3)`` with ``B = max(1, b_i)``: the
  error after a Halley step is ``C du^3`` with ``|C| = |g''^2 / (4 g'^2) - g''' / (6 g')|
  <= B^2 / 4`` for a sum of exponentials, hence below ``rtol / 4``. Any step below the
  absolute tolerance in ``u`` (``rtol`` plus four units of roundoff of ``u``) stops too.
- For ``|u| > 30``, where ``exp(u)`` loses digits, one Newton step on ``f`` in ``y`` itself.

``c = 0`` gives ``x = 0``, and so does a root too small for a double (e.g.
``0.005 |x|^0.001 = 1e-3`` needs ``|x| = 0.2^1000``).

The joints are solved one after the other with Python floats and the ``math`` module: for the
few joints of an arm that is several times faster than iterating numpy arrays, whose cost is
the per-call overhead (a fixed cost per operation whatever the length), and every joint stops
as soon as it has converged.
"""

import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

#: Default relative tolerance on the root's magnitude.
RTOL = 1e-14
#: Iteration bound. Bisection in u = ln y alone would need about 60 halvings across the whole
#: double range; Halley converges in 2-4 iterations, so this is not reached.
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
    return np.copysign(np.abs(x) ** a, x)


#: One nonlinear term of an element's equation, for the iteration: ``(b, a, a b, a b^2)``.
_Term = Tuple[float, float, float, float]
#: The same term, for the bracket: ``(ln a, 1 / b, ln(m) / b)`` (``m``: number of terms).
_Bound = Tuple[float, float, float]


class SignedPowerSum:
    """The equations ``x + sum_i a_i ⌊x⌋^{b_i} = c``, element-wise, with fixed ``a_i``, ``b_i``.

    Build it once for a set of coefficients and exponents (the observers rebuild it when their
    gains or the step change) and call :meth:`solve` for each right-hand side; the scheme is
    in the module docstring.

    Attributes:
        shape: Shape of the right-hand sides and solutions (the broadcast shape of the
            coefficients, exponents and the ``shape`` given).
        scale: ``1 + sum of the a_i whose b_i = 1`` (the merged linear terms), per element.
        linear: Whether no element has a nonlinear term left (then ``x = c / scale``).
    """

    shape: Tuple[int, ...]
    scale: np.ndarray
    linear: bool

    def __init__(self, coefficients: Sequence, exponents: Sequence,
                 shape: Tuple[int, ...] = ()) -> None:
        """Validate, broadcast and merge the terms.

        Args:
            coefficients: Sequence of the ``a_i`` >= 0, each a scalar or an array.
            exponents: Sequence of the ``b_i`` > 0 (same length as ``coefficients``), each a
                scalar or an array.
            shape: Shape of the right-hand sides, broadcast with the coefficients.

        Raises:
            ValueError: If the coefficient and exponent sequences differ in length, a
                coefficient is negative or an exponent is not positive (a programming
                error: the observers validate their gains before they get here).
        """
        if len(coefficients) != len(exponents):
            raise ValueError('coefficients and exponents must have the same length')
        k = len(coefficients)
        base, *terms = np.broadcast_arrays(np.zeros(shape), *coefficients, *exponents)
        self.shape = base.shape
        A = np.array(terms[:k], dtype=float).reshape((k,) + self.shape)
        B = np.array(terms[k:], dtype=float).reshape((k,) + self.shape)
        if A.size and (np.min(A) < 0 or np.min(B) <= 0):
            raise ValueError('coefficients must be >= 0 and exponents > 0')
        # Merge the linear terms into x's coefficient and divide it out.
        linear = B == 1.0
        self.scale = 1.0 + np.sum(np.where(linear, A, 0.0), axis=0)
        A = np.where(linear, 0.0, A) / self.scale
        self.linear = not np.any(A > 0)
        self._scale = self.scale.ravel().tolist()
        self._terms: List[Tuple[_Term, ...]] = []
        self._bounds: List[Tuple[_Bound, ...]] = []
        self._log_m: List[float] = []
        self._b_max: List[float] = []
        for a_j, b_j in zip(A.reshape(k, -1).T.tolist(), B.reshape(k, -1).T.tolist()):
            active = [(a, b) for a, b in zip(a_j, b_j) if a > 0]
            log_m = math.log(len(active) + 1)
            self._terms.append(tuple((b, a, a * b, a * b * b) for a, b in active))
            self._bounds.append(tuple((math.log(a), 1.0 / b, log_m / b) for a, b in active))
            self._log_m.append(log_m)
            self._b_max.append(max([1.0] + [b for a, b in active]))
        self._cubic_tol = self._cubic_tolerances(RTOL)
        self._no_guess = [None] * len(self._terms)

    def _cubic_tolerances(self, rtol: float) -> List[float]:
        """Return the Halley stopping threshold ``(rtol / B^2)^(1/3)`` of each element."""
        return [(rtol / (b * b)) ** (1.0 / 3.0) for b in self._b_max]

    def solve(self, c, guess=None, rtol: float = RTOL, max_iter: int = MAX_ITER) -> np.ndarray:
        """Return the solutions ``x`` for the right-hand sides ``c``.

        Args:
            c: Right-hand sides, broadcastable to :attr:`shape`.
            guess: Optional starting point (e.g. the previous sample's solution), used where
                it has the sign of ``c`` and lies in the bracket; it changes only the
                iteration count.
            rtol: Relative tolerance on ``|x|``.
            max_iter: Bound on the number of iterations per element.

        Returns:
            ``x``, a new float array of shape :attr:`shape`.
        """
        c = np.asarray(c, dtype=float)
        if c.shape != self.shape:
            c = np.broadcast_to(c, self.shape)
        if self.linear:
            return c / self.scale
        guesses = (self._no_guess if guess is None else
                   np.broadcast_to(np.asarray(guess, dtype=float), self.shape).ravel().tolist())
        cubic = self._cubic_tol if rtol == RTOL else self._cubic_tolerances(rtol)
        x = np.array([_solve_one(c_j, s_j, terms, bounds, log_m, cubic_j, rtol, max_iter, g_j)
                      for c_j, s_j, terms, bounds, log_m, cubic_j, g_j in zip(
                          c.ravel().tolist(), self._scale, self._terms, self._bounds,
                          self._log_m, cubic, guesses)])
        return x if x.shape == self.shape else x.reshape(self.shape)


def _solve_one(c: float, scale: float, terms: Tuple[_Term, ...], bounds: Tuple[_Bound, ...],
               log_m: float, cubic_tol: float, rtol: float, max_iter: int,
               guess: Optional[float]) -> float:
    """Solve one element's equation ``x + sum a_i ⌊x⌋^{b_i} = c / scale`` (module scheme).

    ``terms`` are the element's nonlinear terms ``(b, a, a b, a b^2)``, their coefficients
    already divided by ``scale``; ``bounds`` the same terms' ``(ln a, 1 / b, ln(m) / b)``.
    """
    t = abs(c) / scale
    if not terms or not 0.0 < t < math.inf:
        return 0.0 if t == 0.0 else c / scale
    # Bracket in u = ln y: no term may exceed |c| (above), all may reach |c| / m (below).
    log_t = math.log(t)
    u_hi = log_t
    u_lo = log_t - log_m
    for log_a, inv_b, log_m_inv_b in bounds:
        u_term = (log_t - log_a) * inv_b
        if u_term < u_hi:
            u_hi = u_term
        u_term -= log_m_inv_b
        if u_term < u_lo:
            u_lo = u_term
    if u_hi < LOG_TINY:
        return 0.0          # the root underflows
    if u_lo < LOG_TINY:
        u_lo = LOG_TINY
    # Relative tolerance on y is absolute on u, but not below u's own rounding
    # (max(|u_lo|, |u_hi|) = max(-u_lo, u_hi) since u_lo <= u_hi).
    tol = rtol + EPS4 * (u_hi if u_hi > -u_lo else -u_lo)
    u = u_hi
    if guess is not None and guess != 0.0 and (guess > 0.0) == (c > 0.0):
        u_guess = math.log(abs(guess))
        if u_lo < u_guess < u_hi:
            u = u_guess
    exp = math.exp
    for _ in range(max_iter):
        # g(u) = e^u + sum a e^{b u} - t and its first two derivatives.
        y = exp(u)
        g, d1, d2 = y - t, y, y
        for b, a, ab, ab2 in terms:
            w = exp(b * u)
            g += a * w
            d1 += ab * w
            d2 += ab2 * w
        if g > 0.0:
            u_hi = u
        elif g < 0.0:
            u_lo = u
        else:
            break
        den = d1 * d1 - 0.5 * g * d2
        u_new = u - g * d1 / den if den > 0.0 else math.nan       # Halley
        halley = u_lo <= u_new <= u_hi
        if not halley:
            u_new = u - g / d1                                      # Newton
            if not u_lo <= u_new <= u_hi:
                u_new = 0.5 * (u_lo + u_hi)                         # bisection
        du = u_new - u if u_new > u else u - u_new
        u = u_new
        if du <= tol or (halley and du <= cubic_tol):
            break
    y = exp(u)
    if u > POLISH_ABOVE or u < -POLISH_ABOVE:
        # One Newton step on f(y) itself recovers the digits exp(u) loses for large |u|.
        try:
            f, df = y - t, 0.0
            for b, a, ab, ab2 in terms:
                yb = y ** b
                f += a * yb
                df += ab * yb
            y_pol = y - f / (1.0 + df / y)
            if 0.0 < y_pol < math.inf:
                y = y_pol
        except (OverflowError, ZeroDivisionError):
            pass
    return y if c > 0.0 else -y


def solve_signed_power_sum(c, coefficients: Sequence, exponents: Sequence, *,
                           guess=None, rtol: float = RTOL,
                           max_iter: int = MAX_ITER) -> np.ndarray:
    """Solve ``x + sum_i a_i ⌊x⌋^{b_i} = c`` for ``x``, element-wise.

    This is the backward-Euler step of the FTO corrections (see the module docstring and the
    observer modules for how ``a_i`` and ``c`` are formed from the gains, the step and the
    measurements); a one-off :class:`SignedPowerSum`. Terms with ``b_i = 1`` are linear and
    merged into ``x``'s coefficient; if no other term is left (alpha = 1) the solution is
    ``c`` divided by it, without iterating.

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
    solver = SignedPowerSum(coefficients, exponents, np.shape(c))
    return solver.solve(c, guess=guess, rtol=rtol, max_iter=max_iter)


#: Four units of roundoff, the floor of the convergence test in u = ln y.
EPS4 = 4.0 * float(np.finfo(float).eps)
#: Log of the smallest positive double, the floor of the bracket in u = ln y.
LOG_TINY = float(np.log(np.nextafter(0.0, 1.0)))
#: Beyond this |ln y| exp(u) loses more than ~3e-15 relative and a final polish step is taken.
POLISH_ABOVE = 30.0
