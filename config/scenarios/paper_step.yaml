# Table 1 plus a 20 N·m step on every joint at t = 5 s (settling-time measurement).
almega_sim:
  ros__parameters:
    duration: 10.0
    enforce_joint_limits: false
    disturbances: [paper_sin, step20]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}
      step20: {type: step, value: 20.0, t_start: 5.0}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: 1.0, omega: 1.0, offset: 0.0}
fto_observer:
  ros__parameters:
    alpha: 1.0
