# The cell cycle of `pick` on a UR5 (the example-robot-data URDF; exact model, no sensor
# noise): a 2 kg part with its centre of mass a few centimetres off tool0 picked at 3.5 s
# (rest 3-5 s), placed at 9.5 s and picked again at 10.5 s (rest 9-11 s), and a 150 N push
# down on the tool at 14 s while it is held. Gains as config/scenarios/ur5_real.yaml (critically
# damped joints at 40 rad/s); thresholds 8 / 12 N·m.
/**:
  ros__parameters:
    urdf_path: package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
    joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint,
                  wrist_2_joint, wrist_3_joint]
    base_frame: base_link
    tool_frame: tool0
    friction:
      coulomb: [3.0, 3.0, 2.0, 1.0, 1.0, 1.0]
      viscous: [2.0, 2.0, 1.0, 0.5, 0.5, 0.5]
almega_sim:
  ros__parameters:
    duration: 14.5
    enforce_joint_limits: true
    initial_position: 0.0
    initial_velocity: [0.8, 0.6, 0.8, 0.8, 0.8, 0.8]
    plant:
      part:
        mass: 2.0
        com: [0.03, -0.02, 0.06]
        inertia: [0.004, 0.005, 0.003, 0.0, 0.0, 0.0]
        times: [3.5, 9.5, 10.5]
    disturbances: [push]
    disturbance:
      push: {type: tool_force, force: [0.0, 0.0, -150.0], t_start: 14.0, duration: 0.2}
effort_controller:
  ros__parameters:
    reference:
      type: sin
      amplitude: [0.8, 0.6, 0.8, 0.8, 0.8, 0.8]
      omega: 1.0
      offset: 0.0
      rest_times: [3.0, 5.0, 9.0, 11.0]
    kp: [7000.0, 6350.0, 1340.0, 386.0, 405.0, 27.4]
    kd: [350.0, 317.0, 67.0, 19.3, 20.3, 1.37]
fto_observer:
  ros__parameters:
    collision: {contact_threshold: 8.0, collision_threshold: 12.0}
