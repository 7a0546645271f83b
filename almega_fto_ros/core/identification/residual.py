"""Observers on a contact-free recording: the phantom torque a model error produces."""

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ...errors import ParameterError
from ..estimation.stream import DEFAULT_MAX_GAP
from ..dynamics.model import RobotModel
from ..estimation.observers import make_observer
from .samples import check_arrays


@dataclass
class ObserverResidual:
    """The disturbance an observer estimates on a contact-free recording ("phantom torque").

    Attributes:
        observer: The observer's registry name.
        rms: RMS of tau_hat_d per joint over the selected samples [N·m].
        max: Largest |tau_hat_d| per joint over them [N·m].
        samples: Number of selected samples.
        resets: Re-initialisations of the observer (the first sample and gaps > max_gap).
        tau_hat: The estimate at every sample [N·m], (N, n).
    """

    observer: str
    rms: np.ndarray
    max: np.ndarray
    samples: int
    resets: int
    tau_hat: np.ndarray = field(repr=False)


def observer_residual(model: RobotModel, t, q, v, tau, observer: str = 'gmo', *,
                      t_from: Optional[float] = None, max_gap: float = DEFAULT_MAX_GAP,
                      rate_hz: Optional[float] = None, **gains) -> ObserverResidual:
    """Run an observer over a recording and return the RMS and max of its estimate.

    On contact-free data the true disturbance is zero, so the estimate is the model error the
    observer sees. The observer runs over every sample (the rules of
    :class:`..estimation.stream.EstimationStream`: the step is the stamp difference, an integer
    number of nominal periods when the stamps lie on the grid; a gap longer than
    ``max_gap`` re-initialises it, a shorter one is bridged with the sample's torque held);
    the figures cover the samples with ``t >= t_from``.

    Args:
        model: The model the observer uses (copied).
        t: Sample stamps [s], (N,).
        q: Joint positions [rad], (N, n).
        v: Joint velocities [rad/s], (N, n).
        tau: Joint torques [N·m], (N, n).
        observer: Registry name (:data:`..estimation.observers.OBSERVERS`).
        t_from: First time counted [s]; default the first sample.
        max_gap: Longest gap bridged [s].
        rate_hz: Nominal sample rate [Hz] (the stream's ``rate_hz``); default the inverse
            of the median stamp step.
        **gains: The observer's gains (e.g. ``K0=100``).

    Returns:
        The :class:`ObserverResidual`.

    Raises:
        ParameterError: On malformed arrays, an unknown observer or invalid gains.
    """
    t, q, v, tau = check_arrays(t, q, v, tau)
    if q.shape[1] != model.n:
        raise ParameterError('q', q.shape, f'{model.n} columns (the model\'s joints)')
    obs = make_observer(observer, model.copy(), **gains)
    if rate_hz is None:
        period = float(np.median(np.diff(t)))
    elif math.isfinite(rate_hz) and rate_hz > 0:
        period = 1.0 / float(rate_hz)
    else:
        raise ParameterError('rate_hz', rate_hz, 'a rate > 0 [Hz]')
    period_ns = int(round(period * 1e9))
    ns = np.round(t * 1e9).astype(np.int64)
    out = np.zeros_like(q)
    resets = 0
    last = None
    for k in range(t.size):
        if last is not None and ns[k] - last > int(round(max_gap * 1e9)):
            last = None
        if last is None:
            obs.reset(q[k], v[k])
            resets += 1
        else:
            periods = (ns[k] - last) / period_ns
            h = (round(periods) * period if abs(periods - round(periods)) < 1e-6
                 else (ns[k] - last) / 1e9)
            obs.update(q[k], v[k], tau[k], h)
        last = ns[k]
        out[k] = obs.tau_d_hat
    sel = t >= (t[0] if t_from is None else t_from)
    if not np.any(sel):
        raise ParameterError('t_from', t_from, f'a time <= the last sample {t[-1]:g} s')
    est = out[sel]
    return ObserverResidual(observer, np.sqrt(np.mean(est ** 2, axis=0)),
                            np.max(np.abs(est), axis=0), int(np.count_nonzero(sel)), resets,
                            out)
