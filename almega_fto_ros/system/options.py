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
#: Default ``start_timeout`` [s]: a loaded two-core machine starts the system in 2-10 s.
START_TIMEOUT = 60.0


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
        duration: The run's length [s]: simulated time from the first state (lockstep: the
            simulator's step count; real time: the time the states cover); where bringup runs
            no simulator (``only``), wall clock from the children's start; 0: until stopped
            (lockstep: the scenario's duration).
        start_timeout: With a duration, give up (exit status 1) when the first state has not
            come this long after the children started [s].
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
    start_timeout: float = START_TIMEOUT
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


__all__ = ['BringupOptions', 'MAX_RESTARTS', 'START_TIMEOUT']
