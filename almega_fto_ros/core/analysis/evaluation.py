"""Score a run: the metrics tables of a closed-loop run, from time series and its events.

Both ``simulate`` (from a :class:`RunResult`) and the bag report (from recorded topics) call
:func:`evaluate`, so they print the same figures for the same data.

Events come from the simulator's disturbance configuration: a ``step`` gives a settling-time
measurement, ``pulse`` and ``tool_force`` windows are the intervals in which a collision flag is
expected (detection delay is measured from their start; a flag outside them is a false positive).
"""

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

from . import metrics
from ..params import disturbance_groups


@dataclass
class Event:
    """A disturbance event of the scenario.

    Attributes:
        kind: ``step``, ``pulse`` or ``tool_force``.
        name: The disturbance's name in the configuration.
        t_start: Start [s].
        t_end: End [s] (``inf`` for a step).
        size: Per-joint step size [N·m] (steps only).
    """

    kind: str
    name: str
    t_start: float
    t_end: float
    size: Optional[np.ndarray] = None


def events_from_params(sim_values: dict, n: int) -> List[Event]:
    """Return the events of the active disturbances of ``almega_sim`` parameters."""
    groups = disturbance_groups(sim_values)
    events = []
    for name in sim_values.get('disturbances', []):
        g = groups.get(name, {})
        kind = g.get('type')
        t0 = float(g.get('t_start', 0.0))
        if kind == 'step':
            events.append(Event('step', name, t0, np.inf,
                                np.broadcast_to(np.asarray(g.get('value', 0.0), float),
                                                (n,)).copy()))
        elif kind in ('pulse', 'tool_force'):
            events.append(Event(kind, name, t0, t0 + float(g.get('duration', 0.1))))
    return events


#: Samples before this time are the observer's initial transient and are not scored [s].
TRANSIENT = 0.5


def evaluate(joint_names: Sequence[str], t: np.ndarray, q_des: np.ndarray, q: np.ndarray,
             tau_d: np.ndarray, tau_hat: Dict[str, np.ndarray], events: Sequence[Event],
             collision: Optional[np.ndarray] = None,
             t_from: float = TRANSIENT) -> Dict[str, metrics.MetricsTable]:
    """Compute the metrics tables of a run.

    Args:
        joint_names: Row labels.
        t: Sample times [s].
        q_des: Reference [rad], (N, n).
        q: Measured positions [rad], (N, n).
        tau_d: True disturbance [N·m], (N, n).
        tau_hat: Estimates per observer [N·m], each (N, n).
        events: Scenario events (steps are excluded from the steady-state error windows for
            0.1 s after they occur).
        collision: The latched collision flag of the primary observer, (N,).
        t_from: Start of the scored window [s].

    Returns:
        ``{'tracking': table, '<observer>': table, ...}``.
    """
    tables = {}
    events = [ev for ev in events if ev.t_start <= t[-1]]  # events after the run's end
    tr = metrics.tracking_error_stats(t, q_des, q, t_from=0.0)
    tables['tracking'] = (metrics.MetricsTable(list(joint_names), 'tracking error q_des - q')
                          .add('rms', tr.rms, 'rad').add('max', tr.max_abs, 'rad')
                          .add('relative', tr.relative_percent, '%'))
    steady = t >= t_from
    for ev in events:
        if ev.kind == 'step':
            steady &= ~((t >= ev.t_start) & (t < ev.t_start + 0.1))
        else:
            steady &= ~((t >= ev.t_start) & (t < ev.t_end + 0.1))
    for name, est in tau_hat.items():
        table = metrics.MetricsTable(list(joint_names), f'{name}: tau_hat_d - tau_d')
        if steady.any():
            st = metrics.estimation_error_stats(t[steady], tau_d[steady], est[steady])
            table.add('rms', st.rms, 'N·m').add('max', st.max_abs, 'N·m')
        else:  # a run shorter than the transient has no steady-state figure
            table.add('rms', np.nan, 'N·m').add('max', np.nan, 'N·m')
        for ev in events:
            if ev.kind == 'step':
                ts = metrics.settling_time(t, tau_d, est, ev.t_start, ev.size)
                table.add(f'settle 2% {ev.name}', ts * 1e3, 'ms')
        tables[name] = table
    if collision is not None:
        # Every event may legitimately raise the flag; it is latched, so a window lasts to
        # the end of the run.
        table = metrics.MetricsTable(['all'], 'collision detection')
        windows = [(ev.t_start, float(t[-1])) for ev in events]
        for ev in events:
            delay = metrics.detection_delay(t, collision, ev.t_start)
            table.add(f'delay {ev.name}', delay * 1e3, 'ms')
        fp = metrics.false_positives(t, collision, windows)
        table.add('false positives', fp.count).add('flagged outside events', fp.duration, 's')
        tables['collision'] = table
    return tables
