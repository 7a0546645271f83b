# A physical contact (issue 27): axis 1 sweeps q_1 = sin(omega t) rad (axes 2 and 3 held at 0
# and 0.4 rad) and the tool runs head-on into a spring-damper plane with the stiffness of the
# ISO/TS 15066 region "lower arms and wrist joints" (Annex A, Table A.3: 40 N/mm), placed where
# q_1 = 0.8 rad: at omega = 1 rad/s (this file) the tool meets it at t = 0.93 s at 0.53 m/s;
# `--set effort_controller.reference.omega=0.5 --set almega_sim.initial_velocity=[0.5,0,0]`
# is the slow case (t = 1.85 s, 0.26 m/s). The reaction: effort_controller.reaction.strategy.
/**:
  ros__parameters:
    # The Almega 16's joint friction, eq. (2) (as collision.yaml: the system file fits any
    # arm and has none).
    friction:
      coulomb: [8.0, 8.0, 4.0]
      viscous: [6.0, 6.0, 3.0]
almega_sim:
  ros__parameters:
    duration: 4.0
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.4]
    initial_velocity: [1.0, 0.0, 0.0]
    noise:
      enabled: true
    disturbances: ['']          # none: the contact body is the only external force
    contact:
      enabled: true
      shape: plane
      # the tool point at q = (0.8, 0, 0.4); the normal against the tool's motion there
      position: [0.6096, 0.6277, 0.708]
      normal: [0.7174, -0.6967, 0.0]
      region: lower_arm
      stiffness: 0.0          # the region's: 4.0e4 N/m
      damping: 200.0
effort_controller:
  ros__parameters:
    # The Almega's gains (as collision.yaml)
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference: {type: sin, amplitude: [1.0, 0.0, 0.0], omega: 1.0, offset: [0.0, 0.0, 0.4]}
    reaction:
      strategy: none
      reflex_gain: 1.0
      damping: [40.0, 40.0, 10.0]
      reflex_duration: 0.3
fto_observer:
  ros__parameters:
    # The Almega's thresholds (as collision.yaml: the tuning step's choice)
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
