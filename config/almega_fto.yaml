# System parameters of almega_fto_ros (ROS 2 params-file format: `node: ros__parameters:`).
# Every node reads this file; a scenario file under scenarios/ is layered over it (later wins).
# Units: SI (rad, rad/s, N·m, s). Per-joint values are lists (one per joint) or a number that
# applies to every joint.
/**:
  ros__parameters:
    # The paper's research model: axes 1-3 actuated, wrist locked, its mass lumped on link 3.
    model: almega16_3axis
    base_frame: base_link
    tool_frame: tool0
    rate_hz: 1000.0
    # Joint friction, eq. (2), the same for the plant and the observer's nominal model unless a
    # scenario overrides one of them. The paper gives no values; these are estimates for
    # RV-reducer joints of a 6 kg-payload arm (link side): F_c a few % of rated torque.
    friction:
      coulomb: [8.0, 8.0, 4.0]
      viscous: [6.0, 6.0, 3.0]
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
    # Stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time default: axis 3's
    # small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    ki: 0.0
    feedforward: true
    compensate_disturbance: false

fto_observer:
  ros__parameters:
    # The package default: the momentum FTO, eq. (24)-(25), observer gains and thresholds as
    # the tuning step chose them on the realistic plant (README, "On a real arm"): `tune` over
    # a 60 s contact-free real_arm recording with the identified model picked alpha = 1 with
    # the paper's K1, K2 (worst delay 16 ms for +-20 N·m joint steps, 7 ms for 150 N tool
    # forces, no false positive); alpha < 1 amplifies model error and sensor noise there. On
    # an exact model without noise alpha < 1 is more accurate (paper_step with
    # fto_observer.alpha=0.7). The same defaults on the `noise` scenario (exact model, sensor
    # noise): no false positive in 60 s, a 20 N·m step detected in 8 ms.
    observer: fto_momentum
    K0: 100.0
    K1: 200.0
    K2: 10000.0
    K3: 1000000.0
    alpha: 1.0
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
      hysteresis_ratio: 0.8
      min_duration: 0.002
    wrench:
      damping: 0.05
