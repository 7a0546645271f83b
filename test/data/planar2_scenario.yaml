# A foreign robot through the same code: the two-link planar test arm.
/**:
  ros__parameters:
    urdf_path: test/data/planar2.urdf
    joint_names: [shoulder, elbow]
    tool_frame: tool0
    friction: {coulomb: [1.0, 0.5], viscous: [0.5, 0.2], epsilon: 0.01}
almega_sim:
  ros__parameters:
    duration: 3.0
    initial_velocity: [0.5, 0.5]
    disturbances: [wave, push]
    disturbance:
      wave: {type: sin, amplitude: [2.0, 1.0], omega: 2.0}
      push: {type: tool_force, force: [0.0, 0.0, -30.0], t_start: 1.5, duration: 0.5}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: [0.5, 0.5], omega: 1.0, offset: [0.0, 0.0]}
    kp: [2000.0, 1000.0]
    kd: [100.0, 50.0]
fto_observer:
  ros__parameters:
    alpha: 0.7        # exact model, no noise: the finite-time form (the test asserts 0.01 N·m)
    collision: {contact_threshold: 3.0, collision_threshold: 6.0}
