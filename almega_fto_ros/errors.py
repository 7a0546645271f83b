"""Exception hierarchy of almega_fto_ros.

Every error the package raises on purpose derives from :class:`AlmegaFtoError`, so a caller can
catch the package's own failures without also catching programming errors. Messages name the
offending parameter, its value and what was expected.
"""

from typing import Any


class AlmegaFtoError(Exception):
    """Base class of every error raised on purpose by almega_fto_ros."""


class ParameterError(AlmegaFtoError, ValueError):
    """A parameter has an invalid value (type, range, length or choice).

    Attributes:
        name: Parameter name as the user wrote it (e.g. ``fto_observer.K1``).
        value: The offending value.
        expected: Human-readable statement of what was expected.
    """

    name: str
    value: Any
    expected: str

    def __init__(self, name: str, value: Any, expected: str) -> None:
        self.name = name
        self.value = value
        self.expected = expected
        super().__init__(f"parameter '{name}' = {_short(value)}: expected {expected}")


class JointCountError(ParameterError):
    """A per-joint list whose length is not the arm's number of joints.

    Attributes:
        joints: The arm's number of joints (the length expected).
    """

    joints: int

    def __init__(self, name: str, value: Any, expected: str, joints: int) -> None:
        self.joints = joints
        super().__init__(name, value, expected)


class ModelError(AlmegaFtoError):
    """The robot description cannot be loaded or lacks what the configuration names."""


class ScenarioError(AlmegaFtoError):
    """A scenario cannot be found or read."""


class IdentificationError(AlmegaFtoError):
    """A recording cannot be identified from: too short, not exciting, or no feasible fit."""


class BagConfigError(ScenarioError):
    """A bag's recorded run configuration (its ``params_yaml`` metadata) is there but cannot
    be used: not YAML, not a params file, or an invalid parameter value. The message names
    the bag and what is wrong."""


class MessageError(AlmegaFtoError, ValueError):
    """An incoming message is malformed (wrong length, non-finite value, unknown names).

    Args:
        message: What is wrong, with the values (the log line).
        kind: The reason without the values (a node's reject counter, so that varied bad
            messages add no counter each); default: ``message``.
    """

    def __init__(self, message: str, kind: str = '') -> None:
        super().__init__(message)
        self.kind = kind or message


def _short(value: Any, limit: int = 120) -> str:
    """Return ``repr(value)`` cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + '...'
