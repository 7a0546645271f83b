"""The benchmarks: the library behind the ``bench`` and ``bench_ros`` commands.

Offline, no ROS:

- :mod:`.offline`: observer ``update()`` cost against a Pinocchio floor, the closed loop's
  components, the offline closed loop (``run_offline``);
- :mod:`.machine`: the machine and software versions of a run.

The ROS 2 benchmark, :mod:`.ros_suite` (``Settings``, ``run_ros_benchmark``), one module per
kind of run, on a common harness:

- :mod:`.realtime` (sustained rate, CPU per step), :mod:`.latency`, :mod:`.lockstep`,
  :mod:`.profiling`;
- :mod:`.harness` (this tool's node on the run's domain, and ``measured_run``: a run's
  cleanup, once), :mod:`.processes` (started processes, scheduling, domains, environment),
  :mod:`.accounting` (CPU and stall accounting), :mod:`.topology` (what a run starts),
  :mod:`.common` (names and constants);
- the processes it starts: :mod:`.floor_nodes` (rclpy nodes that publish and receive exactly
  the messages of the simulator, controller, observer and recorder, with empty callbacks: the
  FLOOR, plus a bare one-hop JointState relay for the latency reference), :mod:`.composed` (a
  container that runs several nodes, ours or the floor's, in one process on one
  ``SingleThreadedExecutor``), :mod:`.stall_probe` (the machine's own missed timer slots).

Results: :mod:`.results` (the model: targets, summaries, the targets table, saved JSON) and
:mod:`.render` (Markdown, and the files written).

This package imports nothing on its own: ``python -m almega_fto_ros.bench.composed`` and the
other started modules load only what they need.
"""
