"""``fto_observer``'s contact outputs: where the arm was hit, while a contact is flagged.

While the detector's contact level is active (``CollisionState.contact``), at most
``localization.rate_hz`` times per second (stamp time), the observer's estimate is localized
(:class:`~almega_fto_ros.core.estimation.localization.ContactLocalizer`, candidates from the
isolated joint) and published, stamped with the state's stamp, in ``base_frame``:

- ``~/contact_point`` (geometry_msgs/PointStamped): the contact point (kind ``point`` only);
- ``~/contact_force`` (geometry_msgs/WrenchStamped): the force the environment exerts on the
  arm AT that point, base axes, torque zero (a pure force at ``~/contact_point``; kind
  ``point`` only);
- ``~/contact_markers`` (visualization_msgs/MarkerArray, namespace ``contact``, each array
  starting with a DELETEALL): the point (a red sphere, id 0), the force (an arrow ending at the
  point, 1 mm per 2 N plus 5 cm, id 1), the line of action for kind ``line`` (id 2), the link
  highlighted (its collision surface samples, orange, id 3) and a text with the link, the kind
  and |F| (id 4). When the contact ends, one array with only the DELETEALL clears them.

The diagnostics carry the last localization: ``contact_kind``, ``contact_link``,
``contact_links`` (every link that explains the torque as well), ``contact_fit`` (residual
/ |tau_hat|), ``contact_residual_nm``, ``contact_spread_m``.
"""

from typing import Optional

import numpy as np
from geometry_msgs.msg import Point, PointStamped, Vector3, Wrench, WrenchStamped
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..core.estimation.localization import ContactEstimate, localizer_from_params
from ..errors import ModelError
from .conversions import ns_to_stamp

#: Arrow length per newton [m/N] and its shortest length [m].
ARROW_M_PER_N = 0.0005
ARROW_MIN = 0.05
#: Spacing of the highlighted link's points [m].
HIGHLIGHT_SPACING = 0.02


