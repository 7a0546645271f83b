# The paper's Table 1 exactly: q_d = sin t on each joint, tau_d = sin t [N·m] on each joint,
# K1 = 200, K2 = 10000, alpha = 1 (linear). Axis 3's range is -45..+90 deg but sin t reaches
# -57 deg: as in the paper's simulation, the joint stops are lifted here.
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
    duration: 10.0
    enforce_joint_limits: false
    disturbances: [paper_sin]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}
effort_controller:
  ros__parameters:
    # The Almega's gains: stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time
    # default: axis 3's small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference: {type: sin, amplitude: 1.0, omega: 1.0, offset: 0.0}
fto_observer:
  ros__parameters:
    # The Almega's thresholds, as the tuning step chose them on the realistic plant
    # (docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
    observer: fto_momentum
    K1: 200.0
    K2: 10000.0
    alpha: 1.0
