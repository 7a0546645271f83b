"""No child outlives a killed ``bringup`` (issue 37): ``system/supervisor.py`` starts every
child through ``DIE_WITH_PARENT`` (SIGTERM from the kernel when bringup dies, even by
SIGKILL). Offline: a parent process builds a ``Child`` (bringup's own class) whose command
writes a file on SIGTERM; the test SIGKILLs the parent and waits for the child to end
(about 1 s).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from soak import alive

ROOT = Path(__file__).resolve().parents[2]
#: The child: says where it is, writes TERM to its file on SIGTERM and exits, else sleeps.
CHILD = ('import pathlib, signal, sys, time\n'
         'out = pathlib.Path(sys.argv[1])\n'
         'def term(*_):\n'
         '    out.write_text("TERM")\n'
         '    sys.exit(0)\n'
         'signal.signal(signal.SIGTERM, term)\n'
         'out.write_text("ready")\n'
         'time.sleep(120)\n')
#: The parent: bringup's Child class, then it sleeps (the test kills it).
PARENT = ('import os, sys, time\n'
          'from almega_fto_ros.system.supervisor import Child\n'
          'child = Child("sleeper", [sys.executable, "-c", sys.argv[1], sys.argv[2]], '
          'dict(os.environ))\n'
          'print(child.pid, flush=True)\n'
          'time.sleep(120)\n')


def wait(predicate, what, timeout: float = 30.0) -> None:
    """Wait for an event (``timeout`` [s] is generous)."""
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, what() if callable(what) else what
        time.sleep(0.02)


def test_a_child_gets_sigterm_when_bringup_is_killed(tmp_path):
    """SIGKILL to the parent: the child (same pid as started, its own command line after
    the guard's exec) gets SIGTERM and ends; nothing is left running."""
    marker = tmp_path / 'child.txt'
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    parent = subprocess.Popen([sys.executable, '-c', PARENT, CHILD, str(marker)], env=env,
                              stdout=subprocess.PIPE, text=True)
    child = None
    try:
        child = int(parent.stdout.readline())
        wait(lambda: marker.exists() and marker.read_text() == 'ready', 'the child never ran')
        with open(f'/proc/{child}/cmdline', 'rb') as f:
            argv = f.read().split(b'\0')
        assert argv[1:3] == [b'-c', CHILD.encode()], argv   # the guard exec'd in place
        parent.send_signal(signal.SIGKILL)
        parent.wait(30)
        wait(lambda: not alive(child), 'the child outlived its killed parent')
        assert marker.read_text() == 'TERM'
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(30)
        if child is not None and alive(child):
            os.kill(child, signal.SIGKILL)
