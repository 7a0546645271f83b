"""The offline tools as a library: what ``replay``, ``calibrate``, ``tune``, ``report`` and
``identify`` do.

- :mod:`.replay`: an observer and the collision detector over a recorded bag's joint states
  (:class:`~.replay.ReplayOptions`, :func:`~.replay.replay`), configured from the options or
  the bag's own run configuration;
- :mod:`.thresholds`: collision thresholds from a contact-free residual (calibrate's rule);
- :mod:`.tune`: the tuning's inputs from a bag, the chosen candidate's params file, the table
  as data and its figure;
- :mod:`.report`: a recorded run's configuration, its samples aligned and its metrics tables;
- :mod:`.identify`: a bag's nominal model identified (:class:`~.identify.IdentifyOptions`,
  :func:`~.identify.read_inputs`, :func:`~.identify.fit`), the URDF and params file written.

The bag's run configuration is read by
:func:`almega_fto_ros.recording.run_config.run_parameters`, next to its writers. The commands
(:mod:`almega_fto_ros.cli`) parse the arguments, call these and print.
"""
