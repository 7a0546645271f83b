"""A bag's run configuration: the ``almega_fto_ros`` Metadata record, written and read here.

Both writers of a self-describing bag, ``bringup --record``
(:func:`almega_fto_ros.system.params.recorder_params`, the recorder writes the record) and an
offline run (:func:`.run_bag.run_metadata`), give the record the keys of
:data:`METADATA_KEYS`; its ``params_yaml`` is the merged parameters of the three nodes as a
ROS 2 params file (:func:`params_yaml`). :func:`run_parameters` is the one reader of it, used
by ``replay``, ``calibrate``, ``tune``, ``identify`` and ``report``.

Policy of the reader: a bag without the configuration (no record, or an empty
``params_yaml``: a foreign bag such as ``ros2 bag record``'s or a driver's, or an offline run
written without its parameters) is not an error: the reader returns None and each command
says what it uses instead (``replay``: the ``any_arm`` scenario; ``identify``: the model from
its options; ``report``: the packaged defaults). A configuration that is there but cannot be
used (not YAML, not a params file, an invalid value) is always an error,
:class:`~almega_fto_ros.errors.BagConfigError`, naming the bag and what is wrong: the bag
claims to describe its run, and guessing would score another run than the recorded one.
"""

import os
from typing import Dict, Mapping, Optional, Union

import yaml

from ..core import params as P
from ..errors import AlmegaFtoError, BagConfigError
from .writer import METADATA_NAME

#: Keys of the ``almega_fto_ros`` Metadata record: scenario name and file, system params
#: file, run mode, rate [Hz], duration [s] (0: until stopped), primary observer form, the
#: merged params of the three nodes (YAML, :func:`params_yaml`), the writer.
METADATA_KEYS = ('scenario', 'scenario_file', 'system_params_file', 'mode', 'rate_hz',
                 'duration', 'observer', 'params_yaml', 'created_by')
#: The record's key of the nodes' parameters.
PARAMS_KEY = 'params_yaml'


def params_yaml(nodes: Mapping[str, dict]) -> str:
    """Return the record's ``params_yaml``: ``{node: {'ros__parameters': {...}}}`` as a ROS 2
    params file (sorted keys, no YAML aliases)."""
    return yaml.dump(dict(nodes), Dumper=P.NoAliasDumper, sort_keys=True)


def run_parameters(metadata: Mapping[str, Mapping[str, str]],
                   bag: Union[str, os.PathLike]) -> Optional[Dict[str, dict]]:
    """Return the parameters a bag's run configuration gives each node, or None without one.

    Only the schema's parameters of each node of :data:`~almega_fto_ros.core.params.NODES`
    are kept (:func:`~almega_fto_ros.core.params.schema_params`): node-only ones (``mode``,
    ``wait_subscribers``, ...) and the recorder's section do not configure a run. The values
    are not completed with the schema defaults (a caller layers them over the system params
    file, under its own files), but each is checked.

    Args:
        metadata: ``{record name: {key: value}}`` (``ReadStats.metadata``,
            ``JointStream.metadata``).
        bag: The bag, named in the error.

    Returns:
        ``{node: {dotted name: value}}`` for the three nodes; None when the bag carries no
        configuration (no ``almega_fto_ros`` record, or an empty ``params_yaml``): see the
        module docstring for where that is acceptable.

    Raises:
        BagConfigError: ``params_yaml`` is there but is not YAML, not a params file, or gives
            an invalid value.
    """
    text = (metadata.get(METADATA_NAME) or {}).get(PARAMS_KEY)
    if not text:
        return None
    where = f"bag {bag}: metadata {METADATA_NAME}.{PARAMS_KEY}"
    try:
        tree = yaml.safe_load(text)
        P.params_sections(tree, PARAMS_KEY)     # a mapping of node sections, or ScenarioError
        kept = {}
        for node in P.NODES:
            kept[node] = P.schema_params(node, P.node_params([tree], node))
            P.with_defaults(node, kept[node])
    except yaml.YAMLError as exc:
        raise BagConfigError(f"{where} is not YAML ({' '.join(str(exc).split())})") from None
    except AlmegaFtoError as exc:
        raise BagConfigError(f'{where} is not a usable run configuration: {exc}') from None
    return kept


__all__ = ['METADATA_KEYS', 'METADATA_NAME', 'PARAMS_KEY', 'params_yaml', 'run_parameters']
