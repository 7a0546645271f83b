# A perturbed UR5 (the example-robot-data URDF) as a realistic plant, for the real-arm tests
# (test/ros/test_first_hour.py).
# Nominal model: the public URDF with a guessed Coulomb + viscous friction. Plant: every body
# off by up to +-25 % (COM 1 cm), a 2 kg payload at tool0, sigmoid friction, torque noise
# 0.2 N·m, velocity noise, stamp jitter and drops. Gains: kp = M_ii w^2, kd = 2 M_ii w with
# w = 40 rad/s and M at q = 0 (critically damped joints; kd h / M = 0.08 at 1 kHz).
/**:
  ros__parameters:
    urdf_path: package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
    joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint,
                  wrist_2_joint, wrist_3_joint]
    base_frame: base_link
    tool_frame: tool0
    rate_hz: 1000.0
    friction:
      model: coulomb_viscous
      coulomb: [3.0, 3.0, 2.0, 1.0, 1.0, 1.0]
      viscous: [2.0, 2.0, 1.0, 0.5, 0.5, 0.5]
almega_sim:
  ros__parameters:
    duration: 20.5
    enforce_joint_limits: true
    initial_position: 0.0
    initial_velocity: [0.8, 0.6, 0.8, 0.8, 0.8, 0.8]     # start on the reference (q_dot_d(0)), as the Almega scenarios
    noise: {enabled: true}
    plant:
      inertia_perturbation: 0.25
      com_perturbation: 0.01
      seed: 5
      payload: {mass: 2.0, com: [0.03, 0.02, 0.06], radius: 0.04}
    friction:
      model: sigmoid
      phi1: [7.0, 7.5, 5.0, 2.0, 2.2, 1.8]
      phi2: [30.0, 35.0, 40.0, 50.0, 50.0, 60.0]
      phi3: [0.01, -0.02, 0.015, 0.0, -0.01, 0.02]
      viscous: [3.0, 3.2, 2.0, 0.7, 0.8, 0.6]
      offset: [0.2, -0.3, 0.1, 0.05, -0.05, 0.02]
    effort_sensor: {noise_stddev: 0.2, resolution: 0.001}
    timing: {stamp_jitter: 5.0e-5, drop_probability: 0.01, max_dropped: 8}
    disturbances: [push]
    disturbance:
      push: {type: tool_force, force: [0.0, 0.0, -150.0], t_start: 20.0, duration: 0.2}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: [0.8, 0.6, 0.8, 0.8, 0.8, 0.8], omega: 1.0, offset: 0.0}
    kp: [7000.0, 6350.0, 1340.0, 386.0, 405.0, 27.4]
    kd: [350.0, 317.0, 67.0, 19.3, 20.3, 1.37]
fto_observer:
  ros__parameters:
    # The packaged per-joint thresholds are the Almega's; `calibrate` sets this arm's.
    collision: {contact_threshold: 8.0, collision_threshold: 12.0}
