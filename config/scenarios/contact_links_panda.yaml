# contact_links.yaml on a Franka Panda (the example-robot-data URDF and its collision meshes,
# the 7 arm joints; the fingers locked) as a realistic plant: every body off by up to +-25 %
# (COM 1 cm), a 1 kg payload, sigmoid friction, 0.1 N·m link-torque-sensor noise, velocity
# noise, stamp jitter and drops (as config/scenarios/panda_real.yaml); computed-torque control about
# the "ready" pose. `contact_links --scenario contact_links_panda` sets the contacts.
/**:
  ros__parameters:
    urdf_path: package://example-robot-data/robots/panda_description/urdf/panda.urdf
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
                  panda_joint6, panda_joint7]
    base_frame: panda_link0
    tool_frame: panda_hand_tcp
    rate_hz: 1000.0
    friction:
      model: coulomb_viscous
      coulomb: [0.3, 0.4, 0.3, 0.6, 0.4, 0.2, 0.3]
      viscous: [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05]
almega_sim:
  ros__parameters:
    duration: 2.0
    enforce_joint_limits: true
    initial_position: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    initial_velocity: 0.0
    noise: {enabled: true}
    plant:
      inertia_perturbation: 0.25
      com_perturbation: 0.01
      seed: 7
      payload: {mass: 1.0, com: [0.02, 0.01, 0.05], radius: 0.03}
    friction:
      model: sigmoid
      phi1: [0.55, 0.87, 0.64, 1.28, 0.84, 0.30, 0.50]
      phi2: [25.0, 25.0, 25.0, 25.0, 30.0, 30.0, 30.0]
      phi3: [0.04, 0.025, -0.04, -0.05, 0.03, 0.03, 0.02]
      viscous: [0.06, 0.08, 0.07, 0.08, 0.03, 0.02, 0.03]
      offset: [0.05, -0.1, 0.03, 0.08, -0.02, 0.01, 0.0]
    effort_sensor: {noise_stddev: 0.1, resolution: 0.001}
    timing: {stamp_jitter: 5.0e-5, drop_probability: 0.01, max_dropped: 8}
    disturbances: ['']
    contact:
      enabled: true
      shape: plane
      region: lower_arm
      stiffness: 0.0
      damping: 200.0
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: 0.0, omega: 1.0,
                offset: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]}
    computed_torque: true
    kp: 1600.0
    kd: 80.0
    reaction:
      strategy: none
fto_observer:
  ros__parameters:
    # Twice the default bandwidth (tune's (K1, K2) = (400, 4e4)): the Panda's light links
    # bounce off the plane in about 10 ms at 0.1 m/s, and the 0.1 N·m sensor noise allows it.
    K1: 400.0
    K2: 40000.0
    collision: {contact_threshold: 1.0, collision_threshold: 1.5}
