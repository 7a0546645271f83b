# The package defaults of config/almega_fto.yaml with the joint stops on and a trajectory
# inside every joint range: what each node runs when started alone (`ros2 run almega_fto_ros
# almega_sim`, no arguments; nodes/parameters.py NODE_SCENARIO) and `bringup --scenario default`.
# The paper's q_d = sin t on every joint (paper_table1, stops off) sends axis 3 below its -45°
# stop; here axis 3 swings 0.3 +- 0.5 rad, inside [-0.785, 1.571] rad. The paper disturbance
# tau_d = sin t [N·m], the momentum FTO with alpha = 1 and the thresholds the tuning step chose.
/**:
  ros__parameters:
    # The Almega 16's joint friction, eq. (2), the same for the plant and the observer's
    # nominal model unless a section below overrides one of them. The paper gives no values;
    # these are estimates for RV-reducer joints of a 6 kg-payload arm (link side): F_c a few %
    # of rated torque.
    friction:
      coulomb: [8.0, 8.0, 4.0]
      viscous: [6.0, 6.0, 3.0]
almega_sim:
  ros__parameters:
    enforce_joint_limits: true
    # Start on the reference: q(0) = q_d(0), q_dot(0) = q_dot_d(0).
    initial_position: [0.0, 0.0, 0.3]
    initial_velocity: [1.0, 1.0, 0.5]
effort_controller:
  ros__parameters:
    # The Almega's gains: stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time
    # default: axis 3's small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference: {type: sin, amplitude: [1.0, 1.0, 0.5], omega: 1.0, offset: [0.0, 0.0, 0.3]}
fto_observer:
  ros__parameters:
    # The Almega's thresholds, as the tuning step chose them on the realistic plant
    # (docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
    observer: fto_momentum
