# The cell cycle of `pick` on the six-axis Almega 16 (exact model, no sensor noise: what the
# part alone does to the observer): a 2 kg part with its centre of mass a few centimetres off
# the tool point picked at 3.5 s (rest 3-5 s), placed at 9.5 s and picked again at 10.5 s
# (rest 9-11 s), and a 150 N push on the tool at 14 s while it is held. Not told of the part,
# the observer counts false positives; told (payload.*, `simulate --tell-payload 0`), not.
/**:
  ros__parameters:
    model: almega16
    friction:
      coulomb: [8.0, 8.0, 4.0, 0.3, 0.15, 0.015]
      viscous: [6.0, 6.0, 3.0, 0.1, 0.05, 0.005]
almega_sim:
  ros__parameters:
    duration: 14.5
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.3, 0.0, 1.0, 0.0]
    initial_velocity: [0.8, 0.6, 0.5, 1.0, 0.6, 1.0]
    plant:
      part:
        mass: 2.0
        com: [0.03, -0.02, 0.06]
        inertia: [0.004, 0.005, 0.003, 0.0, 0.0, 0.0]
        times: [3.5, 9.5, 10.5]
    disturbances: [push]
    disturbance:
      push: {type: tool_force, force: [-150.0, 0.0, 0.0], t_start: 14.0, duration: 0.2}
effort_controller:
  ros__parameters:
    reference:
      type: sin
      amplitude: [0.8, 0.6, 0.5, 1.0, 0.6, 1.0]
      omega: 1.0
      offset: [0.0, 0.0, 0.3, 0.0, 1.0, 0.0]
      rest_times: [3.0, 5.0, 9.0, 11.0]
    kp: [40000.0, 40000.0, 10000.0, 140.0, 80.0, 4.0]
    kd: [2000.0, 2000.0, 400.0, 3.0, 1.5, 0.08]
fto_observer:
  ros__parameters:
    collision:
      contact_threshold: [4.14, 3.6, 1.58, 2.0, 2.0, 1.5]
      collision_threshold: [6.21, 5.41, 2.38, 3.0, 3.0, 2.25]
