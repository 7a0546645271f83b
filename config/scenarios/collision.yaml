# A collision: the paper trajectory, kept inside the joint ranges (axis 3 offset by +0.4 rad so
# that it swings -0.4..+1.2 rad within -45..+90 deg, stops enforced), default sensor noise, and
# a 150 N push on the tool (base -x, i.e. against the forward-reaching arm) for 0.2 s at t = 3 s.
almega_sim:
  ros__parameters:
    duration: 6.0
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.4]
    initial_velocity: [1.0, 1.0, 0.8]
    noise:
      enabled: true
    disturbances: [paper_sin, push]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}
      push: {type: tool_force, force: [-150.0, 0.0, 0.0], t_start: 3.0, duration: 0.2}
effort_controller:
  ros__parameters:
    reference: {type: sin, amplitude: [1.0, 1.0, 0.8], omega: 1.0, offset: [0.0, 0.0, 0.4]}
