"""Report: a recorded run's configuration, its samples aligned, its metrics tables (the
``report`` command's library).

From a bag's contents (:func:`~almega_fto_ros.recording.samples.load_contents`) the run is
rebuilt and scored with the same code as ``simulate``
(:func:`~almega_fto_ros.core.analysis.evaluation.evaluate`): the configuration from the bag's
``almega_fto_ros`` record (:func:`run_config`, through
:func:`~almega_fto_ros.recording.run_config.run_parameters`; the packaged defaults without
one), the samples aligned by stamp, the reference q_des recomputed from the
``effort_controller`` parameters at the sample times (:func:`align`), the tables
(:func:`metrics_tables`) and, with a contact body recorded, the contact table
(:func:`contact_series`, :func:`contact_metrics_table`).
"""

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Union

import numpy as np

from ..core import params as P
from ..core.analysis.evaluation import Event, TRANSIENT, evaluate, events_from_params
from ..core.analysis.metrics import MetricsTable
from ..core.scenario import build_reference
from ..errors import AlmegaFtoError
from ..recording.run_config import run_parameters
from ..recording.samples import (align_contents, AlignedSamples, BagContents, check_topics,
                                 sample_times)
from ..recording.writer import METADATA_NAME

#: Label of the estimate when the bag does not say which observer produced it.
UNKNOWN_OBSERVER = 'fto_observer'


class ReportError(AlmegaFtoError):
    """A bag that cannot be reported: no reference, no sample in the scored window."""


@dataclass
class RunConfig:
    """What the bag's metadata says about the run (or the defaults when it says nothing).

    Attributes:
        scenario: Scenario name ('' when unknown).
        mode: ``realtime`` or ``lockstep`` ('' when unknown).
        rate_hz: Control rate [Hz] (None when unknown).
        observer: The primary observer's form, the label of its table.
        values: ``{node: completed parameters}`` of the three nodes; None without metadata.
        controller: ``effort_controller``'s completed parameters (the reference).
        from_metadata: Whether the bag carried ``params_yaml``.
    """

    scenario: str = ''
    mode: str = ''
    rate_hz: Optional[float] = None
    observer: str = UNKNOWN_OBSERVER
    values: Optional[Dict[str, dict]] = None
    controller: dict = field(default_factory=dict)
    from_metadata: bool = False


def run_config(metadata: Dict[str, Dict[str, str]],
               bag: Union[str, os.PathLike]) -> RunConfig:
    """Rebuild the run's configuration from the bag's Metadata records.

    Args:
        metadata: ``{record name: {key: value}}`` (``ReadStats.metadata``).
        bag: The bag, named in an error.

    Returns:
        The configuration (from :func:`~almega_fto_ros.recording.run_config.run_parameters`);
        the defaults (packaged system parameters for the reference, no events) when the bag
        carries none.

    Raises:
        BagConfigError: ``params_yaml`` is there but is not valid parameters.
    """
    recorded = run_parameters(metadata, bag)
    if recorded is None:
        from ..core.scenario import SYSTEM_FILE
        from ..resources import config_path
        defaults = P.node_params([config_path(SYSTEM_FILE)], P.CONTROLLER)
        return RunConfig(controller=P.with_defaults(P.CONTROLLER,
                                                    P.schema_params(P.CONTROLLER, defaults)))
    values = {node: P.with_defaults(node, recorded[node]) for node in P.NODES}
    record = metadata[METADATA_NAME]
    return RunConfig(scenario=record.get('scenario', ''), mode=record.get('mode', ''),
                     rate_hz=float(values[P.SIM]['rate_hz']),
                     observer=str(values[P.OBSERVER]['observer']), values=values,
                     controller=values[P.CONTROLLER], from_metadata=True)


def reference_positions(controller: dict, joint_names: Sequence[str],
                        t: np.ndarray) -> np.ndarray:
    """Return the controller's reference q_des [rad] at ``t``, in ``joint_names`` order.

    Args:
        controller: ``effort_controller``'s completed parameters.
        joint_names: The report's joints.
        t: Sample times [s], (N,).

    Returns:
        q_des, (N, n).

    Raises:
        ParameterError: The reference parameters are invalid.
    """
    names = list(controller.get('joint_names') or [])
    if not names:
        try:
            from ..core.scenario import build_model
            names = list(build_model(controller).joint_names)
        except AlmegaFtoError:
            names = list(joint_names)
    if sorted(names) != sorted(joint_names):
        names = list(joint_names)  # another robot than the controller's: positional
    ref = build_reference(controller, len(names))
    q_des = ref(t[:, None])[0]
    return q_des[:, [names.index(j) for j in joint_names]]


