# A realistic plant: what a real Almega 16 gives a nominal observer. The nodes' model (the
# observer's and the controller's) stays the packaged URDF with the packaged Coulomb + viscous
# friction guess; the simulated arm differs from it as a real one would:
# - every body's mass and rotational inertia off by up to +-25 %, centres of mass by up to 2 cm
#   (seeded: the same "arm" every run);
# - a 5 kg payload at the tool that the URDF lacks;
# - sigmoid friction (Gaz et al., IEEE RA-L 2019) with viscous part and a constant offset;
# - effort as a noisy torque sensor (1 N·m noise, 0.01 N·m quantum), encoder quantum and
#   velocity noise as in `noise`;
# - stamps with 50 us jitter, and gaps of 1-8 missing states (1 % of the samples start one),
#   as in real 1 kHz logs.
# Motion: the paper trajectory kept inside the joint ranges (as in `collision`), contact-free
# for 60 s (phantom torque, false positives), then a 150 N push on the tool for 0.2 s.
almega_sim:
  ros__parameters:
    duration: 60.5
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
      push: {type: tool_force, force: [-150.0, 0.0, 0.0], t_start: 60.0, duration: 0.2}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: [1.0, 1.0, 0.8], omega: 1.0, offset: [0.0, 0.0, 0.4]}
