# The paper's Table 1 trajectory and disturbance with the default sensor noise (encoder quantum
# 6e-6 rad, velocity noise 1e-3 rad/s): 60 s without collision (false positives), then a
# 20 N·m step on every joint at t = 60 s (detection delay).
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