@dataclass
class ReportData:
    """A bag's run, aligned per sample (N samples, n joints): what :func:`evaluate` scores.

    Attributes:
        samples: The aligned series: joints, stamps, q, tau, tau_d, estimate, flag, unmatched.
        t: Sample times [s], (N,).
        q_des: Reference [rad], (N, n).
        tau_hat: ``{primary observer: estimate [N·m], (N, n)}``.
        events: The scenario's events.
        config: The run's configuration.
        contents: The raw series and read stats.
    """

    samples: AlignedSamples
    t: np.ndarray
    q_des: np.ndarray
    tau_hat: Dict[str, np.ndarray]
    events: List[Event]
    config: RunConfig
    contents: BagContents


def align(contents: BagContents, bag: Union[str, os.PathLike]) -> ReportData:
    """Align the series by stamp and rebuild the reference and the events.

    Args:
        contents: From :func:`~almega_fto_ros.recording.samples.read_contents`.
        bag: The bag (named in an error).

    Returns:
        The aligned run.

    Raises:
        SampleError: A required topic is missing or no stamp has all three series.
        BagConfigError: The metadata is unusable.
        ReportError: The reference cannot be rebuilt.
    """
    check_topics(contents)
    config = run_config(contents.metadata, bag)
    samples = align_contents(contents)
    n = len(samples.joint_names)
    t = sample_times(samples.stamps_ns, config.rate_hz)
    try:
        q_des = reference_positions(config.controller, samples.joint_names, t)
    except AlmegaFtoError as exc:
        raise ReportError(f'cannot rebuild the reference q_des: {exc}') from None
    events = events_from_params(config.values[P.SIM], n) if config.values is not None else []
    return ReportData(samples, t, q_des, {config.observer: samples.tau_hat}, events, config,
                      contents)


def metrics_tables(data: ReportData, t_from: float = TRANSIENT) -> Dict[str, MetricsTable]:
    """Return the metrics tables of the run, as ``simulate`` computes them.

    Args:
        data: The aligned run.
        t_from: Start of the scored estimation window [s].

    Returns:
        ``{'tracking': table, '<observer>': table, 'collision': table}`` (no collision
        table without the collision topic).

    Raises:
        ReportError: No sample in the scored window.
    """
    s = data.samples
    try:
        return evaluate(s.joint_names, data.t, data.q_des, s.q, s.tau_d, data.tau_hat,
                        data.events, s.collision, t_from=t_from)
    except AlmegaFtoError as exc:
        raise ReportError(f'cannot score the samples t = {data.t[0]:g} .. {data.t[-1]:g} s '
                          f'from --t-from {t_from:g} s: {exc}') from None


#: The contact body's ground truth and the controller's reaction state (issue 27).
CONTACT_WRENCH, CONTACT_PENETRATION = ('/almega_sim/contact_wrench',
                                       '/almega_sim/contact_penetration')
REACTION = '/effort_controller/reaction'


def contact_series(files: Sequence[Path], data: ReportData) -> Optional[tuple]:
    """Return the contact force (N, 3) [N], the penetration (N,) [m] at the sample stamps and
    the first reaction's flag-to-reaction time [s], or None without a contact topic.

    A sample without a contact message of its stamp counts as no contact.
    """
    from ..recording.reader import read_bag
    wanted = (CONTACT_WRENCH, CONTACT_PENETRATION, REACTION)
    force: Dict[int, tuple] = {}
    depth: Dict[int, float] = {}
    delay = float('nan')
    for path in files:
        for m in read_bag(path, wanted):
            if m.topic == REACTION:
                values = {kv.key: kv.value for kv in m.msg.status[0].values}
                if np.isnan(delay) and values.get('reaction_mode') not in (None, 'tracking'):
                    delay = float(values['flag_to_reaction_ms']) * 1e-3
                continue
            ns = m.msg.header.stamp.sec * 1_000_000_000 + m.msg.header.stamp.nanosec
            if m.topic == CONTACT_WRENCH:
                f = m.msg.wrench.force
                force[ns] = (f.x, f.y, f.z)
            else:
                v = m.msg.vector
                depth[ns] = float(np.sqrt(v.x * v.x + v.y * v.y + v.z * v.z))
    if not force:
        return None
    stamps = data.samples.stamps_ns.tolist()
    return (np.array([force.get(ns, (0.0, 0.0, 0.0)) for ns in stamps]),
            np.array([depth.get(ns, 0.0) for ns in stamps]), delay)


def contact_metrics_table(data: ReportData, force: np.ndarray, depth: np.ndarray,
                          delay: float) -> MetricsTable:
    """Return the contact table of the run (``simulate``'s, from the bag)."""
    from ..core.sim.contact import contact_from_params, contact_metrics, contact_table
    region = None
    if data.config.values is not None:
        body = contact_from_params(data.config.values[P.SIM])
        region = body.limits if body is not None else None
    return contact_table(contact_metrics(data.t, force, depth, data.samples.collision, delay),
                         region)


__all__ = ['CONTACT_PENETRATION', 'CONTACT_WRENCH', 'REACTION', 'ReportData', 'ReportError',
           'RunConfig', 'UNKNOWN_OBSERVER', 'align', 'contact_metrics_table', 'contact_series',
           'metrics_tables', 'reference_positions', 'run_config']
