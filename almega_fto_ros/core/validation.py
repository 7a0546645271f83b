"""Validation of per-joint parameter values, shared by the model, friction, controller and
observers."""

import numpy as np

from ..errors import JointCountError, ParameterError


def as_vector(name: str, value, n: int, *, positive: bool = False,
              nonnegative: bool = False) -> np.ndarray:
    """Convert a scalar or a length-``n`` sequence to a finite float vector of length ``n``.

    Args:
        name: Parameter name, for the error message.
        value: A scalar (broadcast to all joints) or a sequence of ``n`` numbers.
        n: Expected length (number of joints).
        positive: Require every element > 0.
        nonnegative: Require every element >= 0.

    Returns:
        A new float array of shape ``(n,)``.

    Raises:
        ParameterError: On a non-numeric, non-finite or out-of-sign value;
            :class:`~almega_fto_ros.errors.JointCountError` on a wrong length.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, f'a number or a list of {n} numbers') from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise JointCountError(name, value, f'a number or a list of {n} numbers (one per joint)',
                              n)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, 'finite numbers')
    if positive and not np.all(arr > 0):
        raise ParameterError(name, value, 'every element > 0')
    if nonnegative and not np.all(arr >= 0):
        raise ParameterError(name, value, 'every element >= 0')
    return arr


def integer_at_least(name: str, value, least: int, expected: str) -> int:
    """Return ``value`` as an int >= ``least`` (an integral float is accepted)."""
    if isinstance(value, (bool, np.bool_)):
        raise ParameterError(name, value, expected)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        value = int(value)
    if not isinstance(value, (int, np.integer)) or value < least:
        raise ParameterError(name, value, expected)
    return int(value)