class ContactOutput:
    """The contact publishers and the localizer of one observer node (module docstring)."""

    def __init__(self, node, localizer, values: dict, out_qos) -> None:
        self.node = node
        self.localizer = localizer
        self.frame = localizer.model.base_frame
        rate = values['localization.rate_hz']
        self.period_ns = int(0.9e9 / rate)
        self.next_ns = -1
        self.shown = False
        self.last: Optional[ContactEstimate] = None
        self.localizations = 0
        self.pub_point = node.create_publisher(PointStamped, '~/contact_point', out_qos)
        self.pub_force = node.create_publisher(WrenchStamped, '~/contact_force', out_qos)
        self.pub_markers = node.create_publisher(MarkerArray, '~/contact_markers', 10)

    @classmethod
    def create(cls, node, model, values: dict, out_qos) -> Optional['ContactOutput']:
        """Return the outputs, or None when localization is off or the URDF has no collision
        geometry (logged)."""
        try:
            localizer = localizer_from_params(values, model)
        except ModelError as exc:
            node.get_logger().warning(f'contact localization off: {exc}')
            return None
        if localizer is None:
            return None
        if all(s is None for s in localizer.surfaces):
            node.get_logger().warning('contact localization off: the URDF has no collision '
                                      'geometry on the actuated links')
            return None
        return cls(node, localizer, values, out_qos)

    def update(self, ns: int, q, tau_hat, state) -> None:
        """Localize and publish at the rate while the contact level is active; clear the
        markers once when it ends."""
        if not state.contact:
            if self.shown:
                self.shown = False
                self.next_ns = -1
                self.pub_markers.publish(MarkerArray(markers=[self._delete_all(ns)]))
            return
        if ns < self.next_ns:
            return
        self.next_ns = ns + self.period_ns
        isolated = state.contact_joints[-1] if state.contact_joints else None
        est = self.localizer.localize(q, tau_hat, isolated)
        self.last = est
        self.localizations += 1
        if est.kind == 'point':
            header = self._header(ns)
            p, f = est.point, est.force
            self.pub_point.publish(PointStamped(header=header, point=Point(
                x=float(p[0]), y=float(p[1]), z=float(p[2]))))
            self.pub_force.publish(WrenchStamped(header=header, wrench=Wrench(
                force=Vector3(x=float(f[0]), y=float(f[1]), z=float(f[2])))))
        self.pub_markers.publish(MarkerArray(markers=self.markers(ns, q, est)))
        self.shown = True

    def _header(self, ns: int) -> Header:
        header = Header(frame_id=self.frame)
        ns_to_stamp(ns, header.stamp)
        return header

    def _delete_all(self, ns: int) -> Marker:
        return Marker(header=self._header(ns), ns='contact', action=Marker.DELETEALL)

    def _marker(self, ns: int, mid: int, kind: int, rgba) -> Marker:
        m = Marker(header=self._header(ns), ns='contact', id=mid, type=kind, action=Marker.ADD)
        m.pose.orientation.w = 1.0
        m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        return m

    def markers(self, ns: int, q, est: ContactEstimate) -> list:
        """Return the marker array's markers for one localization (module docstring)."""
        out = [self._delete_all(ns)]
        if est.kind == 'none':
            return out
        if est.kind == 'point':
            sphere = self._marker(ns, 0, Marker.SPHERE, (1.0, 0.1, 0.1, 1.0))
            sphere.pose.position = _point(est.point)
            sphere.scale = Vector3(x=0.03, y=0.03, z=0.03)
            out.append(sphere)
        if est.force is not None:
            magnitude = float(np.linalg.norm(est.force))
            end = est.point if est.point is not None else est.line_point
            if end is not None and magnitude > 0:
                length = ARROW_MIN + ARROW_M_PER_N * magnitude
                arrow = self._marker(ns, 1, Marker.ARROW, (1.0, 0.2, 0.1, 1.0))
                arrow.points = [_point(end - length * est.force / magnitude), _point(end)]
                arrow.scale = Vector3(x=0.012, y=0.025, z=0.03)
                out.append(arrow)
        if est.kind == 'line' and est.line_point is not None:
            line = self._marker(ns, 2, Marker.LINE_LIST, (1.0, 0.6, 0.1, 0.9))
            d = est.line_direction
            line.points = [_point(est.line_point - 0.5 * d), _point(est.line_point + 0.5 * d)]
            line.scale = Vector3(x=0.006)
            out.append(line)
        world = self.localizer.body_points(q, est.joint, HIGHLIGHT_SPACING)
        if world is not None:
            link = self._marker(ns, 3, Marker.SPHERE_LIST, (1.0, 0.55, 0.0, 0.6))
            link.points = [_point(p) for p in world]
            link.scale = Vector3(x=0.015, y=0.015, z=0.015)
            out.append(link)
            text = self._marker(ns, 4, Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0, 1.0))
            anchor = est.point if est.point is not None else world.mean(axis=0)
            text.pose.position = _point(anchor + np.array([0.0, 0.0, 0.08]))
            text.scale = Vector3(z=0.04)
            force = '' if est.force is None else f', |F| {np.linalg.norm(est.force):.0f} N'
            text.text = f'{est.link} ({est.kind}{force})'
            out.append(text)
        return out

    def diagnostics(self) -> dict:
        """Return the last localization's key-values for /diagnostics."""
        est = self.last
        if est is None:
            return {'contact_kind': 'none yet', 'localizations': self.localizations}
        return {'contact_kind': est.kind, 'contact_link': est.link,
                'contact_links': ' '.join(est.links),
                'contact_fit': f'{est.fit:.3f}', 'contact_residual_nm': f'{est.residual:.3f}',
                'contact_spread_m': f'{est.spread:.3f}', 'localizations': self.localizations}


def _point(p) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
