# The paper's Table 1 exactly: q_d = sin t on each joint, tau_d = sin t [N·m] on each joint,
# K1 = 200, K2 = 10000, alpha = 1 (linear). Axis 3's range is -45..+90 deg but sin t reaches
# -57 deg: as in the paper's simulation, the joint stops are lifted here.
almega_sim:
  ros__parameters:
    duration: 10.0
    enforce_joint_limits: false
    disturbances: [paper_sin]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: 1.0, omega: 1.0, offset: 0.0}
fto_observer:
  ros__parameters:
    observer: fto_momentum
    K1: 200.0
    K2: 10000.0
    alpha: 1.0
