"""almega_fto_ros: finite-time disturbance observer (FTO) for the Almega 16 arm, on ROS 2 Jazzy.

Layout:
    core/       pure numpy + Pinocchio: model, simulator, controller, observers, collision,
                metrics, scenarios (never imports rclpy)
    nodes/      thin rclpy adapters over core/
    recording/  rosbag2-convention MCAP writing and reading, the bag's run configuration
    system/     bringup as a library: options, merged params file, children, supervision
    offline/    the offline tools as a library: replay, thresholds, tune
    bench/      the benchmarks
    cli/        command-line entry points (parse, call the library, print) and plotting
    errors.py   the exception hierarchy
    resources.py  where the packaged URDF and config files are
"""

__version__ = '0.1.0'
