"""What a node's params files and ``-p`` arguments gave it, learned with rclpy's public API.

Its own module so that both :mod:`.parameters` and :mod:`.arm` can ask without importing
each other.
"""

import weakref
from typing import Any, Dict

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

#: Per node: the values its params files and ``-p`` gave, by name (None: not given).
_GIVEN: 'weakref.WeakKeyDictionary[Node, Dict[str, Any]]' = weakref.WeakKeyDictionary()


def given_value(node: Node, name: str):
    """Return the value a params file or ``-p`` gave ``node`` for the parameter ``name``, or
    None when it was not given (the node then runs with its default).

    Learned with rclpy's public API before the parameter is declared: declared without a
    default and with dynamic typing (so a value of any type comes in), read, and undeclared
    again for the caller to declare it with its default and descriptor. Remembered per node,
    so it can be asked again after the declaration (:func:`_declare` asks first).

    Raises:
        LookupError: If ``name`` was declared before it was asked for (not by this module).
    """
    own = _GIVEN.setdefault(node, {})
    if name not in own:
        if node.has_parameter(name):
            raise LookupError(f'{name} was declared before given_value() asked for it')
        own[name] = node.declare_parameter(
            name, None, ParameterDescriptor(name=name, dynamic_typing=True)).value
        node.undeclare_parameter(name)
    return own[name]
