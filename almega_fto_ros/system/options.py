"""The options of a ``bringup`` run, as the library takes them (the command parses them).

:class:`BringupOptions` holds what ``bringup``'s command line says (one field per option, the
option's name with ``_`` for ``-``); :mod:`.params` and :mod:`.supervisor` read nothing else.
A program that starts the system without the command (the ROS benchmark) builds one directly.
"""

from dataclasses import dataclass, field
from typing import List, Optional

from ..core.params import LIVE_HOST

#: Default ``max_restarts``: restarts per child before bringup gives up.
MAX_RESTARTS = 10


@dataclass
class BringupOptions:
    """What a ``bringup`` run starts and how (see ``bringup --help`` for each option).

    Attributes:
        scenario: Packaged scenario name or params file.
        params_file: Params files layered over the scenario (later wins).
        system_file: The system params file under the scenario (None: the packaged one).
        mode: ``realtime`` or ``lockstep``.
        rate: Control rate [Hz] (None: ``REALTIME_RATE`` in real time, the params in
            lockstep).
        duration: Stop after this long [s] (real time: wall clock; lockstep: sim time);
            0: until stopped (lockstep: the scenario's duration).
        domain_id: ``ROS_DOMAIN_ID`` of every child (None: the environment's).
        namespace: The system's ROS namespace ('' for none).
        record: The MCAP file the recorder writes (None: no recorder).
        overwrite: Let ``record`` replace an existing file.
        set: ``NODE.PARAM=VALUE`` overrides (YAML values), in order.
        restart: Restart a child that dies.
        max_restarts: With ``restart``, restarts per child before giving up.
        live: The live view's TCP port (0: any free one; None: no live view).
        live_host: The address the live view binds to.
        only: Comma-separated children to start (None: every one).
        peer_recorder: The recorder runs on another host (its own ``record``).
        no_status: No status line.
    """

    scenario: str = 'paper_table1'
    params_file: List[str] = field(default_factory=list)
    system_file: Optional[str] = None
    mode: str = 'realtime'
    rate: Optional[float] = None
    duration: float = 0.0
    domain_id: Optional[int] = None
    namespace: str = ''
    record: Optional[str] = None
    overwrite: bool = False
    set: List[str] = field(default_factory=list)
    restart: bool = False
    max_restarts: int = MAX_RESTARTS
    live: Optional[int] = None
    live_host: str = LIVE_HOST
    only: Optional[str] = None
    peer_recorder: bool = False
    no_status: bool = False


__all__ = ['BringupOptions', 'MAX_RESTARTS']
