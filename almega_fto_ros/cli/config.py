"""Configuration options shared by the offline commands (simulate, replay, calibrate, tune).

The same files as the ROS nodes read: the packaged system params file, a scenario layered
over it, then any ``--params-file`` (ROS 2 params format, e.g. what ``identify`` and
``calibrate`` write), later files winning, then ``--set NODE.PARAM=VALUE``.
"""

import argparse
import sys
from typing import Callable, List, Optional

from ..core.scenario import load_scenario, overrides_from, Scenario
from ..errors import AlmegaFtoError


def add_config_arguments(parser: argparse.ArgumentParser,
                         default_scenario: Optional[str] = 'paper_table1') -> None:
    """Add ``--scenario``, ``--params-file``, ``--system-file`` and ``--set`` to ``parser``."""
    default = f' (default: {default_scenario})' if default_scenario else ''
    parser.add_argument('--scenario', default=default_scenario,
                        help=f'packaged scenario name or params file{default}')
    parser.add_argument('--params-file', action='append', default=[], metavar='FILE',
                        help='params file layered over the scenario (repeatable; later wins), '
                             'e.g. the output of identify or calibrate')
    parser.add_argument('--system-file',
                        help='system params file under the scenario (default: the packaged one)')
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='override a parameter (YAML value), e.g. fto_observer.alpha=0.7')


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Load the scenario the options describe; keep it as ``args.loaded_scenario``, so that
    :func:`run_command` names the layer of a value the command later finds invalid.

    Raises:
        ScenarioError: A file cannot be found or read.
        ParameterError: A value is invalid.
    """
    args.loaded_scenario = load_scenario(args.scenario, overrides_from(args.set),
                                         args.system_file, args.params_file)
    return args.loaded_scenario


def run_command(prog: str, parse: Callable[[Optional[List[str]]], argparse.Namespace],
                run: Callable[[argparse.Namespace], int],
                argv: Optional[List[str]] = None) -> int:
    """Parse the arguments and run a command; a package error is one line and exit status 2.

    Args:
        prog: The command's name (the prefix of the error line, ``PROG: error: ...``).
        parse: Its argument parser.
        run: Its body, returning the exit status.
        argv: The arguments (default: the process's).
    """
    args = parse(argv)
    try:
        return run(args)
    except AlmegaFtoError as exc:
        scenario = getattr(args, 'loaded_scenario', None)
        print(f'{prog}: error: {scenario.explain(exc) if scenario else exc}', file=sys.stderr)
        return 2
    except OSError as exc:  # an output that cannot be written
        print(f'{prog}: error: cannot write {exc.filename}: {exc.strerror}', file=sys.stderr)
        return 2
