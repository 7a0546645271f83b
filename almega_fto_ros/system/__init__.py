"""Running the ROS system: the parts of bringup that are a library.

- :mod:`.options`: :class:`~.options.BringupOptions`, what a run starts and how (the library
  takes these, never a parsed command line);
- :mod:`.params`: the merged params file of a run and the children's command lines (the
  recorder's parameters and self-describing metadata with ``--record``, the path checks);
- :mod:`.supervisor`: starting, releasing, restarting and stopping the children, the check
  of the recorded bag; :func:`~.supervisor.run_system`, a whole run;
- :mod:`.watch`: bringup's view of the ROS graph (the recorder's readiness from its
  subscriptions, the simulator's ``~/start``) and of the states (what ``--duration`` counts,
  the status line);
- :mod:`.live_layout`: the Foxglove layout of the live view.

The command is :mod:`almega_fto_ros.cli.bringup` (it parses the arguments into the options
and calls :func:`~.supervisor.run_system`).
"""
