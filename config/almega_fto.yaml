# System parameters of almega_fto_ros (ROS 2 params-file format: `node: ros__parameters:`).
# Every node reads this file; a scenario file under scenarios/ is layered over it (later wins).
# Units: SI (rad, rad/s, N·m, s). Per-joint values are lists (one per joint) or a number that
# applies to every joint; this file has numbers only, so it fits an arm of any number of joints.
/**:
  ros__parameters:
    # The paper's research model: axes 1-3 actuated, wrist locked, its mass lumped on link 3.
    model: almega16_3axis
    base_frame: base_link
    tool_frame: tool0
    rate_hz: 1000.0
    # Joint friction, eq. (2): none known for an arm nobody has identified (the schema's
    # F_c = F_v = 0). A guess fitted to one arm is wrong in size and sign of its error on another;
    # with zero the friction shows in the residual, where `calibrate` measures it and `identify`
    # replaces it with the arm's own fit. The Almega's values are in its scenarios.
    friction:
      epsilon: 0.01

almega_sim:
  ros__parameters:
    substeps: 1
    integrator: rk4
    duration: 10.0
    enforce_joint_limits: true
    # Start on the reference q_d = sin t: q(0) = 0, q_dot(0) = 1 rad/s.
    initial_position: 0.0
    initial_velocity: 1.0
    noise:
      enabled: false
      position_resolution: 6.0e-6   # 2^20 counts per joint revolution
      velocity_stddev: 1.0e-3       # [rad/s]
      seed: 0
    disturbances: [paper_sin]
    disturbance:
      paper_sin: {type: sin, amplitude: 1.0, omega: 1.0}

effort_controller:
  ros__parameters:
    reference:
      type: sin
      amplitude: 1.0
      omega: 1.0
      offset: 0.0
    # kp, kd: the schema's numbers for every joint; the Almega's per-joint gains are in its
    # scenarios.
    ki: 0.0
    feedforward: true
    compensate_disturbance: false

fto_observer:
  ros__parameters:
    # The package default: the momentum FTO, eq. (24)-(25), observer gains and thresholds as
    # the tuning step chose them on the realistic plant (docs/REAL_ARM.md, "On a real arm"):
    # `tune` over a 60 s contact-free real_arm recording with the identified model picked
    # alpha = 1 with the paper's K1, K2 (worst delay 16 ms for +-20 N·m joint steps, 7 ms for
    # 150 N tool forces, no false positive); alpha < 1 amplifies model error and sensor noise
    # there. On an exact model without noise alpha < 1 is more accurate (paper_step with
    # fto_observer.alpha=0.7). The same defaults on the `noise` scenario (exact model, sensor
    # noise): no false positive in 60 s, a 20 N·m step detected in 8 ms.
    observer: fto_momentum
    K0: 100.0
    K1: 200.0
    K2: 10000.0
    K3: 1000000.0
    alpha: 1.0
    # No collision thresholds: they belong to an arm, its model and the observer's gains
    # (`calibrate` measures them). Without them the observer estimates with its detector off
    # and says so (a WARN in its diagnostics). The Almega's are in its scenarios.
    collision:
      hysteresis_ratio: 0.8
      min_duration: 0.002
    wrench:
      damping: 0.05
