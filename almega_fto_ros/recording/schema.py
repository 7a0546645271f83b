"""rosbag2 ``ros2msg`` schema text of a ROS 2 message type, built from the installed .msg files.

A ``ros2msg`` schema is the complete message definition that rosbag2 stores with each topic of an
MCAP bag, so a reader can decode the CDR payload without the message packages installed: the
type's own .msg text first, then, for every nested message type (recursively, each once), a line
of 80 ``=``, a line ``MSG: pkg/Type`` and that type's .msg text.

The layout follows what rosbag2 (Jazzy, ``LocalMessageDefinitionSource``) writes:

- the .msg texts are copied verbatim (comments and blank lines included);
- each definition is followed by its own dependencies in sorted (byte-wise) order of their names,
  depth first; a dependency already written anywhere earlier is not repeated;
- the ``MSG:`` line names the type as ``pkg/Type`` (without ``/msg/``), which is how field types
  are spelled inside .msg files and what rosbag2 writes, e.g. ``MSG: std_msgs/Header``;
- a field type without a package refers to the package of the definition that uses it, except
  ``Header``, which is ``std_msgs/Header`` (the rosidl convention).

Both independent readers used in the tests accept this text: mcap-ros2-support (``mcap_ros2``)
and rosbags (``rosbags.typesys.get_types_from_msg``).

This module is pure Python (no rclpy); the .msg files are found under ``<prefix>/share/<pkg>/msg/``
for each prefix of ``AMENT_PREFIX_PATH``, the ament index when importable, and ``sys.prefix`` (a
pip-only ROS venv installs the message packages there without setting ``AMENT_PREFIX_PATH``).
"""

from dataclasses import dataclass
import os
from pathlib import Path
import re
import sys
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

from ..errors import AlmegaFtoError

#: The line that separates the definitions of a ``ros2msg`` schema (80 ``=``).
SEPARATOR = '=' * 80

#: Field types of the .msg language that are not message types.
PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))

#: The type a bare ``Header`` field refers to.
HEADER_TYPE = 'std_msgs/Header'

_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE_NAME_RE = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')
# First token of a field or constant line: the type, optionally with an array or bound suffix
# (``float64[]``, ``int32[3]``, ``Foo[<=4]``, ``string<=10``, ``string<=10[<=3]``).
_FIELD_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_/]*)(?:<=\d+)?(?:\[[^\]]*\])?$')
# What follows the type on a constant line: ``NAME=value`` (a field default has no ``=``).
_CONSTANT_RE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*\s*=')


class SchemaError(AlmegaFtoError, LookupError):
    """A message type name is malformed or its .msg definition cannot be found or read."""


@dataclass(frozen=True)
class MessageSchema:
    """The ``ros2msg`` schema of one message type.

    Attributes:
        name: Full type name, ``pkg/msg/Type`` (the name a ROS 2 topic reports).
        text: The complete ``ros2msg`` text (own definition, then dependencies).
        dependencies: Nested types in the order they appear in ``text``, as ``pkg/Type``.
        header_first: True when the first field is a ``std_msgs/Header``: the CDR payload then
            starts (after the 4-byte encapsulation header) with ``header.stamp``.
    """

    name: str
    text: str
    dependencies: Tuple[str, ...]
    header_first: bool


def split_type_name(type_name: str) -> Tuple[str, str, str]:
    """Split ``pkg/Type`` or ``pkg/msg/Type`` into (package, interface folder, type).

    Args:
        type_name: A message type name such as ``sensor_msgs/msg/JointState``.

    Returns:
        ``(package, folder, type)``; ``folder`` is ``msg`` when the name has no middle part.

    Raises:
        SchemaError: The name is not of either form.
    """
    match = _TYPE_NAME_RE.match(type_name)
    if match is None:
        raise SchemaError(f"message type name {type_name!r}: expected 'pkg/msg/Type' "
                          "or 'pkg/Type'")
    package, folder, name = match.groups()
    return package, folder or 'msg', name


