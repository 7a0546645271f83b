# The package defaults of config/almega_fto.yaml as they are: the paper trajectory and
# disturbance, the momentum FTO with alpha = 1 and the thresholds the tuning step chose.
fto_observer:
  ros__parameters:
    observer: fto_momentum
