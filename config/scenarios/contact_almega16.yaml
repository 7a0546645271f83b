# The contact scenario (contact.yaml) on the 6-axis Almega 16 (urdf/almega16.urdf): axis 1
# sweeps q_1 = sin(omega t) rad, the other axes held at (0, 0.4, 0, 1.0, 0) rad, and the tool
# runs head-on into a spring-damper plane with the stiffness of the ISO/TS 15066 region "lower
# arms and wrist joints" (Annex A, Table A.3: 40 N/mm) where q_1 = 0.8 rad. Friction, gains and
# thresholds as almega16.yaml.
/**:
  ros__parameters:
    model: almega16
    friction:
      coulomb: [8.0, 8.0, 4.0, 0.3, 0.15, 0.015]
      viscous: [6.0, 6.0, 3.0, 0.1, 0.05, 0.005]
almega_sim:
  ros__parameters:
    duration: 4.0
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.4, 0.0, 1.0, 0.0]
    initial_velocity: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    noise:
      enabled: true
    disturbances: ['']          # none: the contact body is the only external force
    contact:
      enabled: true
      shape: plane
      # the tool point at q = (0.8, 0, 0.4, 0, 1.0, 0); the normal against its motion there
      position: [0.5573, 0.5738, 0.6484]
      normal: [0.7174, -0.6967, 0.0]
      region: lower_arm
      stiffness: 0.0          # the region's: 4.0e4 N/m
      damping: 200.0
effort_controller:
  ros__parameters:
    reference:
      type: sin
      amplitude: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      omega: 1.0
      offset: [0.0, 0.0, 0.4, 0.0, 1.0, 0.0]
    kp: [40000.0, 40000.0, 10000.0, 140.0, 80.0, 4.0]
    kd: [2000.0, 2000.0, 400.0, 3.0, 1.5, 0.08]
    reaction:
      strategy: none
      reflex_gain: 1.0
      damping: [200.0, 200.0, 50.0, 1.0, 0.6, 0.04]
      reflex_duration: 0.3
fto_observer:
  ros__parameters:
    collision:
      contact_threshold: [4.14, 3.6, 1.58, 2.0, 2.0, 1.5]
      collision_threshold: [6.21, 5.41, 2.38, 3.0, 3.0, 2.25]
