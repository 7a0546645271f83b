# A perturbed Franka Panda (the example-robot-data URDF, its 7 arm joints; the fingers are
# locked) as a realistic plant, for the real-arm tests (test/ros/test_first_hour.py) and the
# tools' benchmark (`almega-fto bench`). Nominal model: the public URDF with a guessed
# Coulomb + viscous friction. Plant: every body off by up to +-25 % (COM 1 cm), a 1 kg
# payload at the TCP, sigmoid friction (the model Gaz et al., IEEE RA-L 2019, identified for
# this arm; the values here are ours), link-torque-sensor noise 0.1 N·m, velocity noise,
# stamp jitter and drops (the public 1 kHz logs show steps of 1 to 8.8 ms). Controller:
# computed torque, kp = w^2, kd = 2 w with w = 40 rad/s (diagonal PD gains destabilize the
# mode in which axes 1 and 3 counter-rotate, whose inertia is tiny near q2 = 0). Motion about
# the "ready" pose.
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
    duration: 20.5
    enforce_joint_limits: true
    initial_position: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    initial_velocity: 0.5     # start on the reference (q_dot_d(0)), as the Almega scenarios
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
    disturbances: [push]
    disturbance:
      push: {type: tool_force, force: [0.0, 0.0, -150.0], t_start: 20.0, duration: 0.2}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5], omega: 1.0,
                offset: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]}
    computed_torque: true
    kp: 1600.0
    kd: 80.0
fto_observer:
  ros__parameters:
    # The packaged per-joint thresholds are the Almega's; `calibrate` sets this arm's.
    collision: {contact_threshold: 8.0, collision_threshold: 12.0}
