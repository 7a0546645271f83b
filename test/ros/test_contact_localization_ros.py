"""Where the arm was hit, through ROS: the simulator's contact body pushes a point of the 6-axis
Almega's flange (link_6, a point of its collision cylinder: contact.frame and contact.offset);
fto_observer publishes ~/contact_point, ~/contact_force and ~/contact_markers while the contact
is flagged, and the link and the fit in /diagnostics; the run is recorded and ``replay --json``'s
contact event equals the node's; an independent Foxglove client of ``bringup --live`` decodes the
markers.

The system is started by bringup in lockstep (simulator, controller, observer) on
``contact_almega16`` (the observer's model is the plant's, with sensor noise), with the contact
set up as the ``contact_links`` study does (core/analysis/contact_links.py).
"""

import json
import re
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, WrenchStamped
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from almega_fto_ros.core.analysis.contact_links import ContactCase, case_overrides
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.offline.replay import ReplayOptions, figures, replay
from almega_fto_ros.system.live_layout import layout_json
from foxclient import FoxgloveClient
from rostest import (Collector, release_when_subscribed, ros_env, start, start_paused_bringup,
                     stop, unique_domain)

Q0 = np.array([0.0, 0.3, 0.4, 0.3, 1.0, 0.0])
#: A point on link_6's cylinder side (radius 0.045 m about x, from x = 0 to 0.02 m), its
#: outward normal.
POINT = np.array([0.01, 0.0, 0.045])
NORMAL = np.array([0.0, 0.0, 1.0])
MARKERS = '/fto_observer/contact_markers'
#: The live view's address in bringup's log.
URL = re.compile(r'live view on (ws://127\.0\.0\.1:\d+)')
TOPICS = {'/joint_states': JointState,      # the simulator waits for this subscriber too
          '/fto_observer/contact_point': PointStamped,
          '/fto_observer/contact_force': WrenchStamped,
          '/fto_observer/contact_markers': MarkerArray,
          '/almega_sim/contact_point': PointStamped,
          '/almega_sim/contact_wrench': WrenchStamped,
          '/diagnostics': DiagnosticArray}


def overrides() -> list:
    """Return the --set arguments of the contact (the study's motion, omega 3 rad/s)."""
    model = RobotModel.from_name('almega16')
    over, _, _ = case_overrides(model, ContactCase(5, 'link_6', POINT, NORMAL, 3.0), Q0)
    args = []
    for node, values in over.items():
        for key, value in values.items():
            args += ['--set', f'{node}.{key}={json.dumps(value)}']
    return args


def observer_diagnostics(col) -> dict:
    """Return the newest key-values of fto_observer in /diagnostics that carry a contact."""
    for msg in reversed(col.msgs['/diagnostics']):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name.endswith('fto_observer') and 'contact_kind' in values \
                    and values['contact_kind'] != 'none yet':
                return values
    return {}


def test_contact_point_force_and_markers_are_published(tmp_path):
    """A push on the flange: the observer's contact point within 2 cm of the simulator's
    true one at the same stamp, the force within 15 % of the true force (direction and
    magnitude), markers with the point, the arrow and the link, the link in /diagnostics,
    the markers cleared when the contact ends, and replay's event (localizations, the peak's
    stamp, force and point) equal to the node's."""
    domain = unique_domain()
    col = Collector(domain, TOPICS)
    proc = None
    try:
        bag = tmp_path / 'run.mcap'
        proc = start_paused_bringup(col, ['--scenario', 'contact_almega16', '--mode',
                                          'lockstep', '--record', str(bag), '--set',
                                          'fto_observer.localization.rate_hz=100.0']
                                    + overrides(), ros_env(domain), tmp_path / 'bringup.log')
        assert col.wait_for('/fto_observer/contact_point', 5, 120.0), \
            (tmp_path / 'bringup.log').read_text()[-3000:]
        proc.wait(timeout=120.0)
        with col.lock:
            points = list(col.msgs['/fto_observer/contact_point'])
            forces = list(col.msgs['/fto_observer/contact_force'])
            markers = list(col.msgs['/fto_observer/contact_markers'])
            truth = {(m.header.stamp.sec, m.header.stamp.nanosec): m
                     for m in col.msgs['/almega_sim/contact_point']}
            wrench = {(m.header.stamp.sec, m.header.stamp.nanosec): m
                      for m in col.msgs['/almega_sim/contact_wrench']}
        assert len(points) == len(forces) >= 5
        errors, ferrors = [], []
        for p, f in zip(points, forces):
            key = (p.header.stamp.sec, p.header.stamp.nanosec)
            assert p.header.frame_id == 'base_link' and f.header.frame_id == 'base_link'
            if key in truth:
                t = truth[key].point
                errors.append(np.linalg.norm([p.point.x - t.x, p.point.y - t.y,
                                              p.point.z - t.z]))
                fw, tw = f.wrench.force, wrench[key].wrench.force
                true_f = np.array([tw.x, tw.y, tw.z])
                if np.linalg.norm(true_f) > 20.0:
                    ferrors.append(np.linalg.norm(np.array([fw.x, fw.y, fw.z]) - true_f)
                                   / np.linalg.norm(true_f))
        assert len(errors) >= 5 and np.median(errors) < 0.02, errors
        assert ferrors and np.median(ferrors) < 0.15, ferrors
        full = [m for m in markers if len(m.markers) > 1]
        assert full, 'no marker array with markers'
        assert full[-1].markers[0].action == Marker.DELETEALL
        kinds = {mk.type for mk in full[-1].markers[1:]}
        assert {Marker.SPHERE, Marker.ARROW, Marker.SPHERE_LIST, Marker.TEXT_VIEW_FACING} <= kinds
        assert 'link_6' in next(mk.text for mk in full[-1].markers if mk.text)
        assert all(mk.header.frame_id == 'base_link' for mk in full[-1].markers)
        first_full = next(i for i, m in enumerate(markers) if len(m.markers) > 1)
        assert any(len(m.markers) == 1 and m.markers[0].action == Marker.DELETEALL
                   for m in markers[first_full:]), 'markers not cleared after the contact'
        diag = observer_diagnostics(col)
        assert diag.get('contact_link') == 'link_6', diag
        assert float(diag['contact_residual_nm']) < 1.0
        # replay of the recorded bag reports the node's contact: its localizations and the
        # one with the largest force, equal
        rep = replay(ReplayOptions(bag=str(bag), t_from='0', progress=False))
        events = figures(rep)['contacts']
        assert len(events) == 1 and events[0]['localizations'] == len(points)
        peak = max(range(len(forces)), key=lambda i: np.linalg.norm(
            [forces[i].wrench.force.x, forces[i].wrench.force.y, forces[i].wrench.force.z]))
        f, p = forces[peak], points[peak]
        assert events[0]['at_s'] == pytest.approx(f.header.stamp.sec + 1e-9 *
                                                  f.header.stamp.nanosec, abs=1e-9)
        np.testing.assert_allclose(events[0]['force'], [f.wrench.force.x, f.wrench.force.y,
                                                        f.wrench.force.z], rtol=1e-9)
        np.testing.assert_allclose(events[0]['point'], [p.point.x, p.point.y, p.point.z],
                                   rtol=1e-9)
        assert events[0]['link'] == 'link_6' and events[0]['kind'] == 'point'
    finally:
        if proc is not None:
            stop(proc)
        col.close()


