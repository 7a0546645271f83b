"""Collision thresholds per joint from a contact-free residual (``calibrate``'s rule, ``tune``'s).

On a contact-free motion the observer's residual is the phantom external torque (model error
and sensor noise). Its peak per joint, times a margin, is the contact threshold; the collision
threshold is a further factor above it::

    contact_i   = max(margin * peak_i, floor)
    collision_i = collision_ratio * contact_i

(with a percentile P, the P-th percentile of |residual| replaces the peak). Thresholds are
valid for the observer, gains and model they were measured with.
"""

from typing import Dict, Optional, Tuple

import numpy as np

from ..core import params as P
from ..core.scenario import OBSERVER_GAINS
from ..errors import ParameterError
from .replay import Replay


def thresholds(residual: np.ndarray, margin: float = 1.5, collision_ratio: float = 1.5,
               floor: float = 0.5, percentile: Optional[float] = None
               ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (peak, contact, collision) per joint [N·m] of a contact-free residual (N, n).

    Args:
        residual: tau_hat_d [N·m], (N, n); rows with a non-finite value are left out.
        margin: Contact threshold over the peak (>= 1).
        collision_ratio: Collision threshold over the contact threshold (>= 1).
        floor: Smallest contact threshold [N·m] (>= 0).
        percentile: Use this percentile of |residual| instead of the peak (None: the peak).

    Raises:
        ParameterError: On a margin or ratio < 1, a negative floor, a percentile outside
            (0, 100] or no finite sample.
    """
    if not (np.isfinite(margin) and margin >= 1):
        raise ParameterError('--margin', margin, 'a factor >= 1')
    if not (np.isfinite(collision_ratio) and collision_ratio >= 1):
        raise ParameterError('--collision-ratio', collision_ratio, 'a factor >= 1')
    if not (np.isfinite(floor) and floor >= 0):
        raise ParameterError('--floor', floor, 'a torque >= 0 [N·m]')
    if percentile is not None and not 0 < percentile <= 100:
        raise ParameterError('--percentile', percentile, 'a percentile in (0, 100]')
    r = np.abs(residual[np.all(np.isfinite(residual), axis=1)])
    if not len(r):
        raise ParameterError('residual', 'no finite sample', 'a scored contact-free part')
    peak = r.max(axis=0) if percentile is None else np.percentile(r, percentile, axis=0)
    contact = np.maximum(margin * peak, floor)
    return peak, contact, collision_ratio * contact


def params_tree(rep: Replay, contact: np.ndarray, collision: np.ndarray) -> Dict[str, dict]:
    """Return the ``fto_observer`` params tree of a replay's thresholds [N·m]: the observer,
    its gains, the thresholds (4 decimals) and the detector's hysteresis and duration."""
    values = rep.scenario.values[P.OBSERVER]
    body = {'observer': rep.observer}
    for gain in OBSERVER_GAINS[rep.observer]:
        value = values[gain]
        body[gain] = [float(x) for x in value] if isinstance(value, list) else float(value)
    body['collision'] = {'contact_threshold': [round(float(x), 4) for x in contact],
                         'collision_threshold': [round(float(x), 4) for x in collision],
                         'hysteresis_ratio': float(values['collision.hysteresis_ratio']),
                         'min_duration': float(values['collision.min_duration'])}
    return {P.OBSERVER: {'ros__parameters': body}}


__all__ = ['params_tree', 'thresholds']
