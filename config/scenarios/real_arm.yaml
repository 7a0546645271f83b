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
/**:
  ros__parameters:
    # The Almega 16's joint friction, eq. (2), the same for the plant and the observer's
    # nominal model unless a section below overrides one of them. The paper gives no values;
    # these are estimates for RV-reducer joints of a 6 kg-payload arm (link side): F_c a few %
    # of rated torque.
    friction:
      coulomb: [8.0, 8.0, 4.0]
      viscous: [6.0, 6.0, 3.0]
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
    # The Almega's gains: stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time
    # default: axis 3's small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference: {type: sin, amplitude: [1.0, 1.0, 0.8], omega: 1.0, offset: [0.0, 0.0, 0.4]}
fto_observer:
  ros__parameters:
    # The Almega's thresholds, as the tuning step chose them on the realistic plant
    # (docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
