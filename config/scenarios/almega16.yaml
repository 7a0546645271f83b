# The 6-axis Almega 16 (urdf/almega16.urdf: the wrist actuated too): six joints' friction,
# gains, reference and thresholds; the paper's disturbance tau_d = sin t [N·m] on axes 1-3,
# scaled to the wrist's size there (0.2, 0.2, 0.05 N·m; effort limits 50, 50, 25 N·m).
# The reference q_d = offset + amplitude sin t stays inside every joint's range (axis 3:
# -45..+90 deg, axis 5: -50..+230 deg), so the joint stops stay on and never act; the arm
# starts on the reference. Wrist gains from its inertias (M = 0.033, 0.016, 0.001 kg·m²):
# natural frequencies of 60-70 rad/s with kd h / M <= 0.4 at the 250 Hz real-time rate.
/**:
  ros__parameters:
    model: almega16
    friction:
      # The URDF's wrist inertias carry no reflected rotor inertia (0.001 kg·m² on axis 6): a
      # Coulomb level with F_c / (eps M) above ~2 / h makes the plant's tanh stiffer than its
      # 1 ms integrator step resolves; these levels keep it below 1.5 / h.
      coulomb: [8.0, 8.0, 4.0, 0.3, 0.15, 0.015]
      viscous: [6.0, 6.0, 3.0, 0.1, 0.05, 0.005]
almega_sim:
  ros__parameters:
    duration: 10.0
    enforce_joint_limits: true
    initial_position: [0.0, 0.0, 0.3, 0.0, 1.0, 0.0]
    initial_velocity: [0.8, 0.6, 0.5, 1.0, 0.6, 1.0]
    disturbances: [paper_sin]
    disturbance:
      paper_sin: {type: sin, amplitude: [1.0, 1.0, 1.0, 0.2, 0.2, 0.05], omega: 1.0}
effort_controller:
  ros__parameters:
    reference:
      type: sin
      amplitude: [0.8, 0.6, 0.5, 1.0, 0.6, 1.0]
      omega: 1.0
      offset: [0.0, 0.0, 0.3, 0.0, 1.0, 0.0]
    kp: [40000.0, 40000.0, 10000.0, 140.0, 80.0, 4.0]
    kd: [2000.0, 2000.0, 400.0, 3.0, 1.5, 0.08]
fto_observer:
  ros__parameters:
    collision:
      contact_threshold: [4.14, 3.6, 1.58, 2.0, 2.0, 1.5]
      collision_threshold: [6.21, 5.41, 2.38, 3.0, 3.0, 2.25]
