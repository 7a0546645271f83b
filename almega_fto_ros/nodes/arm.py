"""The any-arm rule of a node that took its URDF from the ``robot_description`` topic.

A node started without parameters that name the arm runs the Almega scenario's defaults
(:func:`.parameters.packaged_defaults`); when the URDF that then comes is another robot's, the
values it was not given fall back to the any-arm ones (:func:`fit_to_arm`).
"""

import re

from rclpy.node import Node

from ..core import params as P
from .given import given_value


def robot_name(urdf: str) -> str:
    """Return the ``name`` of a URDF's ``<robot>`` element ('' if it has none)."""
    found = re.search(r'<robot\b[^>]*?\bname\s*=\s*["\']([^"\']*)["\']', urdf)
    return found.group(1) if found else ''


def fit_to_arm(node: Node, key: str, values: dict, almega: dict) -> dict:
    """Return ``values`` for the arm of a URDF from the topic, if it is not the packaged model.

    A node with no parameter naming the arm took the Almega scenario's defaults (``almega``,
    from :func:`.parameters.packaged_defaults`); when the URDF that came is another robot's (its
    ``<robot name>`` differs from the packaged model's), every value the node was not given
    that the Almega scenario set is replaced by the any-arm one (per-joint lists of three
    joints would not fit, and the Almega's friction and thresholds are not the arm's), and the
    node says which in its log.
    """
    from ..core.scenario import ANY_ARM, SYSTEM_FILE, scenario_path
    from ..resources import config_path, urdf_path
    packaged = robot_name(urdf_path(values['model']).read_text())
    if robot_name(values['robot_description']) == packaged:
        return values
    any_arm = P.node_params([config_path(SYSTEM_FILE), scenario_path(ANY_ARM)], key)
    specs = {spec.name: spec for spec in P.SCHEMA[key]}
    changed = {}
    for name, value in almega.items():
        if name in specs and given_value(node, name) is None:
            fitted = any_arm.get(name, specs[name].default)
            if fitted != value and values.get(name) == value:
                changed[name] = fitted
    if changed:
        node.get_logger().info(
            f"the URDF's robot is not the packaged {values['model']} ({packaged}): the "
            f"any-arm defaults for {sorted(changed)} instead of the Almega's")
    return dict(values, **changed)