def short_type_name(type_name: str) -> str:
    """Return ``pkg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``.

    Raises:
        SchemaError: The name is malformed.
    """
    package, _, name = split_type_name(type_name)
    return f'{package}/{name}'


def default_search_paths() -> List[Path]:
    """Return the ``share`` folders searched for ``<pkg>/msg/<Type>.msg``, in order.

    Every prefix of ``AMENT_PREFIX_PATH`` (``<prefix>/share``), then ``sys.prefix/share`` (a
    pip-only ROS venv). The ament index is consulted separately per package.
    """
    paths: List[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            paths.append(Path(prefix) / 'share')
    paths.append(Path(sys.prefix) / 'share')
    unique: List[Path] = []
    for path in paths:
        if path not in unique:
            unique.append(path)
    return unique


def _ament_share_directory(package: str) -> Optional[Path]:
    """Return the package's share directory from the ament index, or None."""
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(package))
    except Exception:  # PackageNotFoundError, or an unset AMENT_PREFIX_PATH
        return None


def _declarations(text: str) -> List[Tuple[str, bool]]:
    """Return ``(type token, is_constant)`` for each field and constant line of a .msg text."""
    result = []
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped or stripped.startswith('#'):
            continue
        parts = stripped.split(None, 1)
        rest = parts[1] if len(parts) > 1 else ''
        result.append((parts[0], _CONSTANT_RE.match(rest) is not None))
    return result


def field_types(text: str) -> List[str]:
    """Return the base type of every field and constant of a .msg text, in order.

    Comment lines and blank lines are skipped; array and bound suffixes are removed
    (``float64[<=3]`` gives ``float64``, ``string<=10`` gives ``string``).

    Args:
        text: The content of a .msg file.

    Returns:
        The base type of each field/constant line (primitive or message type, as written).
    """
    types = []
    for token, _ in _declarations(text):
        match = _FIELD_TYPE_RE.match(token)
        if match is not None:
            types.append(match.group(1))
    return types


def first_field_is_header(text: str, package: str) -> bool:
    """Return True when the first field (constants skipped) of a .msg text is a Header.

    Args:
        text: The content of a .msg file.
        package: The package of that .msg (for unqualified type names).

    Returns:
        True for a non-array ``std_msgs/Header`` (or bare ``Header``) first field.
    """
    for token, is_constant in _declarations(text):
        if is_constant:
            continue
        if '[' in token:
            return False
        match = _FIELD_TYPE_RE.match(token)
        return match is not None and resolve_field_type(match.group(1), package) == HEADER_TYPE
    return False


def resolve_field_type(field_type: str, package: str) -> Optional[str]:
    """Return the ``pkg/Type`` a field type of a .msg in ``package`` refers to.

    Args:
        field_type: The type as written in the .msg (array suffix removed).
        package: The package of the .msg that contains the field.

    Returns:
        ``pkg/Type`` for a message type; None for a primitive type.

    Raises:
        SchemaError: The type name is malformed.
    """
    if field_type in PRIMITIVE_TYPES:
        return None
    if '/' not in field_type:
        return HEADER_TYPE if field_type == 'Header' else f'{package}/{field_type}'
    return short_type_name(field_type)


