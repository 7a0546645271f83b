"""Payload: the mass, centre of mass and inertia of a part held during a recording.

The steps of the ``payload`` command, taking :class:`PayloadOptions`:

1. :func:`read_inputs` reads the bag's joint states (q, q_dot and the effort as the joint
   torque, as ``identify`` does) and settles the arm's model exactly as ``identify`` settles
   its nominal one (:func:`~.identify.nominal_model`: the bag's own ``fto_observer``
   parameters, then ``--params-file`` files such as the ``identified.yaml`` of ``identify``,
   then ``--set``, the shorthands winning). The payload those parameters declare
   (``payload.*``, if any) is the prior, not part of the arm. The segment is
   ``--start``..``--end`` (seconds or a percentage of the recording, as ``replay``'s
   ``--from``/``--to``).
2. :func:`fit` runs :func:`~almega_fto_ros.core.identification.payload_fit.fit_payload`.
3. :func:`write_results` writes a ROS 2 params file with ``payload.mass``, ``payload.com``
   and ``payload.inertia`` for ``fto_observer`` and ``effort_controller`` (what ``replay``,
   ``calibrate`` and the nodes take; layer it after the arm's params file), written to a
   temporary name and renamed: nothing half-written.
"""

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np
import yaml

from ..core import params as P
from ..core.dynamics.model import RobotModel
from ..core.identification.payload import (bare, declared_parameters, payload_values,
                                           PayloadEstimate, VALUE_NAMES)
from ..core.identification.payload_fit import fit_payload
from ..errors import AlmegaFtoError, ParameterError
from ..recording.run_config import run_parameters
from ..recording.samples import parse_time_bound, read_joint_stream
from .identify import (_observer_values, check_outputs, nominal_model, SECTIONS, UsageError,
                       write_outputs)


@dataclass
class PayloadOptions:
    """What to fit the payload on and where to write it (the options of ``payload``).

    Attributes:
        bag: The recording (MCAP file or rosbag2 directory).
        out: The params file to write.
        topic: The JointState topic.
        start: Start of the segment ('' for the recording's): ``12s``, ``1500ms``, ``70%``.
        end: End of the segment ('' for the recording's).
        joints: Actuated joints (empty: the model's).
        model: Packaged arm model; exclusive with ``urdf``.
        urdf: Arm model from a URDF file.
        base_frame: Base frame link (None: the parameters', else ``base_link``).
        tool_frame: Tool frame link (None: the parameters', else ``tool0``).
        params_file: Params files giving the arm's model (``identified.yaml``).
        set: ``NODE.PARAM=VALUE`` overrides.
        cutoff: The filter's cut-off [Hz].
        json: Also write the estimate as JSON to this path ('' for none).
        overwrite: Replace existing output files.
    """

    bag: str
    out: str
    topic: str = '/joint_states'
    start: str = ''
    end: str = ''
    joints: List[str] = field(default_factory=list)
    model: Optional[str] = None
    urdf: Optional[str] = None
    base_frame: Optional[str] = None
    tool_frame: Optional[str] = None
    params_file: List[str] = field(default_factory=list)
    set: List[str] = field(default_factory=list)
    cutoff: float = 20.0
    json: str = ''
    overwrite: bool = False


@dataclass
class PayloadInputs:
    """The segment and the arm's model.

    Attributes:
        options: The options.
        model: The arm's model (without payload).
        source: Where it came from (printed).
        prior: The declared payload pi_0 (10,) of the parameters (zero if none).
        t: Stamps of the segment [s], (N,).
        q: Joint positions [rad], (N, n).
        v: Joint velocities [rad/s], (N, n).
        tau: Joint torques (the effort) [N·m], (N, n).
        skipped: Samples the reader skipped, by reason.
    """

    options: PayloadOptions
    model: RobotModel
    source: str
    prior: np.ndarray
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    skipped: dict


