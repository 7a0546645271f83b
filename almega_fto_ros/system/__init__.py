"""Running the ROS system: the parts of bringup that are a library.

- :mod:`.params`: the merged params file of a run and the children's command lines (the
  recorder's parameters and self-describing metadata with ``--record``, the path checks);
- :mod:`.supervisor`: starting, watching, restarting and stopping the children, the status
  line, the check of the recorded bag.

The command is :mod:`almega_fto_ros.cli.bringup` (argument parsing and ``run()``).
"""
