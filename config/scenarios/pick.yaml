# A cell cycle on the realistic Almega 16 (the plant of `real_arm`: every body off by up to
# +-25 %, COM by 2 cm, a 5 kg tool the URDF lacks, sigmoid friction, torque and velocity noise,
# stamp jitter and gaps): the arm moves, stops, picks a 2 kg part whose centre of mass is a few
# centimetres off the tool point, moves with it, stops and places it, picks it again, and is
# pushed (150 N on the tool, 0.2 s) while holding it.
# - rest phases (reference.rest_times, each with 0.5 s to slow down and to start again):
#   6-9 s (pick at 7 s), 15-18 s (place at 16 s), 21-24 s (pick at 22 s);
# - the part (plant.part.*) is part of the arm when held: the ground truth leaves it out, so
#   an observer not told of it counts false positives; told (fto_observer/effort_controller
#   payload.*, e.g. `simulate --tell-payload 0`, as a cell program sets it at the pick), not;
# - contact-free up to 30 s, then the push.
# Layer the identified model over it (docs/PAYLOAD.md has the commands and the figures).
/**:
  ros__parameters:
    friction:
      coulomb: [8.0, 8.0, 4.0]
      viscous: [6.0, 6.0, 3.0]
almega_sim:
  ros__parameters:
    duration: 30.5
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.4]
    initial_velocity: [1.0, 1.0, 0.8]
    noise:
      enabled: true
    plant:
      inertia_perturbation: 0.25
      com_perturbation: 0.02
      seed: 16
      payload: {mass: 5.0, com: [0.0, 0.0, 0.05], radius: 0.06}
      part:
        mass: 2.0
        com: [0.03, -0.02, 0.06]
        inertia: [0.004, 0.005, 0.003, 0.0, 0.0, 0.0]
        times: [7.0, 16.0, 22.0]
    friction:
      model: sigmoid
      phi1: [17.0, 15.0, 9.0]
      phi2: [40.0, 55.0, 70.0]
      phi3: [0.02, -0.015, 0.01]
      viscous: [5.0, 7.0, 2.5]
      offset: [0.6, -0.9, 0.4]
    effort_sensor:
      noise_stddev: 1.0
      resolution: 0.01
    timing:
      stamp_jitter: 5.0e-5
      drop_probability: 0.01
      max_dropped: 8
    disturbances: [push]
    disturbance:
      push: {type: tool_force, force: [-150.0, 0.0, 0.0], t_start: 30.0, duration: 0.2}
effort_controller:
  ros__parameters:
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference:
      type: sin
      amplitude: [1.0, 1.0, 0.8]
      omega: 1.0
      offset: [0.0, 0.0, 0.4]
      rest_times: [6.0, 9.0, 15.0, 18.0, 21.0, 24.0]
      rest_ramp: 0.5
fto_observer:
  ros__parameters:
    observer: fto_momentum
    alpha: 1.0
    # real_arm's thresholds (tuned on the identified model, docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