def read_inputs(options: PayloadOptions) -> PayloadInputs:
    """Read the segment of the recording and settle the arm's model (step 1).

    Raises:
        UsageError: No model, joints the bag lacks, an existing output without overwrite.
        ParameterError: A bad ``--start``/``--end`` or an empty segment.
        AlmegaFtoError: A bag that cannot be read, a params file that does not exist.
    """
    out = Path(options.out)
    check_outputs([out] + ([Path(options.json)] if options.json else []), options.overwrite)
    stream = read_joint_stream(options.bag, topic=options.topic,
                               joints=list(options.joints) or None, torque='effort')
    recorded = run_parameters(stream.metadata, options.bag)
    try:
        values = _observer_values(recorded, options.params_file, options.set)
    except AlmegaFtoError:
        if not (options.model or options.urdf) or options.params_file or options.set:
            raise
        values = None
    model, source = nominal_model(options, list(stream.joint_names), values)
    prior = declared_parameters(model.payload)     # the declared payload: the prior
    model = bare(model)
    names = list(stream.joint_names)
    missing = [j for j in model.joint_names if j not in names]
    if missing:
        raise UsageError(f'topic {options.topic} of {options.bag} has no joint(s) {missing} '
                         f'(it has {names})')
    cols = [names.index(j) for j in model.joint_names]
    t = np.asarray(stream.t, dtype=float)
    duration = float(t[-1]) if t.size else 0.0
    lo = parse_time_bound(options.start, duration) if options.start else 0.0
    hi = parse_time_bound(options.end, duration) if options.end else np.inf
    keep = (t >= lo) & (t <= hi)
    if np.count_nonzero(keep) < 2:
        raise ParameterError('--start/--end', f'{options.start}..{options.end or "end"}',
                             f'a part of the {duration:g} s recording with states')
    q, v, tau = (np.asarray(x, dtype=float)[keep][:, cols]
                 for x in (stream.q, stream.v, stream.effort))
    return PayloadInputs(options=options, model=model, source=source,
                         prior=prior, t=t[keep], q=q, v=v, tau=tau,
                         skipped=dict(getattr(stream, 'skipped', {}) or {}))


def fit(inputs: PayloadInputs) -> PayloadEstimate:
    """Fit the payload on the segment (step 2).

    Raises:
        PayloadEstimateError: Too short a segment, or a motion that does not determine the
            mass.
    """
    return fit_payload(inputs.model, inputs.t, inputs.q, inputs.v, inputs.tau,
                       prior=inputs.prior, cutoff=inputs.options.cutoff)


def params_document(est: PayloadEstimate) -> dict:
    """Return the params-file tree of the estimate (``payload.*`` for each section)."""
    body = {'payload': {'mass': round(float(est.mass), 6),
                        'com': [round(float(c), 6) for c in est.com],
                        'inertia': [round(float(i), 8) for i in est.inertia]}}
    return {section: {'ros__parameters': body} for section in SECTIONS}


def estimate_json(est: PayloadEstimate) -> dict:
    """Return the estimate as a JSON-ready dict (values, std (None: not determined))."""
    values = payload_values(est.parameters)
    return {'values': dict(zip(VALUE_NAMES, values.tolist())),
            'std': {k: (float(s) if np.isfinite(s) else None)
                    for k, s in zip(VALUE_NAMES, est.std)},
            'undetermined': list(est.undetermined), 'condition': est.condition,
            'residual_rms': est.rms.tolist(), 'rows': est.poses,
            'consistency': None if est.consistency is None else est.consistency.tolist()}


def write_results(inputs: PayloadInputs, est: PayloadEstimate) -> List[Path]:
    """Write the params file (and the JSON, if asked); return the paths (step 3).

    Raises:
        UsageError: If a file cannot be written (nothing is left half-written).
    """
    o = inputs.options
    header = [f'# Payload fitted by almega_fto_ros payload from {o.bag} '
              f'({time.strftime("%Y-%m-%d %H:%M:%S")}),',
              f'# segment {inputs.t[0]:.3f}..{inputs.t[-1]:.3f} s, arm model: {inputs.source}.',
              f'# {est.summary()}',
              '# Layer it after the arm\'s params file (fto_observer and effort_controller).']
    text = '\n'.join(header) + '\n' + yaml.dump(params_document(est), Dumper=P.NoAliasDumper,
                                                sort_keys=False, default_flow_style=None,
                                                width=99)
    files = {Path(o.out).resolve(): text}
    if o.json:
        files[Path(o.json).resolve()] = json.dumps(estimate_json(est), indent=2) + '\n'
    write_outputs(files)
    return list(files)