def test_a_foxglove_client_decodes_the_contact_markers(tmp_path):
    """``bringup --live`` on the same push: an independent Foxglove client subscribed to
    ~/contact_markers receives marker arrays whose advertised ros2msg schema decodes to the
    point (a sphere near the simulator's contact position), the arrow and the highlighted link,
    and the clearing array after the contact; the topics of the layout's 3D panel (the arm's
    URDF, the joint states, the markers) are all served."""
    domain = unique_domain()
    log = tmp_path / 'bringup.log'
    col = Collector(domain, {})
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--scenario', 'contact_almega16',
                  '--mode', 'lockstep', '--no-status', '--live', '0',
                  '--set', 'almega_sim.start_paused=true'] + overrides(),
                 ros_env(domain), log)
    client = None
    try:
        end = time.monotonic() + 120.0
        while not (match := URL.search(log.read_text() if log.exists() else '')):
            assert time.monotonic() < end and proc.poll() is None, log.read_text()[-3000:]
            time.sleep(0.1)
        client = FoxgloveClient(match.group(1), [MARKERS])
        # a lockstep run is over in seconds: the simulator starts once the live view forwards
        release_when_subscribed(col, {MARKERS: ['live']})
        assert proc.wait(240) == 0, log.read_text()[-3000:]
    finally:
        stop(proc)
        col.close()
        if client is not None:
            client.close()
    channel = client.advertised()[MARKERS]
    assert channel['schemaName'] == 'visualization_msgs/msg/MarkerArray'
    # the layout's 3D panel: the arm from /robot_description posed by /joint_states, and the
    # markers, all served by the live view
    panel = json.loads(layout_json(6))['content']['items'][1]['content']
    assert panel['panelType'] == 'ThreeDee'
    arm = panel['config']['layers']['arm']
    needed = {arm['topic'], arm['jointStatesTopic'], *panel['config']['topics']}
    assert needed == {'/robot_description', '/joint_states', MARKERS}
    assert needed <= set(client.advertised())
    arrays = [m for _, m in client.decode(MARKERS)]
    full = [a for a in arrays if len(a.markers) > 1]
    assert full, f'{len(arrays)} marker arrays, none with markers'
    sphere = next(mk for mk in full[-1].markers if mk.type == Marker.SPHERE)
    position = np.array([sphere.pose.position.x, sphere.pose.position.y,
                         sphere.pose.position.z])
    model = RobotModel.from_name('almega16')
    over, _, _ = case_overrides(model, ContactCase(5, 'link_6', POINT, NORMAL, 3.0), Q0)
    assert np.linalg.norm(position - np.array(over['almega_sim']['contact.position'])) < 0.03
    assert {Marker.ARROW, Marker.SPHERE_LIST} <= {mk.type for mk in full[-1].markers}
    assert any(len(a.markers) == 1 and a.markers[0].action == Marker.DELETEALL
               for a in arrays[arrays.index(full[0]):])
