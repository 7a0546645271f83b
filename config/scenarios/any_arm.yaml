# Any arm: the system file's defaults alone (config/almega_fto.yaml, numbers only: no per-joint
# list), for a robot that is not the Almega. What a node runs when its parameters name the arm
# (robot_description, urdf_path or joint_names; nodes/parameters.py), and what `replay` and
# `calibrate` take for a bag that does not carry this package's parameters. Friction zero and
# no collision thresholds (the detector is off) until `identify` and `calibrate` give the
# arm's own; the commands of "your arm in five commands" (README) layer those files over this.
/**:
  ros__parameters: {}
