# The package defaults of config/almega_fto.yaml with the joint stops on and a trajectory
# inside every joint range: what each node runs when started alone (`ros2 run almega_fto_ros
# almega_sim`, no arguments; nodes/common.py NODE_SCENARIO) and `bringup --scenario default`.
# The paper's q_d = sin t on every joint (paper_table1, stops off) sends axis 3 below its -45°
# stop; here axis 3 swings 0.3 +- 0.5 rad, inside [-0.785, 1.571] rad. The paper disturbance
# tau_d = sin t [N·m], the momentum FTO with alpha = 1 and the thresholds the tuning step chose.
almega_sim:
  ros__parameters:
    enforce_joint_limits: true
    # Start on the reference: q(0) = q_d(0), q_dot(0) = q_dot_d(0).
    initial_position: [0.0, 0.0, 0.3]
    initial_velocity: [1.0, 1.0, 0.5]
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: [1.0, 1.0, 0.5], omega: 1.0, offset: [0.0, 0.0, 0.3]}
fto_observer:
  ros__parameters:
    observer: fto_momentum
