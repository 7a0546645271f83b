"""``almega-fto <verb>``: the package's tools under one command.

One name on PATH instead of ten generic ones (``report``, ``replay``, ...) that other tools in a
pip environment also use. Each verb is a module of this package with its own ``--help``; the
ROS node executables (``almega_sim``, ``effort_controller``, ``fto_observer``,
``mcap_recorder``, ``live``) and ``bringup`` stay commands of their own for ``ros2 run``.
"""

import importlib
import sys
from typing import List, Optional

#: verb -> (module under almega_fto_ros.cli, one line of what it does)
VERBS = {
    'simulate': ('simulate', 'the closed loop without ROS: scenarios, metrics, figures'),
    'replay': ('replay', 'any observer + detector over a recorded bag of joint states'),
    'identify': ('identify', 'dynamic parameters and friction from a contact-free bag'),
    'payload': ('payload', 'mass, centre of mass and inertia of a held part from a bag'),
    'calibrate': ('calibrate', 'collision thresholds from a contact-free bag'),
    'tune': ('tune', 'observers x gains on a recording, scored on reference contacts'),
    'excite': ('excite', 'an excitation trajectory for identification'),
    'report': ('report', "a bag's tracking and estimation metrics and figures"),
    'compare': ('compare', 'the observers side by side on the paper scenarios'),
    'bench': ('bench', 'the benchmarks'),
    'layout': ('layout', "the live view's Foxglove layout"),
}


def usage() -> str:
    """Return the help text: the verbs and what each does."""
    width = max(map(len, VERBS))
    lines = ['usage: almega-fto VERB [ARGS...]   (almega-fto VERB --help for its options)', '',
             __doc__.split('\n\n')[0].split(': ', 1)[1], '', 'verbs:']
    lines += [f'  {verb:<{width}}  {what}' for verb, (_, what) in VERBS.items()]
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point: run the verb's ``main`` with the remaining arguments."""
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ('-h', '--help'):
        print(usage())
        return 0 if args else 2
    verb, rest = args[0], args[1:]
    if verb not in VERBS:
        print(f"almega-fto: error: unknown verb '{verb}': expected one of {list(VERBS)}",
              file=sys.stderr)
        return 2
    module = importlib.import_module(f'almega_fto_ros.cli.{VERBS[verb][0]}')
    sys.argv[0] = f'almega-fto {verb}'
    return module.main(rest)


if __name__ == '__main__':
    sys.exit(main())
