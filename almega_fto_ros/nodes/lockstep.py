"""The lockstep handshake's pieces shared by the nodes: writers that wait for their readers
(:class:`LockstepReaders`), and how long a lockstep node waits before it says what it waits for
(:data:`LOCKSTEP_STALL`).

Why a writer waits: the per-state outputs are reliable and volatile (``qos.STATE_QOS``), and a
sample written before the writer has matched a reader never reaches that reader. Discovery is
not symmetric: a reader may already see the writer (``get_publisher_count``) while the writer
has not matched the reader yet, and under load one link can lag seconds behind the others. In
lockstep one lost message stalls the run for good (the simulator waits for the command, the
controller for the collision flag). Only the writer knows whether its sample will reach a
reader (``Publisher.get_subscription_count``: the readers the writer has matched), and only
the one who wires the system (``bringup``) knows how many readers each output must reach: it
sets ``lockstep_readers`` (``OUTPUT=N`` entries) and the node holds the first message of a
session on those outputs until each has matched its N readers, at most
``lockstep_match_timeout`` seconds (then it publishes anyway and warns, naming the topic, the
readers matched and those expected). Real time never waits; a node started alone (no
``lockstep_readers``) neither.
"""

import time
from typing import Dict, Iterable, List, Mapping, Tuple

from ..errors import ParameterError

#: Lockstep: a run (or a held state) that has not moved for this long [s] of wall-clock time
#: says what it waits for, once per such stall.
LOCKSTEP_STALL = 10.0
#: The longest wait of a writer for its readers [s] (``lockstep_match_timeout``'s default;
#: the recorder's ``progress_readers``).
MATCH_TIMEOUT = 10.0
#: How often a waiting writer looks at its matched readers [s] (matching happens on the
#: middleware's threads: nothing else has to run meanwhile).
MATCH_POLL = 0.001


def parse_readers(entries: Iterable[str], outputs: Iterable[str],
                  name: str = 'lockstep_readers') -> Dict[str, int]:
    """Return ``{output: readers}`` of ``OUTPUT=N`` entries.

    Args:
        entries: The parameter's strings (empty ones are skipped).
        outputs: The output names the node has (``collision`` for ``~/collision``).
        name: The parameter's name (for the error).

    Raises:
        ParameterError: An entry that is not ``OUTPUT=N`` with one of ``outputs`` and an integer
            N >= 0, or an output given twice.
    """
    entries, known = list(entries), list(outputs)
    found: Dict[str, int] = {}
    for entry in (e for e in entries if e):
        output, sep, count = entry.partition('=')
        output = output.strip().removeprefix('~/')
        expected = f'OUTPUT=N entries with OUTPUT one of {known} and an integer N >= 0'
        if not sep or output not in known or not count.strip().isdigit():
            raise ParameterError(name, entries, expected)
        if output in found:
            raise ParameterError(name, entries, f'{expected}, each output once')
        found[output] = int(count)
    return found


class LockstepReaders:
    """Holds a node's first message of a session on each of its per-state outputs until the
    output's writer has matched the readers it must reach (module docstring).

    Args:
        node: The node (its logger).
        gates: ``(publisher, readers)`` pairs: the outputs waited for.
        timeout: The longest wait [s].
    """

    def __init__(self, node, gates: Iterable[Tuple[object, int]], timeout: float) -> None:
        self.node = node
        self.gates: List[Tuple[object, int]] = [(pub, n) for pub, n in gates if n > 0]
        self.timeout = float(timeout)
        self.armed = bool(self.gates)
        #: Sessions whose first message waited, those whose wait ended at the timeout, and the
        #: longest wait [s].
        self.waits = 0
        self.timeouts = 0
        self.longest = 0.0

    @classmethod
    def from_params(cls, node, publishers: Mapping[str, object],
                    p: Mapping[str, object]) -> 'LockstepReaders':
        """Return the waits a node's parameters ask for.

        Args:
            node: The node.
            publishers: ``{output name: publisher}`` of the outputs that may be waited for.
            p: The node's parameters: ``mode`` (only ``lockstep`` waits),
                ``lockstep_readers``, ``lockstep_match_timeout`` [s].

        Raises:
            ParameterError: A malformed ``lockstep_readers`` (:func:`parse_readers`).
        """
        wanted = parse_readers(p['lockstep_readers'], publishers)
        gates = ([(publishers[k], n) for k, n in wanted.items()]
                 if p['mode'] == 'lockstep' else [])
        return cls(node, gates, p['lockstep_match_timeout'])

    def rearm(self) -> None:
        """A new session (the stamps went back): its first message waits again."""
        self.armed = bool(self.gates)

    def missing(self) -> List[Tuple[str, int, int]]:
        """Return ``(topic, readers matched, readers expected)`` of each output short of its
        readers."""
        short = []
        for pub, n in self.gates:
            count = pub.get_subscription_count()
            if count < n:
                short.append((pub.topic_name, count, n))
        return short

    def wait(self) -> None:
        """Before a message: on the first one of a session, wait (polling every
        :data:`MATCH_POLL`) until every output has matched its readers, at most ``timeout``;
        then go on (a warning per output still short). Otherwise return at once."""
        if not self.armed:
            return
        self.armed = False
        start = time.monotonic()
        short = self.missing()
        if not short:
            return
        self.waits += 1
        log = self.node.get_logger()
        while short and time.monotonic() - start < self.timeout:
            time.sleep(MATCH_POLL)
            short = self.missing()
        waited = time.monotonic() - start
        self.longest = max(self.longest, waited)
        if not short:
            log.info(f'lockstep: the first message waited {waited:.3f} s until every output '
                     'had matched its readers (lockstep_readers)')
            return
        self.timeouts += 1
        for topic, count, n in short:
            log.warning(f'lockstep: publishing the first message on {topic} with {count} of '
                        f'{n} readers matched after {waited:.1f} s (lockstep_readers, '
                        'lockstep_match_timeout): a reader not matched yet never gets it')

    def diagnostics(self) -> dict:
        """Return the diagnostics values (none when nothing is waited for): the readers each
        output has matched of those expected, the waits, their timeouts, the longest wait."""
        if not self.gates:
            return {}
        matched = ', '.join(f'{pub.topic_name} {pub.get_subscription_count()}/{n}'
                            for pub, n in self.gates)
        return {'lockstep_readers': matched, 'match_waits': self.waits,
                'match_timeouts': self.timeouts, 'longest_match_wait_s': f'{self.longest:.3f}'}
