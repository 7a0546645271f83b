"""The Foxglove layout of the live view (``bringup --live``), built for an arm and a namespace.

One plot per joint of the estimate τ̂_i (``fto_observer/external_joint_torques``, effort) against
the applied disturbance τ_d,i (``almega_sim/true_disturbance``) [N·m], both on their header
stamps; the collision flag as a state transition; the wrench at the tool frame (force [N],
torque [N·m]); beside them a 3D panel (:func:`arm_view`): the arm and where it was hit. Built
with the SDK's own layout types (``foxglove.layouts``), so the text is
what Foxglove imports ("Import layout"). The packaged files ``config/foxglove_layout.json``
(3 axes) and ``config/foxglove_layout_almega16.json`` (6 axes) are its output (the
``foxglove_layout`` command writes them; a test checks it).
"""

import json
from typing import List

from ..errors import ParameterError
from ..nodes.conversions import in_namespace
from ..recording.messages import COLLISION, ESTIMATES, TRUTH, WRENCH

#: The observer's contact markers (the 3D panel).
CONTACT_MARKERS = '/fto_observer/contact_markers'
#: Colours of the two series of each joint plot: estimate, truth.
COLOURS = ('#1f77b4', '#d62728')


def arm_view(topic, base_frame: str = 'base_link'):
    """Return the 3D panel: the arm from ``/robot_description`` posed by ``/joint_states``
    (Foxglove's URDF layer in joint-states mode: no TF needed), in ``base_frame``, with the
    observer's contact markers (the point, the force arrow, the link highlighted)."""
    import foxglove.layouts as fl
    urdf = fl.BaseRendererUrdfLayerSettings(
        layer_id='foxglove.Urdf', label='arm', source_type='topic',
        topic=topic('/robot_description'), control_mode='jointStates',
        joint_states_topic=topic('/joint_states'), display_mode='auto', order=1)
    topics = {topic(CONTACT_MARKERS): fl.BaseRendererRosMarkerTopicSettings(visible=True)}
    return fl.ThreeDeePanel(title='where the arm was hit (3D)', config=fl.ThreeDeeConfig(
        layers={'arm': urdf}, topics=topics, fixed_frame=base_frame, follow_tf=base_frame))


def layout_json(joints: int, namespace: str = '', base_frame: str = 'base_link') -> str:
    """Return the layout (JSON text) for an arm of ``joints`` axes in ``namespace``, its 3D
    panel in ``base_frame``.

    Raises:
        ParameterError: ``joints`` outside 1..12.
    """
    if not 1 <= joints <= 12:
        raise ParameterError('--joints', joints, 'an integer in 1..12')
    import foxglove.layouts as fl

    def topic(name: str) -> str:
        return in_namespace(name, namespace)

    def joint_plot(i: int):
        series = [fl.PlotSeries(value=f'{topic(ESTIMATES)}.effort[{i}]', label=f'τ̂_{i + 1}',
                                color=COLOURS[0], timestamp_method='headerStamp'),
                  fl.PlotSeries(value=f'{topic(TRUTH)}.effort[{i}]', label=f'τ_d,{i + 1}',
                                color=COLOURS[1], line_style='dashed',
                                timestamp_method='headerStamp')]
        return fl.PlotPanel(title=f'joint {i + 1}: estimate vs disturbance [N·m]',
                            config=fl.PlotConfig(paths=series, show_legend=True,
                                                 time_window_mode='sliding',
                                                 following_view_width=10.0,
                                                 y_axis_label='N·m'))

    rows = (joints + 2) // 3
    joint_rows = [fl.SplitItem(content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(content=joint_plot(i)) for i in range(r * 3, min(joints, r * 3 + 3))]))
        for r in range(rows)]
    flag = fl.StateTransitionsPanel(title='collision flag', config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f'{topic(COLLISION)}.data', label='collision',
                                         timestamp_method='receiveTime')]))
    components = [('force', 'x'), ('force', 'y'), ('force', 'z'),
                  ('torque', 'x'), ('torque', 'y'), ('torque', 'z')]
    wrench = fl.PlotPanel(title='wrench at the tool frame [N, N·m]', config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f'{topic(WRENCH)}.wrench.{part}.{axis}',
                             label=f'{part[0].upper()}{axis}', timestamp_method='headerStamp')
               for part, axis in components],
        show_legend=True, time_window_mode='sliding', following_view_width=10.0))
    bottom = fl.SplitItem(proportion=0.6, content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=1, content=flag), fl.SplitItem(proportion=2, content=wrench)]))
    plots = fl.SplitContainer(direction='column', items=[*joint_rows, bottom])
    layout = fl.Layout(content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=2, content=plots),
        fl.SplitItem(proportion=1, content=arm_view(topic, base_frame))]))
    return json.dumps(json.loads(layout.to_json()), indent=1, ensure_ascii=False) + '\n'


def layout_topics(text: str) -> List[str]:
    """Return the topics a layout's series read (the part of each path before the field)."""
    found = set()

    def walk(node) -> None:
        if isinstance(node, dict):
            value = node.get('value')
            if isinstance(value, str) and value.startswith('/'):
                found.add(value.split('.', 1)[0])
            for child in node.values():
                walk(child)
        elif isinstance(node, list):
            for child in node:
                walk(child)
    walk(json.loads(text))
    return sorted(found)


__all__ = ['COLOURS', 'layout_json', 'layout_topics']