class SchemaBuilder:
    """Builds (and caches) the ``ros2msg`` schemas of message types from .msg files.

    Args:
        search_paths: ``share`` folders to look in before the default ones (each holding
            ``<pkg>/msg/<Type>.msg``); None for the defaults only.
    """

    def __init__(self, search_paths: Optional[Iterable[os.PathLike]] = None) -> None:
        extra = [Path(p) for p in search_paths] if search_paths is not None else []
        self._search_paths: List[Path] = extra + default_search_paths()
        self._texts: Dict[str, str] = {}
        self._schemas: Dict[str, MessageSchema] = {}

    def find_msg_file(self, type_name: str) -> Path:
        """Return the path of the .msg file of ``type_name``.

        Raises:
            SchemaError: The name is malformed or no such file exists in the search paths.
        """
        package, folder, name = split_type_name(type_name)
        candidates = [share / package / folder / f'{name}.msg' for share in self._search_paths]
        ament_share = _ament_share_directory(package)
        if ament_share is not None:
            candidates.insert(0, ament_share / folder / f'{name}.msg')
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        searched = ', '.join(str(p) for p in self._search_paths)
        raise SchemaError(f'no .msg definition of {type_name!r} ({package}/{folder}/{name}.msg) '
                          f'in the ament index or under {searched}')

    def msg_text(self, type_name: str) -> str:
        """Return the verbatim .msg text of ``type_name`` (cached).

        Raises:
            SchemaError: Malformed name, or the file cannot be found or read.
        """
        key = short_type_name(type_name)
        text = self._texts.get(key)
        if text is None:
            path = self.find_msg_file(type_name)
            try:
                text = path.read_text(encoding='utf-8')
            except (OSError, UnicodeDecodeError) as exc:
                raise SchemaError(f'cannot read {path}: {exc}') from None
            self._texts[key] = text
        return text

    def dependencies(self, type_name: str) -> List[str]:
        """Return the direct message-type dependencies of ``type_name``, sorted, as ``pkg/Type``.

        Raises:
            SchemaError: Malformed name, or a definition cannot be found.
        """
        package, _, _ = split_type_name(type_name)
        deps = set()
        for field_type in field_types(self.msg_text(type_name)):
            resolved = resolve_field_type(field_type, package)
            if resolved is not None:
                deps.add(resolved)
        return sorted(deps)

    def schema(self, type_name: str) -> MessageSchema:
        """Return the ``ros2msg`` schema of ``type_name`` (cached).

        Args:
            type_name: ``pkg/msg/Type`` (or ``pkg/Type``), e.g. ``sensor_msgs/msg/JointState``.

        Returns:
            The schema: text, dependency order and whether the first field is a Header.

        Raises:
            SchemaError: Malformed name, a missing definition, or a recursive definition.
        """
        package, folder, name = split_type_name(type_name)
        full_name = f'{package}/{folder}/{name}'
        cached = self._schemas.get(full_name)
        if cached is not None:
            return cached
        root = short_type_name(full_name)
        parts = [self.msg_text(full_name)]
        order: List[str] = []
        seen = set()

        def append_dependencies(current: str, stack: Sequence[str]) -> None:
            for dep in self.dependencies(current):
                if dep in stack:
                    raise SchemaError(f'recursive message definition: '
                                      f"{' -> '.join(list(stack) + [dep])}")
                if dep in seen or dep == root:
                    continue
                seen.add(dep)
                order.append(dep)
                parts.append(f'\n{SEPARATOR}\nMSG: {dep}\n')
                parts.append(self.msg_text(dep))
                append_dependencies(dep, list(stack) + [dep])

        append_dependencies(full_name, [root])
        header_first = first_field_is_header(parts[0], package)
        result = MessageSchema(name=full_name, text=''.join(parts), dependencies=tuple(order),
                               header_first=header_first)
        self._schemas[full_name] = result
        return result


_DEFAULT_BUILDER: Optional[SchemaBuilder] = None


def message_schema(type_name: str) -> MessageSchema:
    """Return the ``ros2msg`` schema of ``type_name`` using the default search paths.

    Args:
        type_name: ``pkg/msg/Type``, e.g. ``geometry_msgs/msg/WrenchStamped``.

    Returns:
        The (cached) schema.

    Raises:
        SchemaError: Malformed name or missing definition.
    """
    global _DEFAULT_BUILDER
    if _DEFAULT_BUILDER is None:
        _DEFAULT_BUILDER = SchemaBuilder()
    return _DEFAULT_BUILDER.schema(type_name)


def schema_text(type_name: str) -> str:
    """Return the ``ros2msg`` schema text of ``type_name`` (see :func:`message_schema`)."""
    return message_schema(type_name).text
