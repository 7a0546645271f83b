<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>almega_fto_ros</name>
  <version>0.1.0</version>
  <description>
    Sensorless external-torque estimation and collision detection for industrial arms with a
    finite-time disturbance observer (FTO), implemented for the Almega 16 welding robot:
    simulated arm, effort controller, observer node, MCAP recorder and offline tools.
  </description>
  <maintainer email="maintainers@almega-fto-ros.invalid">almega_fto_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages: every node -->
  <!-- the compiled kernel (core/estimation/kernel/, CMake with find_package(pinocchio); without
       these the Python reference runs, with them a failed build fails): Pinocchio's CMake package,
       Eigen, pybind11 -->
  <buildtool_depend>cmake</buildtool_depend>
  <build_depend>pinocchio</build_depend>
  <build_depend>eigen</build_depend>
  <build_depend>pybind11-dev</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- the model and the numerics: every node (ROS and Ubuntu keys) -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the offline tools (identify, calibrate, report, replay) -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip-only (no Ubuntu package): keys of rosdep's "-pip" convention, each the PyPI package
       named in the comment; without a rosdep source that defines them, pip install them -->
  <exec_depend>python3-mcap-pip</exec_depend>               <!-- mcap: the recorder node, the bag tools -->
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>  <!-- mcap-ros2-support: the bag reader (tools only) -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>       <!-- foxglove-sdk: the live view (live node, layout) -->

  <!-- the test tools scripts/test.sh runs: pytest and flake8 (setup.cfg, 99 columns). Not
       ament_flake8 (its pip release pins flake8 4.0.1) nor ament_pep257 (its convention
       refuses the package's Google-style docstrings, Args: and Returns: sections: 2062
       findings) -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-flake8</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
