<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dq_nmpc_ros</name>
  <version>0.1.0</version>
  <description>
    Dual-quaternion NMPC (DQ-NMPC) for quadrotors, with the quaternion-based baseline NMPC,
    a simulator, trajectory references and a PX4 MAVLink bridge, as ROS 2 nodes on a pure-Python core.
  </description>
  <maintainer email="dq_nmpc_ros@example.com">dq_nmpc_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Not in rosdep (install with pip from requirements.txt):
       casadi (python3-casadi), pymavlink (python3-pymavlink), rosbags. -->

  <test_depend>python3-pytest</test_depend>
  <!-- Not in rosdep: hypothesis (python3-hypothesis on some distributions), ruff (style is
       checked by test/test_style.py, not by ament_flake8/ament_pep257). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
