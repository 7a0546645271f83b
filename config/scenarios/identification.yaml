# Identification run on the realistic plant of `real_arm` (the same simulated arm: the plant
# block below is real_arm's, a test checks they are equal): the excitation trajectory that
# `excite --model almega16_3axis` optimizes (finite Fourier series, 5 harmonics, period 10 s,
# condition number 3.9 of the base regressor), contact-free, 60 s. Record it, then identify:
#   bringup --scenario identification --mode lockstep --record out/ident.mcap
#   identify out/ident.mcap --model almega16_3axis --out out/ident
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
    duration: 60.0
    enforce_joint_limits: true
    initial_position: [-0.21423121663552444, -0.7020404384462942, 1.32626601304393]
    initial_velocity: [-0.9511205606364875, -0.732773693802209, -0.18730527724420276]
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
    disturbances: ['']
effort_controller:
  ros__parameters:
    # The Almega's gains: stable at both 1 kHz (offline, lockstep) and the 250 Hz real-time
    # default: axis 3's small inertia limits kd h / M (kd 1000 oscillated at 250 Hz).
    kp: [40000.0, 40000.0, 10000.0]
    kd: [2000.0, 2000.0, 400.0]
    reference:
      type: fourier
      omega: 0.6283185307179586
      offset: [0.0, 0.0, 0.392699081698726]
      harmonics: 5
      fourier_a: [-0.38967696600394347, -0.04655852100581246, -0.7736312449773829,
        -0.13625730091759425, 0.3950034722682455, -0.6177710995802997, 0.31883615701263746,
        -0.21315389003809465, 0.09511288474187996, -0.3157977459383321,
        -0.12564386795468735, -0.0522654910453761, -0.6392983147758109,
        -0.12410012979691036, 0.754002526328582]
      fourier_b: [0.057596311422321626, 0.0206467067042798, -0.2835047865239358,
        -0.10903576176580869, 0.9422315722266132, 0.02311875395404277, 0.236378751510225,
        0.4415541260398206, 0.4150079774281285, 0.24430092021519723, -0.4024310743199055,
        -0.00986589457932679, -0.18815993231693906, 0.02245821146130988, -0.6105397822323544]
fto_observer:
  ros__parameters:
    # The Almega's thresholds, as the tuning step chose them on the realistic plant
    # (docs/REAL_ARM.md, "On a real arm").
    collision:
      contact_threshold: [4.14, 3.6, 1.58]
      collision_threshold: [6.21, 5.41, 2.38]
