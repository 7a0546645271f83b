# A collision: the paper trajectory, kept inside the joint ranges (axis 3 offset by +0.4 rad so
# that it swings -0.4..+1.2 rad within -45..+90 deg, stops enforced), default sensor noise, and
# a 150 N push on the tool (base -x, i.e. against the forward-reaching arm) for 0.2 s at t = 3 s.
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
    duration: 6.0
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.4]
    initial_velocity: [1.0, 1.0, 0.8]
    noise:
      enabled: true
    disturbances: [paper_sin, push]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}
      push: {type: tool_force, force: [-150.0, 0.0, 0.0], t_start: 3.0, duration: 0.2}
effort_controller:
  ros__parameters:
    # The Almega's gains: stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time
    # default: axis 3's small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference: {type: sin, amplitude: [1.0, 1.0, 0.8], omega: 1.0, offset: [0.0, 0.0, 0.4]}
fto_observer:
  ros__parameters:
    # The Almega's thresholds, as the tuning step chose them on the realistic plant
    # (docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
