"""The parameters only the ROS nodes have: topics, QoS, timeouts, the lockstep handshake.

The offline tools have no topics and no wall clock: only the ROS nodes declare these (after
their :data:`~almega_fto_ros.core.params.SCHEMA` section, :func:`node_schema`).
:func:`~almega_fto_ros.core.params.with_defaults` knows SCHEMA alone, so an offline reader of a
node's parameters (a bag's params_yaml) keeps the SCHEMA names.
"""

from typing import Any, Dict, List, Mapping

from .params import CONTROLLER, OBSERVER, SCHEMA, SIM, ParamSpec, check_value

#: In lockstep, a writer of per-state messages holds the first message of a session until it
#: has matched the readers it must reach (``nodes/lockstep.py``, ``LockstepReaders``): the
#: outputs of the three nodes, set by bringup.
LOCKSTEP_READERS = [
    ParamSpec('lockstep_readers', [''], 'In lockstep, OUTPUT=N entries (OUTPUT: one of the '
              "node's per-state outputs, e.g. collision for ~/collision): before the first "
              'message of a session, wait until each such output has matched N readers '
              '(bringup sets them; empty: no wait)', True),
    ParamSpec('lockstep_match_timeout', 10.0, 'Longest such wait [s]; then the message is '
              'published anyway, with a warning naming the output', True, minimum=0.0),
]
SIM_NODE_PARAMS = [
    ParamSpec('mode', 'realtime', 'realtime (wall-clock timer) or lockstep (sim time)', True,
              choices=('realtime', 'lockstep')),
    ParamSpec('watchdog_timeout', 0.1, 'No command for this long -> watchdog action [s] '
              '(0: off)', minimum=0.0),
    ParamSpec('watchdog_action', 'zero', 'zero torque or hold the last command',
              choices=('zero', 'hold')),
    ParamSpec('lockstep_wait_observer', True, 'In lockstep, also wait for the observer '
              'estimate of each state before stepping', True),
    ParamSpec('lockstep_gates', [''], 'In lockstep, progress topics (std_msgs/UInt64: '
              'states received) of consumers the run must not outpace', True),
    ParamSpec('lockstep_window', 20, 'In lockstep, most states published ahead of the '
              'slowest gate', True, minimum=1, maximum=90),
    ParamSpec('wait_subscribers', 2, '/joint_states subscribers to wait for before the '
              'first state (both modes; also waits for a command publisher)', True, minimum=0),
    ParamSpec('start_settle', 0.5, 'Time every peer must stay matched before the first '
              'state is published [s]', True, minimum=0.0),
    ParamSpec('start_paused', False, 'Publish the first state only after a ~/start call '
              '(and the peers, as always)', True),
    ParamSpec('start_settle_from_call', True, 'start_settle also counts from ~/start', True),
    ParamSpec('exit_at_end', True, 'In lockstep, exit when duration is reached', True),
    ParamSpec('sensor_data_qos', False, 'Publish the state best-effort (sensor data QoS)',
              True),
    ParamSpec('command_topic', 'effort_controller/commands', 'Effort commands '
              '(std_msgs/Float64MultiArray in joint_names order; relative to the namespace)',
              True),
    ParamSpec('publish_robot_description', True, "Publish the nominal model's URDF on "
              'robot_description (std_msgs/String, transient-local), as a robot\'s '
              'robot_state_publisher does', True),
    ParamSpec('estimate_topic', 'fto_observer/external_joint_torques', 'In lockstep, the '
              "observer's stamped estimate waited for (lockstep_wait_observer)", True),
    *LOCKSTEP_READERS,
]

CONTROLLER_NODE_PARAMS = [
    ParamSpec('mode', 'realtime', 'realtime or lockstep (pair each state with its estimate)',
              True, choices=('realtime', 'lockstep')),
    ParamSpec('compensation_timeout', 0.05, 'Real time: ignore estimates older than this '
              '[s]', minimum=0.0),
    ParamSpec('sensor_data_qos', False, 'Subscribe to the state best-effort', True),
    ParamSpec('estimate_topic', 'fto_observer/external_joint_torques', "The observer's "
              'stamped estimate (sensor_msgs/JointState, effort) for compensate_disturbance',
              True),
    *LOCKSTEP_READERS,
]

#: Default ``output_rate_hz`` [Hz]: every output with every state up to the 250 Hz real-time
#: default; at 1 kHz the array, the wrench and the flag (but not the stamped per-joint
#: estimate, nor the detection) at 250 Hz keep the observer alone within half a core on two
#: cores (docs/ROS.md, "Rates and CPU": 0.61 core with every output with every state).
OUTPUT_RATE = 250.0

OBSERVER_NODE_PARAMS = [
    ParamSpec('torque_source', 'effort', 'effort: JointState.effort; command: the last '
              'command (zero-order hold)', True, choices=('effort', 'command')),
    ParamSpec('input_timeout', 0.5, 'No state for this long -> diagnostics STALE [s]',
              minimum=0.0),
    ParamSpec('mode', 'realtime', 'realtime or lockstep (lockstep_readers apply)', True,
              choices=('realtime', 'lockstep')),
    ParamSpec('sensor_data_qos', False, 'Subscribe/publish best-effort', True),
    ParamSpec('output_rate_hz', OUTPUT_RATE, 'Most often ~/external_torque, '
              '~/external_wrench and ~/collision are published, by the stamps [Hz] (0: with '
              'every state); ~/collision also on every change; ~/external_joint_torques and '
              'the detection run on every state', True, minimum=0.0),
    ParamSpec('command_topic', 'effort_controller/commands', 'Effort commands for '
              "torque_source: command (ros2_control's <controller>/commands; relative to the "
              'namespace)', True),
    *LOCKSTEP_READERS,
]

#: The parameters of each ROS node that only the node has (not in :data:`SCHEMA`).
NODE_ONLY: Dict[str, List[ParamSpec]] = {
    SIM: SIM_NODE_PARAMS,
    CONTROLLER: CONTROLLER_NODE_PARAMS,
    OBSERVER: OBSERVER_NODE_PARAMS,
}


def node_schema(node: str) -> List[ParamSpec]:
    """Return every parameter the ROS node ``node`` declares: its :data:`SCHEMA` section, then
    its :data:`NODE_ONLY` parameters."""
    return SCHEMA[node] + NODE_ONLY[node]


def check_node_only(node: str, values: Mapping[str, Any]) -> dict:
    """Return the :data:`NODE_ONLY` parameters of ``node`` among flat ``values``, each checked
    by :func:`check_value` as the schema's are (type, range, choice: ``mode``,
    ``watchdog_action``, ``torque_source``); other names are left out.

    Raises:
        ParameterError: On a value of the wrong type, outside its range or not among its
            choices (named ``<node>.<parameter>``).
    """
    specs = {s.name: s for s in NODE_ONLY[node]}
    return {name: check_value(specs[name], value, prefix=f'{node}.')
            for name, value in values.items() if name in specs}
