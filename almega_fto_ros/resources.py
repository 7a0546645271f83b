"""Locate the package's share files (URDFs, config) wherever the package is installed.

Search order, first hit wins:

1. ``$ALMEGA_FTO_SHARE`` if set (a directory holding ``urdf/`` and ``config/``);
2. the prefix this copy of the package was installed under, so that its own data win over
   another copy's: ``<prefix>/share/almega_fto_ros`` for a package in
   ``<prefix>/lib/pythonX.Y/site-packages`` (a venv, ``pip install --prefix`` or ``--user``,
   colcon's ``install/almega_fto_ros``), ``<dir>/share/almega_fto_ros`` beside the package
   for ``pip install --target <dir>``;
3. the ament index, when ``AMENT_PREFIX_PATH`` is set (colcon or a ROS install);
4. ``<sys.prefix>/share/almega_fto_ros`` (``pip install`` into a venv installs the data files
   there; ``AMENT_PREFIX_PATH`` is not set by a pip-only venv);
5. the source tree (running from a checkout or an editable install).
"""

import os
import sys
from functools import lru_cache
from pathlib import Path

from .errors import ModelError, ScenarioError

PACKAGE = 'almega_fto_ros'


def _candidates() -> list:
    """Return the candidate share directories in search order."""
    found = []
    env = os.environ.get('ALMEGA_FTO_SHARE')
    if env:
        found.append(Path(env))
    package = Path(__file__).resolve().parent
    if package.parent.name in ('site-packages', 'dist-packages'):
        found.append(package.parents[3] / 'share' / PACKAGE)
    found.append(package.parent / 'share' / PACKAGE)
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        found.append(Path(prefix) / 'share' / PACKAGE)
    found.append(Path(sys.prefix) / 'share' / PACKAGE)
    found.append(package.parent)
    return found


@lru_cache(maxsize=None)
def share_dir() -> Path:
    """Return the directory that holds this package's ``urdf/`` and ``config/``.

    Raises:
        ModelError: If no candidate holds a ``urdf/`` directory.
    """
    for path in _candidates():
        if (path / 'urdf').is_dir() and (path / 'config').is_dir():
            return path
    raise ModelError(
        f"cannot find the {PACKAGE} share directory (urdf/, config/); looked in "
        + ', '.join(str(p) for p in _candidates()) + '; set ALMEGA_FTO_SHARE')


def urdf_path(name: str) -> Path:
    """Return the path of a packaged URDF by file name (``almega16.urdf``) or stem.

    Raises:
        ModelError: If the file does not exist.
    """
    fname = name if name.endswith('.urdf') else name + '.urdf'
    path = share_dir() / 'urdf' / fname
    if not path.is_file():
        raise ModelError(f"packaged URDF '{name}' not found: no file {path}")
    return path


def config_path(name: str) -> Path:
    """Return the path of a packaged config file, relative to ``config/`` (``.yaml`` optional).

    Raises:
        ScenarioError: If the file does not exist.
    """
    fname = name if name.endswith(('.yaml', '.yml', '.json')) else name + '.yaml'
    path = share_dir() / 'config' / fname
    if not path.is_file():
        raise ScenarioError(f"packaged config '{name}' not found: no file {path}")
    return path


def _package_share_dirs(package: str) -> list:
    """Return candidate share directories of a package (ament index, pip and cmeel prefixes)."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    for entry in sys.path:  # wheels of the cmeel kind (pin, example-robot-data) keep a prefix
        if entry.endswith('site-packages'):
            prefixes.append(Path(entry) / 'cmeel.prefix')
    return [p / 'share' / package for p in prefixes]


def resolve_package_uri(path: str) -> str:
    """Resolve ``package://PKG/relative/path`` (the ROS convention) to a file path.

    ``PKG``'s share directory is looked up in ``AMENT_PREFIX_PATH``, the interpreter's prefix
    and the ``cmeel.prefix`` of site-packages (where the ``example-robot-data`` and
    Pinocchio wheels install). Other paths are returned as they are.

    Raises:
        ScenarioError: A ``package://`` URI whose file is found nowhere.
    """
    if not path.startswith('package://'):
        return path
    package, _, rest = path[len('package://'):].partition('/')
    candidates = [d / rest for d in _package_share_dirs(package)]
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate)
    raise ScenarioError(f"cannot resolve {path}: no file {rest} in the share directory of "
                        f"package '{package}' (looked in {[str(c.parent) for c in candidates]})")
