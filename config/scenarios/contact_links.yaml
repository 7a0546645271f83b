# Contacts on every link from the third to the last (the contact localization's table,
# docs/CONTACT_LOCALIZATION.md), on the 6-axis Almega 16 (urdf/almega16.urdf, its collision
# primitives) as a realistic plant: every body's mass and inertia off by up to +-25 % and its
# centre of mass by up to 2 cm, a 2 kg payload, sigmoid friction (Gaz et al., IEEE RA-L 2019)
# with offsets, 0.5 N·m torque-sensor noise, encoder and velocity noise, stamp jitter and
# dropped states. `contact_links` sets per contact the link (contact.frame) and the point on
# its surface (contact.offset), the plane the point runs into (contact.position, normal: facing
# the surface there), and a sine reference that moves the point along its outward normal into
# the plane (effort_controller.reference, almega_sim.initial_*); the observer's model is the
# one identified on a contact-free excitation run of this plant (docs/REAL_ARM.md's path),
# or with --observer-model plant the plant's own, with nominal the URDF's.
/**:
  ros__parameters:
    model: almega16
    friction:
      coulomb: [8.0, 8.0, 4.0, 0.3, 0.15, 0.015]
      viscous: [6.0, 6.0, 3.0, 0.1, 0.05, 0.005]
almega_sim:
  ros__parameters:
    duration: 2.0
    enforce_joint_limits: true
    initial_position: [0.0, 0.3, 0.4, 0.3, 1.0, 0.0]
    initial_velocity: 0.0
    noise:
      enabled: true
    plant:
      inertia_perturbation: 0.25
      com_perturbation: 0.02
      seed: 16
      payload: {mass: 2.0, com: [0.0, 0.0, 0.05], radius: 0.05}
    friction:
      model: sigmoid
      phi1: [17.0, 15.0, 9.0, 0.6, 0.3, 0.05]
      phi2: [40.0, 55.0, 70.0, 50.0, 50.0, 50.0]
      phi3: [0.02, -0.015, 0.01, 0.02, -0.01, 0.01]
      viscous: [5.0, 7.0, 2.5, 0.1, 0.05, 0.005]
      offset: [0.6, -0.9, 0.4, 0.05, -0.03, 0.01]
    effort_sensor:
      noise_stddev: 0.5
      resolution: 0.01
    timing:
      stamp_jitter: 5.0e-5
      drop_probability: 0.01
      max_dropped: 8
    disturbances: ['']
    contact:
      enabled: true
      shape: plane
      region: lower_arm
      stiffness: 0.0          # the region's: 4.0e4 N/m
      damping: 200.0
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: 0.0, omega: 1.0, offset: [0.0, 0.3, 0.4, 0.3, 1.0, 0.0]}
    kp: [40000.0, 40000.0, 10000.0, 140.0, 80.0, 4.0]
    kd: [2000.0, 2000.0, 400.0, 3.0, 1.5, 0.08]
    reaction:
      strategy: none
fto_observer:
  ros__parameters:
    collision:
      contact_threshold: [4.14, 3.6, 1.58, 2.0, 2.0, 1.5]
      collision_threshold: [6.21, 5.41, 2.38, 3.0, 3.0, 2.25]
