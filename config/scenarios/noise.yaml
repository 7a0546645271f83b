# The paper's Table 1 trajectory and disturbance with the default sensor noise (encoder quantum
# 6e-6 rad, velocity noise 1e-3 rad/s): 60 s without collision (false positives), then a
# 20 N·m step on every joint at t = 60 s (detection delay).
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
    enforce_joint_limits: false
    noise:
      enabled: true
    disturbances: [paper_sin, step20]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}
      step20: {type: step, value: 20.0, t_start: 60.0}
effort_controller:
  ros__parameters:
    # The Almega's gains: stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time
    # default: axis 3's small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
fto_observer:
  ros__parameters:
    # The Almega's thresholds, as the tuning step chose them on the realistic plant
    # (docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
